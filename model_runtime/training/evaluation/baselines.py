# SPDX-License-Identifier: GPL-3.0-or-later
"""The table's two baselines: the mean pose and nearest-neighbour retrieval.

Mean pose: every frame of every window is the corpus mean direction vector (the "zero
offset" output), i.e. the best constant pose under an L2 loss on directions.

Nearest-neighbour retrieval: each held-out window gets the whole 34-frame motion of the
training window whose speech is closest. Speech features of a window (from its S2AG MFCC
feature, rows 0-13 = MFCC / 1000, 71 frames):
    level   mean over time of the 14 coefficients;
    spread  their standard deviation over time;
    rhythm  an onset envelope: the positive part of the frame-to-frame rise of c0 (c0 is the
            mean log-mel energy up to a constant), summed over 14 bins of 5 frames.
Each feature is z-scored on the training windows and each block is scaled by 1/sqrt(its
size), so level, spread and rhythm weigh the same; distance is Euclidean. For a whole
utterance the speech is cut into the runtime's windows (34 frames every 30) and the
retrieved windows are joined with the runtime's 4-frame cross-fade.
"""

from __future__ import annotations

import numpy as np

from ... import mfcc as mfcc_mod
from ... import synthesis, timing
from ...errors import S2AGInputError

N_COEFFS = 14
RHYTHM_BINS = 14
RHYTHM_BIN_FRAMES = 5


def mean_pose(n_windows: int, mean_dir_vec: np.ndarray, n_frames: int = 34) -> np.ndarray:
    """(N, frames, 27) absolute direction vectors: the mean pose throughout."""
    mean = np.asarray(mean_dir_vec, np.float32).reshape(1, 1, -1)
    return np.broadcast_to(mean, (n_windows, n_frames, mean.shape[-1])).copy()


def speech_features(mfcc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 37, frames) -> the (level, spread, rhythm) blocks, unscaled."""
    m = np.asarray(mfcc, np.float64)[:, :N_COEFFS]
    if m.ndim != 3 or m.shape[2] < RHYTHM_BINS * RHYTHM_BIN_FRAMES + 1:
        raise S2AGInputError(f"MFCC windows must be (N, 37, >= 71), got {np.shape(mfcc)}")
    rise = np.maximum(0.0, np.diff(m[:, 0], axis=1))[:, :RHYTHM_BINS * RHYTHM_BIN_FRAMES]
    rhythm = rise.reshape(len(m), RHYTHM_BINS, RHYTHM_BIN_FRAMES).sum(axis=2)
    return m.mean(axis=2), m.std(axis=2), rhythm


class NearestNeighbour:
    """Retrieve the motion of the training window with the closest speech features."""

    def __init__(self, train_mfcc: np.ndarray, train_dir_vec: np.ndarray):
        blocks = speech_features(train_mfcc)
        self._centre = [b.mean(axis=0) for b in blocks]
        self._scale = [np.maximum(b.std(axis=0), 1e-8) * np.sqrt(b.shape[1]) for b in blocks]
        self._train = self._embed(blocks)
        self._motion = np.asarray(train_dir_vec, np.float32)
        if len(self._motion) != len(self._train):
            raise S2AGInputError("the training MFCC and motion windows differ in number")

    def _embed(self, blocks) -> np.ndarray:
        return np.concatenate([(b - c) / s for b, c, s in zip(blocks, self._centre, self._scale)],
                              axis=1)

    def nearest(self, mfcc: np.ndarray, chunk: int = 256) -> np.ndarray:
        """Index of the closest training window for each query window."""
        query = self._embed(speech_features(mfcc))
        train_sq = (self._train ** 2).sum(axis=1)
        out = []
        for i in range(0, len(query), chunk):
            q = query[i:i + chunk]
            dist = train_sq[None, :] - 2.0 * q @ self._train.T  # |q|^2 is constant per row
            out.append(np.argmin(dist, axis=1))
        return np.concatenate(out) if out else np.zeros(0, np.int64)

    def predict(self, mfcc: np.ndarray) -> np.ndarray:
        """(N, 34, 27) absolute direction vectors retrieved for the query windows."""
        return self._motion[self.nearest(mfcc)]

    def long_speech(self, wav16k: np.ndarray) -> np.ndarray:
        """(frames, 27) absolute directions for a whole utterance, window by window."""
        windows = synthesis.plan_windows(len(wav16k))
        feats = mfcc_mod.window_features(wav16k, [w.audio_start for w in windows],
                                         timing.WINDOW_SAMPLES)
        motion = join_windows(self.predict(feats))
        return motion[:int(np.ceil(len(wav16k) / timing.SAMPLE_RATE * timing.FPS))]


def join_windows(windows: np.ndarray) -> np.ndarray:
    """(n, 34, 27) windows 30 frames apart -> (30 n + 4, 27), overlaps cross-faded as
    synthesis does (out = prev * (4 - j) / 5 + new * (j + 1) / 5)."""
    out = np.zeros((timing.STRIDE_FRAMES * len(windows) + timing.N_SEED,
                    windows.shape[2]), np.float32)
    for k, window in enumerate(windows):
        synthesis.place_window(out[None], window[None], k)
    return out
