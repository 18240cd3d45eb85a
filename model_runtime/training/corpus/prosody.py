# SPDX-License-Identifier: GPL-3.0-or-later
"""Prosody of speech and the kinematics of motion, both on the 15 fps pose clock.

Speech: onset strength (librosa's spectral flux of the log-mel spectrogram), loudness (RMS
dB), pitch (YIN); prosodic peaks are the clear local maxima of onset strength weighted by
loudness. Arousal is summarised by three numbers per utterance: loudness of the voiced
frames, pitch range (5-95 % spread in semitones) and speaking rate (syllables per second of
speech). Motion: wrist speed (the faster of the two wrists), whose peaks are gesture strokes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from ... import align
from ...timing import FPS
from ...timing import SAMPLE_RATE as SR

HOP = 160  # 10 ms analysis hop, pooled to 15 fps
PEAK_MIN_GAP_FRAMES = 7  # 0.47 s: the main stresses, about one per phrase part
STROKE_MIN_GAP_FRAMES = 4


@dataclass
class SpeechProsody:
    onset: np.ndarray       # (T,) onset strength at 15 fps, 0..1
    loudness_db: np.ndarray  # (T,) RMS dB re full scale
    voiced: np.ndarray      # (T,) bool: speech (not pause) at this frame
    peaks: np.ndarray       # frame indices of prosodic peaks
    loudness: float         # mean dB of voiced frames
    pitch_range: float      # semitones
    rate: float             # syllables per second of speech

    @property
    def arousal_features(self) -> np.ndarray:
        return np.array([self.loudness, self.pitch_range, self.rate])


def n_frames(n_samples: int) -> int:
    return int(n_samples / SR * FPS)


def _pool(values: np.ndarray, n_out: int, how=np.max) -> np.ndarray:
    """10 ms values -> n_out frames of 1/15 s (max or mean over each frame's span)."""
    edges = np.round(np.arange(n_out + 1) * (SR / FPS) / HOP).astype(int)
    edges = np.clip(edges, 0, len(values))
    return np.array([how(values[a:max(b, a + 1)]) if a < len(values) else values[-1]
                     for a, b in zip(edges[:-1], edges[1:])])


def speech_prosody(wav16k: np.ndarray, words) -> SpeechProsody:
    import librosa  # build-time dependency only

    y = np.asarray(wav16k, np.float32)
    t = n_frames(len(y))
    onset = librosa.onset.onset_strength(y=y, sr=SR, hop_length=HOP, n_mels=64)
    onset = _pool(onset, t) / (np.percentile(onset, 99) + 1e-8)
    db = align.frame_levels_db(y, SR)
    loud = _pool(db, t, np.mean)
    voiced = speech_frames(y, t)
    if not voiced.any():  # no pause to measure the floor against: a level rule
        voiced = loud > max(np.percentile(loud, 95) - 30.0, -60.0)
    f0 = librosa.yin(y, fmin=60, fmax=400, sr=SR, frame_length=1024, hop_length=HOP)
    f0_voiced = f0[: len(db)][db[: len(f0)] > np.percentile(db, 95) - 20.0]
    semis = 12 * np.log2(np.maximum(f0_voiced, 1.0) / 100.0)
    pitch_range = float(np.subtract(*np.percentile(semis, [95, 5]))) if semis.size > 10 else 0.0
    strength = np.clip(onset, 0, 1.5) * voiced * np.clip((loud - loud.max() + 40) / 40, 0, 1)
    peaks, _ = find_peaks(strength, distance=PEAK_MIN_GAP_FRAMES, prominence=0.2)
    speech_s = max(voiced.sum() / FPS, 0.5)
    syllables = sum(align.syllable_estimate(getattr(w, "word", w)) for w in words)
    return SpeechProsody(np.clip(onset, 0, 1.5).astype(np.float32), loud.astype(np.float32),
                         voiced, peaks, float(loud[voiced].mean()) if voiced.any() else -60.0,
                         pitch_range, syllables / speech_s)


def speech_frames(wav16k: np.ndarray, n_out: int) -> np.ndarray:
    """(n_out,) bool: the frame lies in a stretch of speech (`align.speech_segments`, which
    measures speech against the recording's own floor, so digital silence between
    utterances is a pause even when the speech carries a DC offset)."""
    out = np.zeros(n_out, bool)
    for a, b in align.speech_segments(wav16k, SR):
        out[int(np.floor(a * FPS)):int(np.ceil(b * FPS))] = True
    return out


def wrist_speed(positions: np.ndarray) -> np.ndarray:
    """(T,) speed of the faster wrist (joints 6 and 9), m/s, lightly smoothed."""
    v = np.diff(positions[:, [6, 9]], axis=0, prepend=positions[:1, [6, 9]])
    speed = np.linalg.norm(v, axis=-1).max(-1) * FPS
    kernel = np.array([1.0, 2.0, 1.0]) / 4
    return np.convolve(np.pad(speed, 1, mode="edge"), kernel, mode="valid")


def strokes(speed: np.ndarray) -> np.ndarray:
    """Frames of gesture strokes: clear peaks of wrist speed."""
    if speed.size < 3:
        return np.zeros(0, int)
    floor = max(0.15, 0.25 * float(np.percentile(speed, 90)))
    peaks, _ = find_peaks(speed, distance=STROKE_MIN_GAP_FRAMES, height=floor,
                          prominence=0.1 * max(float(speed.max()), 1e-3))
    return peaks


def percentile_rank(values: np.ndarray) -> np.ndarray:
    """0..1 rank of each value among all of them (ties share the mean rank)."""
    values = np.asarray(values, np.float64)
    if values.size <= 1:
        return np.full(values.shape, 0.5)
    order = values.argsort(kind="stable")
    ranks = np.empty(values.size)
    ranks[order] = np.arange(values.size)
    return ranks / (values.size - 1)


def arousal_scores(features: np.ndarray) -> np.ndarray:
    """(N, 3) loudness, pitch range, rate -> (N,) arousal 0..1 (rank of the mean z-score)."""
    f = np.asarray(features, np.float64)
    z = (f - f.mean(0)) / (f.std(0) + 1e-8)
    return percentile_rank(z.mean(1))
