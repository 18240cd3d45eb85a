# SPDX-License-Identifier: GPL-3.0-or-later
"""Real speech clips from a folder: wav + transcript (+ optional word timings), checked.

A clip is `NAME.wav` with `NAME.txt` beside it; `NAME.json` may hold word timings, either
the pocketsphinx layout of ../shared/data/speech/librivox ({"w": [{"b", "d", "t"}]}) or a
list of {"word", "start", "end"}. Without timings, `model_runtime.align` estimates them.
Each problem (unreadable or corrupt wav, missing transcript, a transcript that cannot fit
the audio) raises S2AGInputError with the reason, so the builder can report and skip it.
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import align, audio
from ...errors import S2AGInputError
from ...text import TimedWord, read_transcript, tokenize
from ...timing import SAMPLE_RATE

# Fast read speech is about 4-5 words (6-7 syllables) a second; far more cannot be the text
# of this audio. Far fewer means most of the audio is not in the transcript.
MAX_SYLLABLES_PER_S = 9.0
MIN_WORDS_PER_S = 0.5


@dataclass
class RealClip:
    path: Path
    speaker: str        # the folder it came from, e.g. "librivox"
    wav16k: np.ndarray
    words: list         # [TimedWord]
    text: str
    timing: str         # "forced-alignment" or "aligned"


def find_clips(speech_dir) -> list[Path]:
    return sorted(Path(speech_dir).rglob("*.wav"))


def _timings(path: Path, tokens: list[str]) -> list | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise S2AGInputError(f"{path}: word timings are not valid JSON ({exc})") from None
    if isinstance(data, dict) and isinstance(data.get("w"), list):  # pocketsphinx layout
        items = [(re.sub(r"\(\d+\)$", "", str(w["t"])), float(w["b"]), float(w["b"]) +
                  float(w["d"])) for w in data["w"]
                 if isinstance(w, dict) and not str(w.get("t", "")).startswith("<")]
    elif isinstance(data, list):
        items = [(str(w["word"]), float(w["start"]), float(w["end"])) for w in data]
    else:
        raise S2AGInputError(f"{path}: unknown word-timing layout")
    words = [TimedWord(t, a, b) for w, a, b in items for t in tokenize(w)]
    if [w.word for w in words] != tokens:
        raise S2AGInputError(f"{path}: the timed words differ from the transcript's words")
    return words


def check_fits(words_or_tokens, wav16k: np.ndarray, source: str) -> None:
    """Reject a transcript that cannot be the text of this audio."""
    duration = len(wav16k) / SAMPLE_RATE
    speech = align.speech_segments(wav16k)
    speech_s = sum(e - s for s, e in speech) or duration
    tokens = [getattr(w, "word", w) for w in words_or_tokens]
    syllables = sum(align.syllable_estimate(t) for t in tokens)
    if syllables / speech_s > MAX_SYLLABLES_PER_S:
        raise S2AGInputError(
            f"{source}: the transcript has {len(tokens)} words ({syllables} syllables) for "
            f"{speech_s:.1f} s of speech, {syllables / speech_s:.1f} syllables/s; more than "
            f"{MAX_SYLLABLES_PER_S:g} cannot be spoken, so it is not this audio's transcript")
    if len(tokens) / duration < MIN_WORDS_PER_S:
        raise S2AGInputError(
            f"{source}: the transcript has only {len(tokens)} words for {duration:.1f} s of "
            "audio; most of the speech is missing from it")
    late = [w for w in words_or_tokens if isinstance(w, TimedWord) and w.end > duration + 0.1]
    if late:
        raise S2AGInputError(f"{source}: word {late[0].word!r} is timed at {late[0].end:.2f} s, "
                             f"after the audio ends ({duration:.2f} s)")


def load_clip(wav_path) -> RealClip:
    wav_path = Path(wav_path)
    txt = wav_path.with_suffix(".txt")
    if not txt.is_file():
        raise S2AGInputError(f"{wav_path}: no transcript {txt.name} beside it")
    wav, _ = audio.load_speech(wav_path)  # raises with the reason for corrupt audio
    text = read_transcript(txt).strip()
    tokens = tokenize(text)
    if not tokens:
        raise S2AGInputError(f"{txt}: the transcript has no words")
    check_fits(tokens, wav, str(wav_path))
    words = _timings(wav_path.with_suffix(".json"), tokens)
    timing = "forced-alignment"
    if words is None:
        words, timing = align.align_words(tokens, wav), "aligned"
    check_fits(words, wav, str(wav_path))
    return RealClip(wav_path, wav_path.parent.name, wav, words, text, timing)


def tempo_variant(clip: RealClip, tempo: float, semitones: float = 0.0) -> RealClip:
    """The clip played `tempo` times faster (sox tempo) and shifted in pitch; timings scaled."""
    if tempo == 1.0 and semitones == 0.0:
        return clip
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.wav", Path(tmp) / "out.wav"
        _write_wav16(src, clip.wav16k)
        cmd = ["sox", str(src), str(dst), "tempo", "-s", f"{tempo:g}"]
        if semitones:
            cmd += ["pitch", f"{100 * semitones:g}", "rate", str(SAMPLE_RATE)]
        try:
            subprocess.run(cmd, check=True, capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            raise S2AGInputError(f"sox is not usable ({exc}); install sox") from None
        wav, _ = audio.load_speech(dst)
    words = [TimedWord(w.word, w.start / tempo, w.end / tempo) for w in clip.words]
    return RealClip(clip.path, clip.speaker, wav, words, clip.text, clip.timing)


def _write_wav16(path: Path, wav16k: np.ndarray) -> None:
    import wave

    pcm = np.clip(np.asarray(wav16k) * 32767.0, -32768, 32767).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(SAMPLE_RATE)
        w.writeframes(pcm.tobytes())
