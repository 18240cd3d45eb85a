# SPDX-License-Identifier: GPL-3.0-or-later
"""Speech synthesis with Debian's espeak-ng, with word timings from the synthesiser itself.

Whole utterances are synthesised in one call (natural sentence prosody, not word-by-word
splicing) through libespeak-ng's C API via ctypes: the synth callback reports a WORD event
with its audio position for every word. Those onsets are exact up to the leading pause that
espeak puts inside the first word of a clause, so each word's start and end are then tightened
to the non-silent audio between consecutive events (10 ms resolution).

Where the library cannot be loaded the `espeak-ng` command writes the wav and
`model_runtime.align` estimates the timings (about 0.1 s onset error); `Utterance.timing`
says which source the timings came from.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ... import align, audio
from ...errors import S2AGInputError
from ...text import TimedWord, tokenize
from ...timing import SAMPLE_RATE

# Accents (espeak-ng language voices; "en" is British English, the library does not accept
# the alias "en-gb" with a variant) and voice variants ("!v" files) used for the corpus.
ACCENTS = ("en-us", "en", "en-gb-scotland", "en-gb-x-rp", "en-gb-x-gbclan",
           "en-gb-x-gbcwmd", "en-us-nyc", "en-029")
VARIANTS = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "m8", "f1", "f2", "f3", "f4", "f5",
            "adam", "linda", "steph", "paul", "john", "david", "edward", "belinda",
            "grandma", "grandpa", "annie", "max", "benjamin", "quincy")

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_EVENT_WORD, _EVENT_END, _EVENT_TERMINATED = 1, 5, 0
_PARAM = {"rate": 1, "volume": 2, "pitch": 3, "range": 4}
_SILENCE_DB = -45.0  # below this (re the utterance's loudest 10 ms) a frame is pause


@dataclass(frozen=True)
class Voice:
    accent: str
    variant: str
    rate: int = 175     # words per minute, espeak's -s (80-450)
    pitch: int = 50     # base pitch, -p (0-99)
    range: int = 50     # pitch range, 0 monotone .. 100
    volume: int = 100   # amplitude, -a (0-200)

    @property
    def name(self) -> str:
        return f"{self.accent}+{self.variant}"


@dataclass
class Utterance:
    wav16k: np.ndarray
    words: list          # [TimedWord]
    text: str
    voice: Voice
    timing: str          # "espeak-events" or "aligned"


class _EspeakEvent(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", ctypes.c_char * 8)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_EspeakEvent))


class EspeakLibrary:
    """One initialised libespeak-ng per process (the library keeps global state)."""

    _instance = None

    def __init__(self):
        name = ctypes.util.find_library("espeak-ng") or "libespeak-ng.so.1"
        self.lib = ctypes.CDLL(name)
        self.lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint,
                                          ctypes.c_int, ctypes.c_uint, ctypes.c_uint,
                                          ctypes.c_void_p, ctypes.c_void_p]
        self.lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        self.rate = self.lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None, 0)
        if self.rate <= 0:
            raise OSError("espeak_Initialize failed")
        self._chunks, self._events = [], []
        self._callback = _CALLBACK(self._on_audio)  # kept alive: the library holds it
        self.lib.espeak_SetSynthCallback(self._callback)

    @classmethod
    def get(cls) -> EspeakLibrary:
        if cls._instance is None:
            cls._instance = cls()
        return cls._instance

    def _on_audio(self, wav, n, events):
        if n > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while events[i].type != _EVENT_TERMINATED:
            e = events[i]
            self._events.append((e.type, e.text_position, e.sample))
            i += 1
        return 0

    def synth(self, text: str, voice: Voice) -> tuple[np.ndarray, list]:
        """(int16 samples at self.rate, [(event type, 1-based byte position, sample)])."""
        if self.lib.espeak_SetVoiceByName(voice.name.encode()) != 0:
            raise S2AGInputError(f"espeak-ng has no voice {voice.name!r}")
        for key, code in _PARAM.items():
            self.lib.espeak_SetParameter(code, int(getattr(voice, key)), 0)
        self._chunks, self._events = [], []
        raw = text.encode("utf-8")
        if self.lib.espeak_Synth(raw, len(raw) + 1, 0, 0, 0, 0, None, None) != 0:
            raise S2AGInputError(f"espeak-ng could not synthesise {text[:40]!r}")
        self.lib.espeak_Synchronize()
        wav = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
        return wav, list(self._events)


def _token_spans(text: str) -> list[tuple[str, int]]:
    """(token, byte offset of its first character) for the runtime's tokens of `text`."""
    spans, cursor = [], 0
    lowered = text.lower()
    for tok in tokenize(text):
        at = lowered.find(tok[0], cursor)
        at = cursor if at < 0 else at
        spans.append((tok, len(lowered[:at].encode("utf-8"))))
        cursor = at + len(tok)
    return spans


def _frame_db(wav16k: np.ndarray) -> np.ndarray:
    levels = align.frame_levels_db(wav16k, SAMPLE_RATE)
    return levels - levels.max()


def _tighten(start: float, end: float, voiced_at, hop: float) -> tuple[float, float]:
    """Shrink [start, end) to its non-silent frames (keeps it if all of it is silent)."""
    a, b = int(start / hop), max(int(start / hop) + 1, int(np.ceil(end / hop)))
    idx = np.flatnonzero(voiced_at[a:b])
    if idx.size == 0:
        return start, end
    return (a + idx[0]) * hop, min(end, (a + idx[-1] + 1) * hop + 0.015)


def words_from_events(text: str, events: list, rate: int, wav16k: np.ndarray) -> list:
    """Timed words from espeak WORD events: event i's sample is word i's onset (plus pause)."""
    tokens = _token_spans(text)
    words = [(pos - 1, sample / rate) for kind, pos, sample in events if kind == _EVENT_WORD]
    stops = sorted({sample / rate for kind, _, sample in events if kind == _EVENT_END})
    duration = len(wav16k) / SAMPLE_RATE
    voiced = _frame_db(wav16k) > _SILENCE_DB
    timed = []
    for tok, offset in tokens:
        # the last WORD event that starts at or before this token's first character
        owner = [t for pos, t in words if pos <= offset]
        if not owner:
            continue
        start = owner[-1]
        past = offset + len(tok.encode("utf-8"))  # events inside the token ("3.5") belong to it
        later = [t for pos, t in words if pos >= past] + [s for s in stops if s > start]
        end = min(later + [duration])
        if timed and timed[-1].start >= start:  # two tokens in one espeak word ("3.5", "don't")
            prev = timed.pop()
            tok = f"{prev.word} {tok}"
            start = prev.start
        timed.append(TimedWord(tok, start, end))
    out = []
    for w in timed:
        a, b = _tighten(w.start, w.end, voiced, align.HOP_S)
        for piece in w.word.split():  # re-split merged tokens evenly over the span
            out.append(TimedWord(piece, a, b))
    return _spread_shared(out)


def piled_at_the_end(words: list, duration: float, margin: float = 0.05) -> bool:
    """True when the last word starts in the audio's last `margin` seconds: espeak-ng gave the
    closing words no events of their own (327 of the 1,520 utterances of a 420-minute build,
    most with 4 to 12 words), so they would sit in a pile at the very end, untimed."""
    return bool(words) and words[-1].start >= duration - margin


def _spread_shared(words: list) -> list:
    """Tokens that share one span (merged above) get equal consecutive parts of it."""
    out, i = [], 0
    while i < len(words):
        j = i
        while j + 1 < len(words) and words[j + 1].start == words[i].start:
            j += 1
        n, a, b = j - i + 1, words[i].start, words[i].end
        for k in range(n):
            out.append(TimedWord(words[i + k].word, a + (b - a) * k / n, a + (b - a) * (k + 1) / n))
        i = j + 1
    return out


def synthesize(text: str, voice: Voice) -> Utterance:
    """Speak `text` with `voice`: 16 kHz float32 audio and word timings."""
    if not tokenize(text):
        raise S2AGInputError("nothing to say: the text has no words")
    try:
        lib = EspeakLibrary.get()
    except OSError:
        return _synthesize_cli(text, voice)
    raw, events = lib.synth(text, voice)
    wav = audio.to_16k(raw.astype(np.float32) / 32768.0, lib.rate)
    if wav.size < 1600:
        raise S2AGInputError(f"espeak-ng produced no audio for {text[:40]!r}")
    words = words_from_events(text, events, lib.rate, wav)
    if [w.word for w in words] != tokenize(text) or piled_at_the_end(words, wav.size / SAMPLE_RATE):
        words = align.align_words(text, wav)  # event mapping failed: fall back, stay usable
        return Utterance(wav, words, text, voice, "aligned")
    return Utterance(wav, words, text, voice, "espeak-events")


def _synthesize_cli(text: str, voice: Voice) -> Utterance:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "say.wav"
        cmd = ["espeak-ng", "-v", voice.name, "-s", str(voice.rate), "-p", str(voice.pitch),
               "-a", str(voice.volume), "-w", str(out), text]
        try:
            subprocess.run(cmd, check=True, capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            raise S2AGInputError(f"espeak-ng is not usable here ({exc}); install espeak-ng") \
                from None
        wav, _ = audio.load_speech(out)
    return Utterance(wav, align.align_words(text, wav), text, voice, "aligned")
