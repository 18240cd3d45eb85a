# SPDX-License-Identifier: GPL-3.0-or-later
"""Longer silent pauses inside utterances, so the corpus teaches rest and holds.

Read sentences and espeak-ng leave pauses of 0.2-0.5 s between phrases; speakers in
conversation also stop for a second or two, and now and then fall silent for several
(thinking, listening), where the hands settle to rest. At some of the pauses the recording
already has (gaps between `align.speech_segments`, measured on the audio, not on word timings),
extra silence is spliced in: the recording's own floor (the quietest 20 ms of that gap
repeated with random signs: zeros for espeak-ng, which is digitally silent), and every later
word timing is shifted by it. Some utterances get one long silence, so that rest, and the
way into it, is common enough in the corpus for the generator and the discriminator to learn
it (a 3 % share of rest frames taught neither: the hands kept moving through silences).
"""

from __future__ import annotations

import numpy as np

from ... import align
from ...text import TimedWord
from ...timing import SAMPLE_RATE as SR

SHARE = 0.6                  # of the pauses that get longer
EXTRA_S = (0.6, 2.2)         # seconds added to a chosen pause
LONG_SHARE = 0.35            # of the utterances with a pause that get one long silence
LONG_EXTRA_S = (3.0, 5.0)    # seconds added to that pause
FLOOR_S = 0.02


def _floor_noise(gap: np.ndarray, n: int, rng) -> np.ndarray:
    """n samples at the level of the gap's quietest stretch."""
    k = int(FLOOR_S * SR)
    if len(gap) < k:
        return np.zeros(n, gap.dtype)
    blocks = gap[: len(gap) // k * k].reshape(-1, k)
    quiet = blocks[np.argmin(np.square(blocks, dtype=np.float64).mean(1))]
    reps = quiet[rng.integers(0, k, n)] * rng.choice([-1.0, 1.0], n)
    return reps.astype(gap.dtype)


def lengthen_pauses(wav16k: np.ndarray, words: list, rng) -> tuple[np.ndarray, list]:
    """(samples, timed words) with some of the speech's pauses lengthened."""
    words = [TimedWord(w.word, float(w.start), float(w.end)) for w in words]
    segments = align.speech_segments(wav16k, SR)
    gaps = list(zip((end for _, end in segments[:-1]), (start for start, _ in segments[1:])))
    long_at = int(rng.integers(len(gaps))) if gaps and rng.random() < LONG_SHARE else -1
    cuts = []  # (time s, extra s, gap samples)
    for i, (end, start) in enumerate(gaps):
        chosen = rng.random() < SHARE
        if chosen or i == long_at:
            extra = rng.uniform(*(LONG_EXTRA_S if i == long_at else EXTRA_S))
            a, b = int(end * SR), int(start * SR)
            cuts.append(((end + start) / 2, float(extra), wav16k[a:b]))
    if not cuts:
        return wav16k, words
    pieces, at = [], 0
    for t, extra, gap in cuts:
        s = int(round(t * SR))
        pieces += [wav16k[at:s], _floor_noise(gap, int(round(extra * SR)), rng)]
        at = s
    pieces.append(wav16k[at:])

    def shifted(x: float) -> float:
        return x + sum(extra for t, extra, _ in cuts if t <= x)

    return np.concatenate(pieces), [TimedWord(w.word, shifted(w.start), shifted(w.end))
                                    for w in words]
