# SPDX-License-Identifier: GPL-3.0-or-later
"""Motion metrics, each defined exactly once.

MAJE and MAD are what GTC's `evaluate_testset` (scripts/train.py, lines 292-310 at commit
f81004c) and S2AG's `Processor.push_samples` (processor_v2.py, lines 754-772 at 013cc48)
compute: network output + mean_dir_vec -> joint positions by `convert_dir_vec_to_pose`
(GTC scripts/utils/data_utils.py, lines 77-98: parent + length * vector, the vectors NOT
re-normalised), then

    MAJE = mean |out_joints[:, 4:] - target_joints[:, 4:]|            (frames 4-33)
    MAD  = mean |diff2(target_joints) - diff2(out_joints)|            (all 34 frames; diff2 =
                                                                       np.diff(n=2, axis=1))

over all windows, joints and coordinates (the reference's batch-size weighted running mean is
the same overall mean). Units are those of the positions; the table reports both x 1000
(bone lengths in metres -> mm and mm / frame^2).

Beat consistency follows BEAT (Liu et al., ECCV 2022; PantoMatrix scripts/BEAT_2022/utils/
metric.py, class `alignment`: `load_pose`, `GAHR`, `calculate_align`; the trainers build it as
`alignment(0.3, 2)`, i.e. sigma = 0.3 s and extrema order 2 at 15 fps):

    motion beats  = strict local minima (order 2) of the speed envelope;
    BC            = mean over speech onsets o of exp(-min_b (o - b)^2 / (2 sigma^2)).

BEAT's envelope is the right wrist's speed; ours is the mean speed of both elbows and wrists
(joints 5, 6, 8, 9), since the captured actors gesture with either hand. Speed sample t
(|p[t+1] - p[t]|) is placed at (t + 0.5) / fps, the middle of its frame pair. The speech
onsets come from `speech_onsets` (BEAT's librosa recipe).

Style diversity: the mean over windows and over pairs i < j of the K style samples of the
mean (over frames 4-33 and the 10 joints) Euclidean distance between the joint positions.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from ...skeleton import TED_BONE_LENGTHS, dir_vec_to_pose
from ...timing import FPS, N_SEED
ARM_JOINTS = (5, 6, 8, 9)        # left elbow, left wrist, right elbow, right wrist
WRIST_JOINTS = (6, 9)
BEAT_SIGMA_S = 0.3               # BEAT's alignment(0.3, 2)
BEAT_ORDER = 2
M_TO_MM = 1000.0


def joint_positions(dir_vec: np.ndarray, bone_lengths=TED_BONE_LENGTHS) -> np.ndarray:
    """(..., 27) absolute direction vectors -> (..., 10, 3) joints, as the reference converts.

    No re-normalisation (GTC's convert_dir_vec_to_pose scales the raw output).
    """
    return dir_vec_to_pose(dir_vec, bone_lengths, normalize=False).astype(np.float64)


def maje(out_joints: np.ndarray, target_joints: np.ndarray, n_seed: int = N_SEED) -> float:
    """Mean absolute joint error over the generated frames (n_seed onwards)."""
    out, target = _same_shape(out_joints, target_joints)
    return float(np.mean(np.abs(out[:, n_seed:] - target[:, n_seed:])))


def mad(out_joints: np.ndarray, target_joints: np.ndarray) -> float:
    """Mean absolute difference of the second differences (accelerations), all frames."""
    out, target = _same_shape(out_joints, target_joints)
    return float(np.mean(np.abs(np.diff(target, n=2, axis=1) - np.diff(out, n=2, axis=1))))


def _same_shape(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(f"motions must be (windows, frames, ...) of equal shape: "
                         f"{a.shape} vs {b.shape}")
    return a, b


# --------------------------------------------------------------------------- beats

def speed_envelope(joints: np.ndarray, fps: float = FPS, which=ARM_JOINTS) -> np.ndarray:
    """(..., T, 10, 3) joints -> (..., T - 1) mean speed of the chosen joints, units per
    second."""
    j = np.asarray(joints, np.float64)[..., list(which), :]
    return np.linalg.norm(np.diff(j, axis=-3), axis=-1).mean(axis=-1) * fps


def strict_local_minima(x: np.ndarray, order: int = BEAT_ORDER) -> np.ndarray:
    """Indices i with x[i] < x[i +- s] for s = 1..order (scipy argrelextrema, mode 'clip').

    Neighbours past an end are clipped to the end sample, so the two end samples never count.
    """
    x = np.asarray(x, np.float64)
    n = len(x)
    idx = np.arange(n)
    keep = np.ones(n, bool)
    for s in range(1, order + 1):
        keep &= x < x[np.clip(idx - s, 0, n - 1)]
        keep &= x < x[np.clip(idx + s, 0, n - 1)]
    return np.flatnonzero(keep)


def kinematic_beats(joints: np.ndarray, fps: float = FPS, order: int = BEAT_ORDER,
                    which=ARM_JOINTS) -> np.ndarray:
    """Motion beat times in seconds: strict local minima of the arm speed envelope."""
    speed = speed_envelope(joints, fps, which)
    return (strict_local_minima(speed, order) + 0.5) / fps


def beat_consistency(onset_times, beat_times, sigma: float = BEAT_SIGMA_S) -> float:
    """BEAT's score: mean over onsets of exp(-(distance to the nearest beat)^2 / (2 sigma^2)).

    NaN without onsets (nothing to score); 0 without motion beats (e.g. a frozen pose).
    """
    onsets = np.asarray(onset_times, np.float64).ravel()
    beats = np.asarray(beat_times, np.float64).ravel()
    if onsets.size == 0:
        return float("nan")
    if beats.size == 0:
        return 0.0
    nearest = np.min(np.abs(onsets[:, None] - beats[None, :]), axis=1)
    return float(np.mean(np.exp(-nearest ** 2 / (2.0 * sigma ** 2))))


# --------------------------------------------------------------------------- diversity

def style_diversity(samples_joints: np.ndarray, n_seed: int = N_SEED) -> float:
    """(windows, K, frames, 10, 3) joints of K style samples per window -> mean pairwise
    distance (mean over windows, pairs, frames n_seed onwards and joints of the L2 distance)."""
    s = np.asarray(samples_joints, np.float64)
    if s.ndim == 4:
        s = s[None]
    if s.ndim != 5 or s.shape[1] < 2:
        raise ValueError(f"need (windows, K >= 2, frames, joints, 3) samples, got {s.shape}")
    s = s[:, :, n_seed:]
    pair_means = [np.linalg.norm(s[:, i] - s[:, j], axis=-1).mean()
                  for i, j in combinations(range(s.shape[1]), 2)]
    return float(np.mean(pair_means))
