# SPDX-License-Identifier: GPL-3.0-or-later
"""Rough word timings from audio + untimed text, without a speech recogniser.

S2AG needs each word's onset (text encoder input). The reference gets them from the Gentle
forced aligner; the add-on cannot ship one, so this module estimates them:

1. `speech_segments` finds the stretches of speech with an energy detector (frame RMS in dB,
   thresholds set between the clip's own noise floor and its loud frames, with hysteresis).
2. `align_words` lays the words over that speech in proportion to an estimate of their spoken
   length, never letting a word straddle a pause. Subtitle-style `line_timings` pin each line
   to its own span, which bounds the drift to one line.

The spoken length is the letter count. On the five LibriVox clips with forced alignments
(tests/test_align.py) it gives a mean onset error of 0.135 s against 0.187 s for a vowel-group
syllable count. Letters + 1, letters + vowel groups, digraph-collapsed letters, a time warp
through detected syllable nuclei and snapping onsets to energy dips were tried too; none beat
letters by more than 0.02 s, which five clips cannot tell from chance.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Sequence
from itertools import groupby

import numpy as np

from .errors import S2AGInputError
from .timing import SAMPLE_RATE
from .text import TimedWord, tokenize

FRAME_S = 0.025  # analysis window
HOP_S = 0.010  # analysis step: the resolution of every boundary found here

# Thresholds as fractions of the way from the noise floor to the loud level, in dB.
# Two of them (hysteresis) so that a level hovering near one threshold does not chatter.
FLOOR_PERCENTILE = 10
LOUD_PERCENTILE = 95
ONSET_FRACTION = 0.35
OFFSET_FRACTION = 0.25
MIN_DYNAMIC_RANGE_DB = 10.0  # flatter than this: noise, a tone or silence, not speech
SILENCE_DBFS = -60.0  # loud frames quieter than this: digital silence

MIN_GAP_S = 0.2  # shorter pauses are stop closures or breaths inside a phrase
MIN_SEGMENT_S = 0.08  # shorter bursts are clicks
# Weak onsets and tails (h, f, s) stay under the threshold: widen each segment this much.
SEGMENT_PAD_S = 0.04


# --------------------------------------------------------------------------------------------
# Voice activity


def _mono(wav) -> np.ndarray:
    wav = np.asarray(wav)
    if wav.ndim != 1:
        raise S2AGInputError(
            f"the speech must be one mono channel (1-D samples), got shape {wav.shape}"
        )
    return wav


def frame_levels_db(wav: np.ndarray, sr: int) -> np.ndarray:
    """RMS level of each FRAME_S window every HOP_S, in dB re full scale."""
    wav = _mono(wav)
    if not sr > 0:
        raise S2AGInputError(f"the sample rate must be positive, got {sr}")
    win, hop = max(1, round(FRAME_S * sr)), max(1, round(HOP_S * sr))
    # A DC offset (cheap microphones) would raise the silence level.
    dc = float(wav.mean(dtype=np.float64)) if len(wav) else 0.0
    if len(wav) < win:
        wav = np.pad(wav, (0, win - len(wav)), constant_values=dc)
    first = np.arange(0, len(wav) - win + 1, hop)
    power = np.empty(len(first))
    # Window sums from a running sum over blocks of frames: memory stays a few MB however
    # long the recording (a whole-signal float64 cumsum is 230 MB for 30 minutes).
    block = 8192
    for i in range(0, len(first), block):
        starts = first[i:i + block]
        seg = wav[starts[0]:starts[-1] + win].astype(np.float64) - dc
        energy = np.concatenate(([0.0], np.cumsum(seg * seg)))
        local = starts - starts[0]
        power[i:i + block] = np.maximum(energy[local + win] - energy[local], 0.0) / win
    return 10.0 * np.log10(power + 1e-12)


def _hysteresis(levels: np.ndarray, on: float, off: float) -> np.ndarray:
    """Speech flag per frame: switch on above `on`, stay on until below `off`."""
    active = np.zeros(len(levels), dtype=bool)
    speaking = False
    for i, level in enumerate(levels):
        speaking = level >= off if speaking else level >= on
        active[i] = speaking
    return active


def _runs(active: np.ndarray) -> list[tuple[int, int]]:
    """[first, last + 1) frame ranges where `active` is True."""
    edges = np.diff(np.concatenate(([0], active.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _merge_close(segments, min_gap_s):
    merged: list[list[float]] = []
    for start, end in segments:
        if merged and start - merged[-1][1] < min_gap_s:
            merged[-1][1] = end
        else:
            merged.append([start, end])
    return [(s, e) for s, e in merged]


def speech_segments(wav16k, sr: int = SAMPLE_RATE, *, min_gap_s: float = MIN_GAP_S,
                    min_segment_s: float = MIN_SEGMENT_S) -> list[tuple[float, float]]:
    """(start_s, end_s) of each stretch of speech, in order; [] when there is none."""
    levels = frame_levels_db(wav16k, sr)
    floor, loud = np.percentile(levels, [FLOOR_PERCENTILE, LOUD_PERCENTILE])
    if loud < SILENCE_DBFS or loud - floor < MIN_DYNAMIC_RANGE_DB:
        return []
    span = loud - floor
    active = _hysteresis(levels, floor + ONSET_FRACTION * span, floor + OFFSET_FRACTION * span)
    duration = len(wav16k) / sr
    # A frame stands for the HOP_S around its centre.
    centre = FRAME_S / 2
    segments = [
        (max(0.0, centre + first * HOP_S - HOP_S / 2),
         min(duration, centre + (last - 1) * HOP_S + HOP_S / 2))
        for first, last in _runs(active)
    ]
    segments = [(s, e) for s, e in _merge_close(segments, min_gap_s) if e - s >= min_segment_s]
    # Gaps are at least min_gap_s wide, so padding cannot make neighbours overlap.
    pad = min(SEGMENT_PAD_S, min_gap_s / 2)
    return [(max(0.0, s - pad), min(duration, e + pad)) for s, e in segments]


# --------------------------------------------------------------------------------------------
# How long a word takes to say

_VOWEL_GROUP = re.compile(r"[aeiouy]+")


def _ascii_fold(word: str) -> str:
    decomposed = unicodedata.normalize("NFKD", word)
    return "".join(ch for ch in decomposed if not unicodedata.combining(ch))


def syllable_estimate(word: str) -> int:
    """English vowel-group count: 'amiable' 3 (a-mia-ble), 'made' 1 (silent e)."""
    folded = _ascii_fold(word.lower())
    groups = len(_VOWEL_GROUP.findall(folded))
    if folded.endswith("e") and not folded.endswith(("le", "ee")) and groups > 1:
        groups -= 1  # silent final e
    return max(1, groups)


def spoken_weight(word: str) -> float:
    """Relative spoken length of a word: its letter/digit count (the module docstring says why)."""
    return float(sum(ch.isalnum() for ch in word) or 1)


# --------------------------------------------------------------------------------------------
# Laying words over speech


def _spread(words: Sequence[str], start: float, end: float, weight) -> list[TimedWord]:
    """Words back to back over [start, end), each taking its share of the weight."""
    weights = np.array([weight(w) for w in words], dtype=np.float64)
    edges = start + (end - start) * np.concatenate(([0.0], np.cumsum(weights))) / weights.sum()
    return [TimedWord(w, float(a), float(b)) for w, a, b in zip(words, edges[:-1], edges[1:])]


def _place_over_segments(words, segments, weight) -> list[TimedWord]:
    """Fill the segments in order, in proportion to their length, whole words only.

    Each word first gets a position on the speech-only time line (pauses cut out); it then
    belongs to the segment holding its midpoint, and each segment re-spreads its own words,
    so no word straddles a pause. A segment left without words stays silent.
    """
    durations = np.array([e - s for s, e in segments], dtype=np.float64)
    seg_edges = np.concatenate(([0.0], np.cumsum(durations)))
    speech_line = _spread(words, 0.0, float(seg_edges[-1]), weight)
    midpoints = np.array([(w.start + w.end) / 2 for w in speech_line])
    owner = np.clip(np.searchsorted(seg_edges, midpoints, side="right") - 1,
                    0, len(segments) - 1)
    placed: list[TimedWord] = []
    # Owners never decrease along the words, so each segment's words are one run.
    for k, run in groupby(zip(owner, words), key=lambda pair: pair[0]):
        seg_start, seg_end = segments[k]
        placed.extend(_spread([w for _, w in run], seg_start, seg_end, weight))
    return placed


def _clip_segments(segments, start: float, end: float):
    """The parts of `segments` inside [start, end), without slivers cut off a neighbour."""
    inside = [(max(s, start), min(e, end)) for s, e in segments]
    return [(s, e) for s, e in inside if e - s >= MIN_SEGMENT_S]


def as_tokens(transcript_or_tokens) -> list[str]:
    """A transcript (a string, or lines / tokens) as its tokens; None is no tokens."""
    if transcript_or_tokens is None:
        return []
    if isinstance(transcript_or_tokens, str):
        return tokenize(transcript_or_tokens)
    tokens = []
    for item in transcript_or_tokens:
        tokens.extend(tokenize(str(item)))
    return tokens


def _align_lines(line_timings, segments, weight) -> list[TimedWord]:
    placed: list[TimedWord] = []
    for entry in line_timings:
        try:
            start, end, line = entry
        except (TypeError, ValueError):
            raise S2AGInputError(
                f"each line timing must be (start_s, end_s, text), got {entry!r}"
            ) from None
        start, end = float(start), float(end)
        if not end > start:
            raise S2AGInputError(f"the line {line!r} must end after it starts ({start}-{end} s)")
        words = tokenize(str(line))
        if words:
            # No speech found inside the line's span: trust the span itself.
            speech = _clip_segments(segments, start, end) or [(start, end)]
            placed.extend(_place_over_segments(words, speech, weight))
    return placed


def align_words(transcript_or_tokens, wav16k, sr: int = SAMPLE_RATE, line_timings=None,
                *, weight=spoken_weight) -> list[TimedWord]:
    """Estimated (word, start, end) for every token of the transcript, in order.

    `transcript_or_tokens`: the text, or a list of words (each is tokenized again).
    `line_timings`: optional [(start_s, end_s, text)] subtitle lines; the words then come from
    the lines' texts (pass None as the transcript, or the same text, which is checked) and each
    line's words are spread over the speech inside its span.
    """
    segments = speech_segments(wav16k, sr)
    if line_timings is not None:
        line_timings = list(line_timings)
        placed = _align_lines(line_timings, segments, weight)
        if not placed:
            raise S2AGInputError("the subtitle lines hold no words; nothing to align")
        if transcript_or_tokens is not None:
            expected = as_tokens(transcript_or_tokens)
            if expected != [w.word for w in placed]:
                raise S2AGInputError(
                    "the transcript and the subtitle lines hold different words; "
                    "pass only the lines (transcript None)"
                )
        return placed
    words = as_tokens(transcript_or_tokens)
    if not words:
        raise S2AGInputError("the transcript has no words to align; write the spoken text in it")
    if not segments:
        raise S2AGInputError(_no_speech_message(wav16k, sr))
    return _place_over_segments(words, segments, weight)


def _no_speech_message(wav16k, sr: int) -> str:
    """Why no speech was found: too quiet, or loud but steady (noise, hum, music)."""
    levels = frame_levels_db(wav16k, sr)
    loud = float(np.percentile(levels, 95)) if levels.size else -120.0
    spread = float(np.percentile(levels, 95) - np.percentile(levels, 5)) if levels.size else 0.0
    advice = ("check the sound file, or give timed subtitle lines or word timings so the "
              "words need no aligning")
    if loud > -45.0:
        return (f"no speech found in the audio: it is loud ({loud:.0f} dBFS) but its level "
                f"hardly changes ({spread:.0f} dB between its quiet and loud parts), as with "
                f"steady noise, hum or music without pauses, so the words cannot be placed; "
                f"{advice}")
    return f"no speech found in the audio: it is very quiet ({loud:.0f} dBFS); {advice}"
