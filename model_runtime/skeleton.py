# SPDX-License-Identifier: GPL-3.0-or-later
"""The 10-joint upper body of the TED Gesture convention, written down once.

Frame (TED, the data the model sees): x toward the speaker's RIGHT, y DOWN,
z FORWARD (the way the speaker faces). x cross y = z, so it is right-handed.
Joints 4-6 are the speaker's own LEFT shoulder/elbow/wrist, 7-9 the RIGHT ones
(VideoPose3D's H36M order puts the left arm first), so the left shoulder sits at
x < 0.

Blender's character convention faces -Y with its left at +X and Z up. The map
TED -> Blender is (x, y, z) -> (-x, -z, -y): a proper rotation (det +1), so no
mirror and joints 4-6 drive the rig's .L bones. (The authors' own renderer used
(x, -z, -y) and drove .R bones: two mirrors. We do not copy that.)
"""

from __future__ import annotations

import numpy as np

from .errors import S2AGInputError

JOINT_NAMES = (
    "spine", "neck", "nose", "head",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)
N_JOINTS = 10
N_BONES = 9
POSE_DIM = 27
LEFT_ARM = (4, 5, 6)
RIGHT_ARM = (7, 8, 9)

# (parent joint, child joint) per bone, and the reference's bone lengths.
BONES = ((0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (5, 6), (1, 7), (7, 8), (8, 9))
TED_BONE_LENGTHS = np.array([0.26, 0.18, 0.14, 0.22, 0.36, 0.33, 0.22, 0.36, 0.33], np.float32)

# Graph over the 9 bones for the affective encoder, and its body parts.
BONE_GRAPH_EDGES = ((0, 1), (1, 2), (0, 3), (3, 4), (4, 5), (0, 6), (6, 7), (7, 8))
BODY_PARTS = ((0, 1, 2), (3, 4, 5), (6, 7, 8))
BODY_PART_EDGES = ((0, 1), (0, 2))

# Mean direction vectors and pose of the TED Gesture data (the reference config).
TED_MEAN_DIR_VEC = np.array([
    0.0154009, -0.9690125, -0.0884354, -0.0022264, -0.8655276, 0.4342174, -0.0035145,
    -0.8755367, -0.4121039, -0.9236511, 0.3061306, -0.0012415, -0.5155854, 0.8129665,
    0.0871897, 0.2348464, 0.1846561, 0.8091402, 0.9271948, 0.2960011, -0.013189,
    0.5233978, 0.8092403, 0.0725451, -0.2037076, 0.1924306, 0.8196916], np.float32)
TED_MEAN_POSE = np.array([
    3.06e-05, 0.0004946, 0.0008437, 0.0033759, -0.2051629, -0.0143453, 0.0031566,
    -0.3054764, 0.0411491, 0.0029072, -0.4254303, -0.001311, -0.1458413, -0.1505532,
    -0.0138192, -0.2835603, 0.0670333, 0.0107002, -0.2280813, 0.112117, 0.2087789,
    0.1523502, -0.1521499, -0.0161503, 0.291909, 0.0644232, 0.0040145, 0.2452035,
    0.1115339, 0.2051307], np.float32)

# TED -> Blender: (x, y, z) -> (-x, -z, -y). Rows are Blender axes.
TED_TO_BLENDER = np.array([[-1, 0, 0], [0, 0, -1], [0, -1, 0]], np.float32)
MIRROR_JOINTS = (0, 1, 2, 3, 7, 8, 9, 4, 5, 6)
MIRROR_BONES = (0, 1, 2, 6, 7, 8, 3, 4, 5)


def convention() -> dict:
    """The convention as plain data, stored with every weights file."""
    return {
        "name": "ted_gesture_10",
        "joints": list(JOINT_NAMES),
        "bones": [[p, c, float(length)] for (p, c), length in zip(BONES, TED_BONE_LENGTHS)],
        "frame": "x = speaker's right, y = down, z = forward; right-handed",
        "joints_4_6": "left",
        "to_blender": "(x, y, z) -> (-x, -z, -y)",
    }


def _bone_vectors(dir_vec: np.ndarray) -> np.ndarray:
    """Accept (..., 27) or (..., 9, 3); return (..., 9, 3) float32."""
    d = np.asarray(dir_vec, dtype=np.float32)
    if d.shape[-1] == POSE_DIM:
        return d.reshape(d.shape[:-1] + (N_BONES, 3))
    if d.shape[-2:] == (N_BONES, 3):
        return d
    raise S2AGInputError(f"direction vectors must be (..., 27) or (..., 9, 3); got {d.shape}")


def dir_vec_to_pose(dir_vec: np.ndarray, bone_lengths=TED_BONE_LENGTHS,
                    normalize: bool = True) -> np.ndarray:
    """(..., 27) direction vectors -> (..., 10, 3) joints, joint 0 at the origin (paper eq. 11).

    The network output is not unit length; eq. 11 normalises it before scaling
    (normalize=False reproduces the reference renderer, which does not).
    """
    d = _bone_vectors(dir_vec)
    if normalize:
        d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-8)
    lengths = np.asarray(bone_lengths, np.float32)
    joints = np.zeros(d.shape[:-2] + (N_JOINTS, 3), np.float32)
    for b, (p, c) in enumerate(BONES):  # bones are listed parent-first
        joints[..., c, :] = joints[..., p, :] + lengths[b] * d[..., b, :]
    return joints


def pose_to_dir_vec(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 10, 3) joints -> ((..., 27) unit direction vectors, (..., 9) bone lengths)."""
    j = np.asarray(joints, np.float32)
    if j.shape[-2:] != (N_JOINTS, 3):
        raise S2AGInputError(f"joint positions must be (..., 10, 3); got {j.shape}")
    parents, children = np.array(BONES).T
    vec = j[..., children, :] - j[..., parents, :]
    length = np.linalg.norm(vec, axis=-1)
    if np.any(length < 1e-8):
        raise S2AGInputError("a bone has zero length: two joints coincide in the input pose")
    unit = vec / length[..., None]
    return unit.reshape(j.shape[:-2] + (POSE_DIM,)), length


def ted_to_blender(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) from the TED frame into Blender's character frame."""
    return np.asarray(v, np.float32) @ TED_TO_BLENDER.T


def mirror_dir_vec(dir_vec: np.ndarray) -> np.ndarray:
    """Swap the speaker's sides: negate x and exchange the left and right arm bones."""
    d = _bone_vectors(dir_vec)
    out = d[..., list(MIRROR_BONES), :].copy()
    out[..., 0] *= -1.0
    return out.reshape(np.shape(dir_vec))


def spine_lean_ok(joints: np.ndarray) -> bool:
    """The reference's MotionPreprocessor spine check on (F, 10, 3) TED-frame joints: the
    spine (joint 0 to 1) may lean at most 30 degrees from up, 20 on average."""
    spine = joints[:, 1] - joints[:, 0]
    cos = -spine[:, 1] / np.maximum(np.linalg.norm(spine, axis=-1), 1e-8)
    deg = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return bool(deg.max() <= 30 and deg.mean() <= 20)
