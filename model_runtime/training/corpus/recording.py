# SPDX-License-Identifier: GPL-3.0-or-later
"""A microphone's noise floor on training speech, so silence means the speaker stopped.

espeak-ng is digitally silent between words, and so are the pauses that `pauses` splices in;
a network trained on that alone learns "no energy: rest" and keeps moving through the pauses
of a real recording, whose room and microphone leave a floor under the speech (measured on
the release of 2026-12-20: pause / speaking 0.25 clean, 0.35 with noise 30 dB under the speech,
0.61 at 20 dB; white noise). A share of the training utterances gets a stationary noise floor (white, pink
or brown, as fans, hiss and rumble are) at a random level under the speech. The motion is
composed from the clean speech's prosody, so the network hears the floor and learns to ignore it.
"""

from __future__ import annotations

import numpy as np

from ...audio import speaking_power
from ...timing import SAMPLE_RATE as SR

SHARE = 0.5                    # of the training utterances that get a floor
SNR_DB = (15.0, 45.0)          # speech power over floor power, drawn uniformly
COLOURS = {"white": 0.0, "pink": 1.0, "brown": 2.0}   # power falls as 1 / f^exponent
LOWEST_HZ = 20.0               # no floor below: a microphone records no DC or drift


def coloured_noise(n: int, exponent: float, rng) -> np.ndarray:
    """n samples of unit-power noise whose power spectrum falls as 1 / f^exponent above
    LOWEST_HZ (below it, nothing: no microphone records a DC offset or sub-audio drift)."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / SR)
    audible = f >= LOWEST_HZ
    spectrum[~audible] = 0.0
    spectrum[audible] /= (f[audible] / LOWEST_HZ) ** (exponent / 2)
    noise = np.fft.irfft(spectrum, n)
    return noise / max(float(np.sqrt(np.mean(noise ** 2))), 1e-12)


def with_floor(wav: np.ndarray, snr_db: float, colour: str, rng) -> np.ndarray:
    """wav with a noise floor snr_db under its speech, clipped to [-1, 1] as a recorder would."""
    level = np.sqrt(speaking_power(wav) / 10 ** (snr_db / 10))
    noisy = wav + level * coloured_noise(len(wav), COLOURS[colour], rng)
    return np.clip(noisy, -1.0, 1.0).astype(np.float32)


def as_recorded(wav: np.ndarray, rng) -> tuple[np.ndarray, str]:
    """For a share SHARE of calls a floor at a random level and colour; else wav unchanged.
    Returns the speech and what was done (for the manifest)."""
    if rng.random() >= SHARE:
        return wav, "clean"
    snr = float(rng.uniform(*SNR_DB))
    colour = str(rng.choice(list(COLOURS)))
    return with_floor(wav, snr, colour, rng), f"{colour} noise {snr:.0f} dB under the speech"
