# SPDX-License-Identifier: GPL-3.0-or-later
"""The S2AG audio feature: 14 librosa-style MFCCs / 1000 plus coefficient-axis "deltas", 37 rows.

This reproduces, in numpy alone, what the authors' `get_mfcc_features(audio, sr, 14)` feeds the
model: `librosa.feature.mfcc` at 16 kHz with librosa 0.11 defaults (n_fft 2048, hop 512,
periodic Hann window, centred frames padded with zeros, power spectrogram, 128 Slaney mel bands
0-8 kHz with Slaney area normalisation, power_to_db with ref 1, amin 1e-10, top_db 80,
orthonormal DCT-II keeping 14), divided by 1000; then d1 = m[2:] - m[1:-1] and
d2 = d1[1:] - d1[:-1] along the *coefficient* axis; feature = [m; d1; d2], 37 x frames, with
frames = 1 + n_samples // 512. `pad_mode="reflect"` gives the librosa < 0.9 behaviour.

`window_features` is the inference hot path: all model windows in one vectorised pass, each
window clipped at 80 dB below its *own* maximum, as when computed one by one.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .audio import as_mono_float
from .errors import S2AGInputError
from .timing import SAMPLE_RATE, WINDOW_SAMPLES

N_FFT = 2048
HOP_LENGTH = 512
N_MELS = 128
N_MFCC = 14
FEATURE_ROWS = 3 * N_MFCC - 5  # 14 + 12 + 11 = 37
MFCC_SCALE = 1000.0
AMIN = 1e-10
TOP_DB = 80.0
PAD_MODES = ("constant", "reflect")

# Frames that go through the FFT together: bounds memory on long inputs and keeps the
# working set in cache (4 model windows of 71 frames).
_FRAMES_PER_CHUNK = 288


def frame_count(n_samples: int) -> int:
    """MFCC frames for `n_samples` of audio (centred frames, hop 512)."""
    return 1 + int(n_samples) // HOP_LENGTH


# --------------------------------------------------------------------------------------------
# Constant matrices


def hz_to_mel(hz):
    """Slaney mel scale (librosa's htk=False): linear below 1 kHz, logarithmic above."""
    hz = np.asarray(hz, dtype=np.float64)
    linear = hz / (200.0 / 3)
    log_part = 15.0 + np.log(np.maximum(hz, 1e-300) / 1000.0) / (np.log(6.4) / 27.0)
    return np.where(hz >= 1000.0, log_part, linear)


def mel_to_hz(mel):
    """Inverse of `hz_to_mel`."""
    mel = np.asarray(mel, dtype=np.float64)
    linear = mel * (200.0 / 3)
    log_part = 1000.0 * np.exp((np.log(6.4) / 27.0) * (mel - 15.0))
    return np.where(mel >= 15.0, log_part, linear)


@lru_cache(maxsize=1)
def mel_filterbank() -> np.ndarray:
    """(128, 1025) float32 Slaney mel filterbank for 16 kHz / n_fft 2048, as librosa builds it.

    Triangles between consecutive mel-spaced edge frequencies, scaled by 2 / bandwidth (Hz) so
    each filter has about unit area. Rounded to float32 before the scaling, like librosa.
    """
    bin_hz = np.fft.rfftfreq(N_FFT, d=1.0 / SAMPLE_RATE)
    edges_hz = mel_to_hz(np.linspace(hz_to_mel(0.0), hz_to_mel(SAMPLE_RATE / 2), N_MELS + 2))
    widths = np.diff(edges_hz)
    distance = edges_hz[:, None] - bin_hz[None, :]
    rising = -distance[:-2] / widths[:-1, None]
    falling = distance[2:] / widths[1:, None]
    triangles = np.maximum(0.0, np.minimum(rising, falling)).astype(np.float32)
    area_norm = 2.0 / (edges_hz[2:] - edges_hz[:-2])
    bank = (triangles * area_norm[:, None]).astype(np.float32)
    bank.flags.writeable = False
    return bank


@lru_cache(maxsize=1)
def _mel_plan() -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The filterbank as two sparse "combs": even and odd filters never overlap themselves.

    Per parity: the weight of every FFT bin in its one filter of that parity, and the first bin
    of each filter, so `np.add.reduceat` sums each filter's bins. About 2,000 of the 131,200
    weights are non-zero, so this is several times faster than the dense product.
    """
    bank = mel_filterbank().astype(np.float64)
    plan = []
    for parity in (0, 1):
        rows = bank[parity::2]
        if (np.count_nonzero(rows, axis=0) > 1).any() or not (rows > 0).any(axis=1).all():
            raise AssertionError("mel filters overlap within a parity; the comb plan is invalid")
        first_bin = np.argmax(rows > 0, axis=1)
        plan.append((rows.sum(axis=0), first_bin))
    return tuple(plan)


@lru_cache(maxsize=1)
def _hann_window() -> np.ndarray:
    """Periodic Hann window of length n_fft (scipy's get_window('hann', n, fftbins=True))."""
    return 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(N_FFT) / N_FFT)


@lru_cache(maxsize=1)
def _dct_matrix() -> np.ndarray:
    """(128, 14) orthonormal DCT-II basis: log-mel (..., 128) @ it = MFCC (..., 14)."""
    n = np.arange(N_MELS)
    k = np.arange(N_MFCC)
    basis = np.cos(np.pi * k[None, :] * (2 * n[:, None] + 1) / (2 * N_MELS))
    basis *= np.sqrt(2.0 / N_MELS)
    basis[:, 0] = np.sqrt(1.0 / N_MELS)
    return basis


# --------------------------------------------------------------------------------------------
# The pipeline on a batch of equal-length signals, (N, samples) float64, frames-last inside.


def _frames(signals: np.ndarray, pad_mode: str) -> np.ndarray:
    """(N, frames, n_fft) view of centred frames: n_fft // 2 padding each side, hop 512."""
    pad = N_FFT // 2
    padded = np.pad(signals, ((0, 0), (pad, pad)), mode=pad_mode)
    return sliding_window_view(padded, N_FFT, axis=-1)[:, ::HOP_LENGTH]


def _power_spectrum(frames: np.ndarray) -> np.ndarray:
    """|rfft(window * frame)|^2, (N, frames, 1025) float64."""
    spectrum = np.fft.rfft(frames * _hann_window(), axis=-1)
    return spectrum.real ** 2 + spectrum.imag ** 2


def _mel_power(power: np.ndarray) -> np.ndarray:
    """Mel filterbank applied to the last axis: (..., 1025) -> (..., 128)."""
    mel = np.empty(power.shape[:-1] + (N_MELS,))
    for parity, (weights, first_bin) in enumerate(_mel_plan()):
        mel[..., parity::2] = np.add.reduceat(power * weights, first_bin, axis=-1)
    return mel


def _power_to_db(mel: np.ndarray) -> np.ndarray:
    """10 log10(max(amin, S)) (ref 1), floored at 80 dB below each item's own maximum."""
    db = 10.0 * np.log10(np.maximum(AMIN, mel))
    peak = db.max(axis=(-2, -1), keepdims=True)
    return np.maximum(db, peak - TOP_DB)


def _feature_rows(raw_mfcc: np.ndarray) -> np.ndarray:
    """(..., 14, frames) raw MFCC -> (..., 37, frames): [m; d1; d2] with m = raw / 1000."""
    m = raw_mfcc / MFCC_SCALE
    d1 = m[..., 2:, :] - m[..., 1:-1, :]
    d2 = d1[..., 1:, :] - d1[..., :-1, :]
    return np.concatenate((m, d1, d2), axis=-2)


def _batch_stages(signals: np.ndarray, pad_mode: str) -> dict[str, np.ndarray]:
    """Every stage for a (N, samples) batch, each (N, rows, frames) like librosa's layout."""
    power = _power_spectrum(_frames(signals, pad_mode))
    mel = _mel_power(power)
    log_mel = _power_to_db(mel)
    raw = log_mel @ _dct_matrix()
    stages = {"stft_power": power, "mel_power": mel, "log_mel_db": log_mel, "raw_mfcc": raw}
    stages = {name: np.swapaxes(value, -1, -2) for name, value in stages.items()}
    stages["feature"] = _feature_rows(stages["raw_mfcc"])
    return stages


def _mel_spectrogram(signals: np.ndarray, pad_mode: str) -> np.ndarray:
    """(N, samples) -> (N, frames, 128) mel power, FFT-ing a bounded block of frames at a time."""
    frames = _frames(signals, pad_mode)
    n_items, n_frames = frames.shape[:2]
    items_step = max(1, _FRAMES_PER_CHUNK // n_frames)
    mel = np.empty((n_items, n_frames, N_MELS))
    for item in range(0, n_items, items_step):
        for frame in range(0, n_frames, _FRAMES_PER_CHUNK):
            block = (slice(item, item + items_step), slice(frame, frame + _FRAMES_PER_CHUNK))
            mel[block] = _mel_power(_power_spectrum(frames[block]))
    return mel


def _batch_features(signals: np.ndarray, pad_mode: str) -> np.ndarray:
    """(N, samples) -> (N, 37, frames) float32, only keeping what the feature needs."""
    log_mel = _power_to_db(_mel_spectrogram(signals, pad_mode))
    raw = np.swapaxes(log_mel @ _dct_matrix(), -1, -2)
    return _feature_rows(raw).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Public entry points


def mfcc_feature(wav16k: np.ndarray, pad_mode: str = "constant") -> np.ndarray:
    """The (37, 1 + n // 512) float32 S2AG feature of a 1-D float signal at 16 kHz."""
    signal = _check_signal(wav16k)
    return _batch_features(signal[None, :], _check_pad_mode(pad_mode))[0]


def mfcc_stages(wav16k: np.ndarray, pad_mode: str = "constant") -> dict[str, np.ndarray]:
    """Every stage of `mfcc_feature` in float64, laid out like librosa (rows x frames).

    Keys: stft_power (1025, F), mel_power (128, F), log_mel_db (128, F), raw_mfcc (14, F,
    before / 1000) and feature (37, F). For tests and debugging; `mfcc_feature` is leaner.
    """
    signal = _check_signal(wav16k)
    stages = _batch_stages(signal[None, :], _check_pad_mode(pad_mode))
    return {name: value[0] for name, value in stages.items()}


def window_features(wav16k: np.ndarray, starts, n_samples: int = WINDOW_SAMPLES,
                    pad_mode: str = "constant") -> np.ndarray:
    """Features of N windows wav16k[s:s + n_samples] (zero-padded past the end): (N, 37, F).

    Equals stacking `mfcc_feature` of each zero-padded window (F = 71 for 36,266 samples),
    computed in one vectorised pass. Only the span the windows cover is converted and
    padded, so memory follows the windows asked for, not the length of the speech.
    """
    raw = np.asarray(wav16k)
    if raw.ndim != 1 or raw.size == 0:
        _check_signal(raw)  # says what is wrong with it
    pad_mode = _check_pad_mode(pad_mode)
    n_samples = _check_window_length(n_samples)
    starts = _check_starts(starts, raw.size)
    if starts.size == 0:
        return np.zeros((0, FEATURE_ROWS, frame_count(n_samples)), np.float32)
    lo, hi = int(starts.min()), int(starts.max()) + n_samples
    span = _check_signal(raw[lo:hi]) if lo < raw.size else np.zeros(0)
    padded = np.concatenate((span, np.zeros(hi - lo - span.size)))
    windows = sliding_window_view(padded, n_samples)[starts - lo]
    return _batch_features(windows, pad_mode)


def mfcc_feature_librosa(wav16k: np.ndarray, pad_mode: str = "constant") -> np.ndarray:
    """The same feature computed with librosa, the way the reference does (needs librosa).

    A reference for tests; the runtime never calls it.
    """
    import librosa  # optional dependency: only this reference path needs it

    _check_signal(wav16k)
    signal = np.asarray(wav16k)  # librosa keeps float32 / float64 as given, like the reference
    raw = librosa.feature.mfcc(y=signal, sr=SAMPLE_RATE, n_mfcc=N_MFCC,
                               pad_mode=_check_pad_mode(pad_mode))
    m = raw / MFCC_SCALE
    d1 = m[2:] - m[1:-1]
    d2 = d1[1:] - d1[:-1]
    return np.vstack((m, d1, d2)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Argument checks


def _check_signal(wav16k) -> np.ndarray:
    signal = as_mono_float(wav16k, "MFCC input")
    if signal.size == 0:
        raise S2AGInputError("MFCC input is empty (0 samples); pass 16 kHz speech samples")
    if not np.isfinite(signal).all():
        raise S2AGInputError(
            "MFCC input contains NaN or infinite samples; check the audio with "
            "model_runtime.audio.validate_speech first"
        )
    return signal


def _check_pad_mode(pad_mode: str) -> str:
    if pad_mode not in PAD_MODES:
        raise S2AGInputError(f"pad_mode must be one of {PAD_MODES}, got {pad_mode!r}")
    return pad_mode


def _check_window_length(n_samples) -> int:
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
            or n_samples <= 0:
        raise S2AGInputError(f"window length must be a positive integer, got {n_samples!r}")
    return int(n_samples)


def _check_starts(starts, n_available: int) -> np.ndarray:
    starts = np.asarray(starts)
    if starts.ndim != 1 or (starts.size and starts.dtype.kind not in "iu"):
        raise S2AGInputError(
            f"window starts must be a 1-D sequence of integer sample indices, got "
            f"shape {starts.shape} dtype {starts.dtype}"
        )
    starts = starts.astype(np.int64)
    if starts.size and (starts.min() < 0 or starts.max() > n_available):
        raise S2AGInputError(
            f"window starts must lie in [0, {n_available}] (the signal length), got "
            f"{starts.min()}..{starts.max()}"
        )
    return starts
