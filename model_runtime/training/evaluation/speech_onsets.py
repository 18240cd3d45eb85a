# SPDX-License-Identifier: GPL-3.0-or-later
"""Speech onsets the way BEAT's beat-consistency metric finds them, in numpy.

BEAT (PantoMatrix scripts/BEAT_2022/utils/metric.py, `alignment.load_audio`) runs librosa:
onset_strength -> onset_detect(backtrack=False) -> onset_backtrack to the RMS curve
("onset_bt_rms"), and scores those times. This module reproduces librosa 0.11's defaults on
top of `mfcc.mfcc_stages` (the same 2048 / 512 framing, 128 Slaney mels, power_to_db):

    envelope[t] = mean_f max(0, S_db[f, t] - S_db[f, t - 1]), shifted right by 3 frames
                  (lag 1 + n_fft / (2 hop)) and trimmed to the frame count;
    peaks       = librosa.util.peak_pick on the min-max normalised envelope with the
                  onset_detect windows (30 ms max before, 100 ms mean either side,
                  delta 0.07, 30 ms wait; in frames: 0, 1, 3, 4, 0.07, 0 at 16 kHz);
    onsets      = each peak moved back to the latest RMS local minimum at or before it,
                  then de-duplicated (several peaks can share one minimum; BEAT counts them
                  twice, we count an onset once).

Avoids importing librosa (seconds) for every evaluation; a test checks it against librosa.
"""

from __future__ import annotations

import math

import numpy as np

from ... import mfcc, timing

SAMPLE_RATE = timing.SAMPLE_RATE
HOP = mfcc.HOP_LENGTH
N_FFT = mfcc.N_FFT
_ENVELOPE_SHIFT = 1 + N_FFT // (2 * HOP)


def _frames(seconds: float, extra: int = 0) -> int:
    """librosa's `seconds * sr // hop (+ extra)`, rounded up to an integer by peak_pick."""
    return int(math.ceil(seconds * SAMPLE_RATE // HOP + extra))


PRE_MAX, POST_MAX = _frames(0.03), _frames(0.0, 1)
PRE_AVG, POST_AVG = _frames(0.10), _frames(0.10, 1)
WAIT, DELTA = _frames(0.03), 0.07


def onset_envelope(wav16k: np.ndarray) -> np.ndarray:
    """Spectral-flux onset strength per hop (librosa.onset.onset_strength at 16 kHz)."""
    return _envelope_from_db(mfcc.mfcc_stages(wav16k)["log_mel_db"])


def _envelope_from_db(s_db: np.ndarray) -> np.ndarray:
    flux = np.maximum(0.0, s_db[:, 1:] - s_db[:, :-1]).mean(axis=0)
    return np.concatenate([np.zeros(_ENVELOPE_SHIFT), flux])[:s_db.shape[1]]


def _rms(power: np.ndarray) -> np.ndarray:
    """librosa.feature.rms from a power spectrogram (1025, F): DC and Nyquist bins halved."""
    x = power.copy()
    x[0] *= 0.5
    x[-1] *= 0.5
    return np.sqrt(2.0 * x.sum(axis=0) / N_FFT ** 2)


def peak_pick(x: np.ndarray, pre_max=PRE_MAX, post_max=POST_MAX, pre_avg=PRE_AVG,
              post_avg=POST_AVG, delta=DELTA, wait=WAIT) -> np.ndarray:
    """librosa.util.peak_pick: local maxima above the local mean + delta, `wait` apart."""
    x = np.asarray(x, np.float64)
    n = np.arange(len(x))
    local_max = np.array([x[max(0, i - pre_max):i + post_max].max() for i in n])
    local_avg = np.array([x[max(0, i - pre_avg):i + post_avg].mean() for i in n])
    candidates = np.flatnonzero((x == local_max) & (x >= local_avg + delta))
    picked, next_allowed = [], 0
    for c in candidates:  # greedy, as librosa skips `wait` frames after each peak
        if c >= next_allowed:
            picked.append(c)
            next_allowed = c + wait + 1
    return np.asarray(picked, np.int64)


def backtrack(events: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """librosa.onset.onset_backtrack: each event -> the latest energy minimum at or before it."""
    e = np.asarray(energy, np.float64)
    minima = np.flatnonzero((e[1:-1] <= e[:-2]) & (e[1:-1] < e[2:])) + 1
    minima = np.unique(np.concatenate([[0], minima]))
    return minima[np.searchsorted(minima, events, side="right") - 1]


def onset_frames(wav16k: np.ndarray) -> np.ndarray:
    """Hop indices of BEAT's backtracked-to-RMS onsets (unique, sorted)."""
    stages = mfcc.mfcc_stages(wav16k)
    env = _envelope_from_db(stages["log_mel_db"])
    env = env - env.min()
    env = env / (env.max() + np.finfo(env.dtype).tiny)
    if not env.any():
        return np.zeros(0, np.int64)
    peaks = peak_pick(env)
    return np.unique(backtrack(peaks, _rms(stages["stft_power"])))


def onset_times(wav16k: np.ndarray) -> np.ndarray:
    """Speech onset times in seconds (hop 512 at 16 kHz)."""
    return onset_frames(wav16k) * HOP / SAMPLE_RATE


def envelope_times(n_frames: int) -> np.ndarray:
    return np.arange(n_frames) * HOP / SAMPLE_RATE
