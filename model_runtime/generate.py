# SPDX-License-Identifier: GPL-3.0-or-later
"""One call from speech and text to motion: what the add-on, the CLI and the demo use.

    speech (wav path or samples) + text (timed words, or plain text to align)
      -> features -> engine (torch or numpy) -> long synthesis -> Motion
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import audio, backend, bundled, sphinx_align, synthesis
from .defaults import DEFAULTS
from .timing import SAMPLE_RATE
from .errors import S2AGInputError
from .subtitles import TextTrack
from .synthesis import Motion, Style
from .text import Vocab, tokenize
from .weights import ModelBundle

ASSETS_DIR = Path(__file__).resolve().parent / "assets"
# The bundled models' files by name (the list is `bundled.MODELS`).
BUNDLED_WEIGHTS = {m.name: m.path for m in bundled.MODELS}
DEFAULT_MODEL = bundled.DEFAULT_MODEL
# The bundled weights' default style (styles.default_style: d2-hdrC/normal), the panel's
# default; a test checks it against the weights.
BUNDLED_DEFAULT_STYLE = 20
DEFAULT_WEIGHTS = BUNDLED_WEIGHTS[DEFAULT_MODEL]
# A raw-waveform audio encoder hears the level. Measured on the bundled one (model card): with
# the shared speech 12 dB quieter (speaking at -39 to -30 dBFS) it still follows the onsets,
# 20 dB quieter (-47 to -38) its wrists slow to a third. Its training speech: -27 to -13.
QUIET_FOR_RAW_WAVE_DBFS = -40.0


@dataclass
class Request:
    """What to animate and how."""

    speech: str | Path | np.ndarray        # a WAV path, or mono samples at `sample_rate`
    text: TextTrack | str | list | None = None   # a parsed track, plain text (aligned
                                                 # automatically) or timed words
    sample_rate: int = SAMPLE_RATE               # only for samples given as an array
    n_samples: int = DEFAULTS.n_samples    # style samples (K takes from one pass)
    style: Style | None = None
    seed_pose: np.ndarray | None = None    # (27,) or (4, 27) unit directions, TED frame


def load_speech(speech, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    if isinstance(speech, (str, Path)):
        return audio.load_speech(speech)[0]
    signal = audio.as_mono_float(speech, dtype=None)
    audio.validate_speech(signal, sample_rate)
    return audio.to_16k(signal, sample_rate)


def timed_words(text, wav16k: np.ndarray) -> list:
    """Timed words as given, or plain text / subtitle lines aligned over the speech."""
    return aligned_words(text, wav16k)[0]


def aligned_words(text, wav16k: np.ndarray,
                  cancelled=None) -> tuple[list, sphinx_align.Alignment]:
    """(timed words, how they were timed) for what `Request.text` takes: words as given, or
    plain text / subtitle lines force-aligned by pocketsphinx (the energy aligner where it
    cannot load or match)."""
    track = TextTrack.of(text)
    if track is not None and track.lines:
        return sphinx_align.align_transcript(None, wav16k, list(track.lines),
                                             cancelled=cancelled)
    if track is not None and track.words is not None:
        return _given_words(track.words, wav16k), sphinx_align.Alignment("given")
    if track is None or not tokenize(track.text or ""):
        raise S2AGInputError("there is no text: give the transcript of the speech (plain text "
                             "is aligned automatically)")
    return sphinx_align.align_transcript(track.text, wav16k, cancelled=cancelled)


def _given_words(words, wav16k: np.ndarray) -> list:
    duration = len(wav16k) / SAMPLE_RATE
    if words and min(w.start for w in words) >= duration:
        raise S2AGInputError(f"the text's timings start at {words[0].start:.2f} s, after the "
                             f"speech ends ({duration:.2f} s): check that they belong together")
    return [type(w)(w.word.lower(), w.start, w.end) for w in words]


def quiet_speech_warning(bundle: ModelBundle, wav16k: np.ndarray) -> str | None:
    """A warning when the speech is too quiet for weights with a raw-waveform audio encoder
    (their motion shrinks with the level), else None. MFCC weights hear little of it."""
    if not bundle.config.hears_waveform:
        return None
    level = 10 * np.log10(max(audio.speaking_power(wav16k), 1e-20))
    if level >= QUIET_FOR_RAW_WAVE_DBFS:
        return None
    return (f"the speech is quiet for a raw-wave model ({level:.0f} dBFS while speaking; "
            f"below {QUIET_FOR_RAW_WAVE_DBFS:.0f} its gestures shrink): raise the recording's "
            "level in an audio editor, or choose the S2AG model, which hears little of it")


def generate(bundle: ModelBundle, request: Request, engine=None, progress=None,
             cancelled=None) -> Motion | None:
    """Run the whole chain. Pass an engine from `backend.load_engine` to reuse it across calls."""
    wav16k = load_speech(request.speech, request.sample_rate)
    words = timed_words(request.text, wav16k)
    engine = engine or backend.load_engine(bundle.config, bundle.generator)
    return synthesis.synthesize(engine, wav16k, words, Vocab.from_list(bundle.vocab),
                                bundle.mean_dir_vec, request.n_samples, request.style,
                                request.seed_pose, progress=progress, cancelled=cancelled)
