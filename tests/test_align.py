# SPDX-License-Identifier: GPL-3.0-or-later
"""Voice activity and rough word alignment, scored against forced alignments of real speech.

Run with `-s` to see the onset-error tables.
"""

import json
import wave

import numpy as np
import pytest

from model_runtime.align import (
    MIN_GAP_S,
    SEGMENT_PAD_S,
    align_words,
    speech_segments,
    spoken_weight,
    syllable_estimate,
)
from model_runtime.errors import S2AGInputError
from model_runtime.text import tokenize

SR = 16000


def _read_wav(path):
    """(samples in [-1, 1), sample rate) of a mono PCM16 wav."""
    with wave.open(str(path), "rb") as wav:
        assert wav.getnchannels() == 1 and wav.getsampwidth() == 2
        pcm = np.frombuffer(wav.readframes(wav.getnframes()), dtype="<i2")
        return pcm.astype(np.float32) / 32768.0, wav.getframerate()


@pytest.fixture(scope="module")
def speech_clips(data_dir):
    """Every clip of the speech manifest with its samples loaded."""
    speech = data_dir / "speech"
    manifest = json.loads((speech / "manifest.json").read_text())
    clips = []
    for clip in manifest["clips"]:
        samples, sr = _read_wav(speech / clip["path"])
        clips.append({**clip, "samples": samples, "sr": sr})
    return clips


@pytest.fixture(scope="module")
def timed_clips(speech_clips):
    """The LibriVox clips: 16 kHz, with forced-aligned word timings."""
    timed = [c for c in speech_clips if c["words"]]
    assert len(timed) == 5 and all(c["sr"] == SR for c in timed)
    return timed


def _lines_from_truth(words, n_lines):
    """Subtitle-like lines: the true words split into n_lines runs, timed by their edges."""
    cuts = np.linspace(0, len(words), n_lines + 1).astype(int)
    return [
        (words[a]["start"], words[b - 1]["end"], " ".join(w["word"] for w in words[a:b]))
        for a, b in zip(cuts[:-1], cuts[1:])
    ]


def _onset_errors(clip, **kwargs):
    aligned = align_words(kwargs.pop("text", clip["transcript"]), clip["samples"], SR, **kwargs)
    truth = clip["words"]
    assert [w.word for w in aligned] == [w["word"] for w in truth]
    return np.abs([a.start - t["start"] for a, t in zip(aligned, truth)])


def _print_table(title, columns, rows):
    print(f"\n{title}")
    print(f"  {'clip':<8}" + "".join(f"{name:>12}" for name in columns))
    for clip_id, values in rows:
        print(f"  {clip_id:<8}" + "".join(f"{v:>12.3f}" for v in values))


# ------------------------------------------------------------------------------------------
# speech_segments


def test_segments_bracket_the_spoken_words(timed_clips):
    for clip in timed_clips:
        segments = speech_segments(clip["samples"], SR)
        first, last = clip["words"][0]["start"], clip["words"][-1]["end"]
        assert len(segments) == 1, (clip["id"], segments)  # no pause over 0.1 s in these
        (start, end), = segments
        assert abs(start - first) < 0.12 and abs(end - last) < 0.2, (clip["id"], segments)


def test_segments_split_at_pauses_on_other_speech(speech_clips):
    """LJ Speech (22.05 kHz) reads commas as pauses: several ordered, separated segments."""
    lj = [c for c in speech_clips if c["corpus"] == "ljspeech"]
    assert lj
    for clip in lj:
        segments = speech_segments(clip["samples"], clip["sr"])
        assert segments, clip["id"]
        flat = np.ravel(segments)
        assert np.all(np.diff(flat) >= 0) and flat[0] >= 0 and flat[-1] <= clip["duration_s"]
        gaps = flat[2::2] - flat[1:-1:2]
        assert np.all(gaps >= MIN_GAP_S - 2 * SEGMENT_PAD_S)
        speech_s = sum(e - s for s, e in segments)
        assert speech_s > 0.7 * clip["duration_s"], clip["id"]
    first = next(c for c in lj if c["id"] == "LJ001-0001")  # "Printing, ... concerned, ..."
    assert len(speech_segments(first["samples"], first["sr"])) >= 3


def _bursts(spans, duration, seed=0):
    """Amplitude-modulated noise bursts over a faint noise floor: speech-like on/off."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration * SR)) / SR
    wav = 0.001 * rng.standard_normal(len(t))
    for start, end in spans:
        inside = (t >= start) & (t < end)
        syllables = 0.6 + 0.4 * np.sin(2 * np.pi * 4 * t[inside])
        wav[inside] += 0.2 * syllables * rng.standard_normal(inside.sum())
    return wav.astype(np.float32)


def test_segments_of_synthetic_bursts():
    spans = [(0.5, 1.5), (2.0, 2.6), (3.2, 4.0)]
    segments = speech_segments(_bursts(spans, 4.5), SR)
    assert len(segments) == 3
    widened = [(s - SEGMENT_PAD_S, e + SEGMENT_PAD_S) for s, e in spans]
    np.testing.assert_allclose(segments, widened, atol=0.03)


@pytest.mark.parametrize("wav, why", [
    (np.zeros(SR * 2, dtype=np.float32), "very quiet"),
    # steady noise: loud, but no level changes to tell words apart (not "silent")
    (0.05 * np.random.default_rng(1).standard_normal(SR * 2), "loud .* hardly changes"),
    (np.zeros(0, dtype=np.float32), "very quiet"),
])
def test_no_speech(wav, why):
    assert speech_segments(wav, SR) == []
    with pytest.raises(S2AGInputError, match=f"no speech found in the audio: it is {why}"):
        align_words("hello there", wav, SR)


def test_rejects_multichannel():
    with pytest.raises(S2AGInputError, match="mono"):
        speech_segments(np.zeros((SR, 2)), SR)


# ------------------------------------------------------------------------------------------
# align_words on real speech


def test_alignment_accuracy_untimed(timed_clips):
    """Mean |onset error| per clip, letters (the default) against vowel-group syllables."""
    rows = []
    for clip in timed_clips:
        letters = _onset_errors(clip).mean()
        syllables = _onset_errors(clip, weight=lambda w: float(syllable_estimate(w))).mean()
        rows.append((clip["id"][-4:], (letters, syllables)))
    means = np.mean([values for _, values in rows], axis=0)
    _print_table("mean |onset error| (s), untimed text", ["letters", "syllables"],
                 rows + [("mean", means)])
    letter_means = [values[0] for _, values in rows]
    assert means[0] < 0.18 and max(letter_means) < 0.22
    assert means[0] < means[1]  # why letters are the default


def test_alignment_accuracy_with_line_timings(timed_clips):
    rows = []
    for clip in timed_clips:
        untimed = _onset_errors(clip).mean()
        by_lines = [
            _onset_errors(clip, text=None, line_timings=_lines_from_truth(clip["words"], n)).mean()
            for n in (2, 3)
        ]
        rows.append((clip["id"][-4:], (untimed, *by_lines)))
    means = np.mean([values for _, values in rows], axis=0)
    _print_table("mean |onset error| (s), letters", ["untimed", "2 lines", "3 lines"],
                 rows + [("mean", means)])
    assert means[2] < means[1] < means[0]
    assert means[1] < 0.13 and means[2] < 0.1


def test_aligned_words_are_ordered_and_inside_speech(timed_clips):
    clip = timed_clips[0]
    aligned = align_words(clip["transcript"], clip["samples"], SR)
    (seg_start, seg_end), = speech_segments(clip["samples"], SR)
    starts = np.array([w.start for w in aligned])
    ends = np.array([w.end for w in aligned])
    assert np.all(ends > starts) and np.all(starts[1:] >= ends[:-1] - 1e-9)
    assert starts[0] == pytest.approx(seg_start) and ends[-1] == pytest.approx(seg_end)


# ------------------------------------------------------------------------------------------
# align_words edge cases


def test_words_fill_segments_in_order_and_never_straddle_a_pause():
    spans = [(0.5, 1.5), (2.0, 2.6), (3.2, 4.0)]
    wav = _bursts(spans, 4.5)
    text = "one two three four five six seven eight nine ten eleven twelve"
    aligned = align_words(text, wav, SR)
    assert [w.word for w in aligned] == tokenize(text)
    segments = speech_segments(wav, SR)
    owners = []
    for word in aligned:
        inside = [k for k, (s, e) in enumerate(segments)
                  if s - 1e-9 <= word.start and word.end <= e + 1e-9]
        assert len(inside) == 1, word
        owners.append(inside[0])
    assert owners == sorted(owners) and set(owners) == {0, 1, 2}


def test_more_words_than_speech():
    wav = _bursts([(1.0, 1.3)], 2.0)
    text = " ".join(["word"] * 300)
    aligned = align_words(text, wav, SR)
    assert len(aligned) == 300
    starts = np.array([w.start for w in aligned])
    assert np.all(np.diff(starts) > 0) and all(w.end > w.start for w in aligned)
    assert 0.9 < starts[0] and aligned[-1].end < 1.4


def test_token_list_input_and_custom_weight():
    wav = _bursts([(0.5, 2.5)], 3.0)
    aligned = align_words(["Hello,", "don't", "go"], wav, SR, weight=lambda w: 1.0)
    assert [w.word for w in aligned] == ["hello", "don't", "go"]
    durations = [w.end - w.start for w in aligned]
    np.testing.assert_allclose(durations, durations[0])
    assert spoken_weight("don't") == 4 and spoken_weight("1455") == 4


@pytest.mark.parametrize("text", ["", "   ", "?!...", [], None])
def test_empty_text(text):
    with pytest.raises(S2AGInputError, match="no words"):
        align_words(text, _bursts([(0.5, 1.5)], 2.0), SR)


def test_line_timings_use_span_when_no_speech_inside():
    wav = _bursts([(0.5, 1.5)], 4.0)
    lines = [(0.4, 1.6, "first line here"), (2.0, 3.0, "silent second"), (3.1, 3.5, "...")]
    aligned = align_words(None, wav, SR, line_timings=lines)
    assert [w.word for w in aligned] == ["first", "line", "here", "silent", "second"]
    assert aligned[0].start == pytest.approx(speech_segments(wav, SR)[0][0])
    assert aligned[3].start == 2.0 and aligned[4].end == 3.0


def test_line_timings_checks():
    wav = _bursts([(0.5, 1.5)], 2.0)
    lines = [(0.5, 1.5, "hello there")]
    assert len(align_words("Hello there!", wav, SR, line_timings=lines)) == 2
    with pytest.raises(S2AGInputError, match="different words"):
        align_words("something else", wav, SR, line_timings=lines)
    with pytest.raises(S2AGInputError, match="no words"):
        align_words(None, wav, SR, line_timings=[])
    with pytest.raises(S2AGInputError, match="start_s, end_s, text"):
        align_words(None, wav, SR, line_timings=[(0.5, 1.5)])
    with pytest.raises(S2AGInputError, match="end after it starts"):
        align_words(None, wav, SR, line_timings=[(1.5, 0.5, "backwards")])
