# SPDX-License-Identifier: GPL-3.0-or-later
"""Bandai Namco motion: the converted 15 fps npz, and a BVH reader for raw files.

The npz (../shared/data/motion/bandai_upper10_15fps.npz) already holds the clips in the
TED 10-joint frame. `read_bvh` + `bvh_to_ted10` convert a raw dataset BVH the same way, so
extra BVH files can join a corpus. Conventions (data README, section 1.3): Y up, cm, every
joint has 6 channels whose positions *replace* the OFFSET, local transform T(pos) Rz Rx Ry
in channel order; TED frame: origin at Chest, Hips yaw removed, x = -X, y = -Y, z = Z, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...bvh import Bvh, bvh_forward_kinematics, read_bvh
from ...errors import S2AGInputError
from ...skeleton import BONES

# TED joint -> BVH joint; joint 3 (head top) is made up from the Head's rotation.
TED_SOURCE_JOINTS = ("Chest", "Neck", "Head", None, "UpperArm_L", "LowerArm_L", "Hand_L",
                     "UpperArm_R", "LowerArm_R", "Hand_R")
HEAD_TOP_OFFSET_CM = 18.0
YAW_JOINTS = ("Hips", "UpperLeg_L", "UpperLeg_R")
REQUIRED_JOINTS = tuple(j for j in TED_SOURCE_JOINTS if j) + YAW_JOINTS
# Not gestures to pair with speech: walking swings the arms with the gait, a bow bends the
# whole trunk (the reference drops windows whose spine bends more than 30 degrees).
NON_GESTURE_CONTENT = ("walk", "bow")


@dataclass
class MotionClip:
    name: str
    content: str
    style: str
    actor: str
    positions: np.ndarray  # (T, 10, 3) metres, TED frame, 15 fps

    @property
    def style_label(self) -> str:
        """The speaker style this clip trains: its (actor, style) pair."""
        return f"{self.actor}/{self.style}"


# --------------------------------------------------------------------------- the npz


def load_npz_clips(path, skip_content=NON_GESTURE_CONTENT) -> list[MotionClip]:
    """All clips of the converted dataset (plain arrays, no pickles), walking left out."""
    try:
        with np.load(path, allow_pickle=False) as d:
            pos, starts = d["positions"], d["clip_start"]
            names, content = d["clip_name"], d["content"]
            style, actor = d["style"], d["actor"]
    except (OSError, KeyError, ValueError) as exc:
        raise S2AGInputError(f"{path}: not a readable Bandai motion npz ({exc})") from None
    clips = []
    for i in range(len(names)):
        if str(content[i]) in skip_content:
            continue
        clips.append(MotionClip(str(names[i]), str(content[i]), str(style[i]), str(actor[i]),
                                np.asarray(pos[starts[i]:starts[i + 1]], np.float32)))
    return clips


def labels_from_name(stem: str) -> tuple[str, str, str]:
    """'dataset-2_wave-left-hand_feminine_001' -> ('dataset-2', 'wave-left-hand', 'feminine')."""
    parts = stem.split("_")
    if len(parts) < 4 or not parts[0].startswith("dataset-"):
        raise S2AGInputError(f"{stem}: BVH name is not dataset-N_content_style_NNN")
    return parts[0], parts[1], parts[2]


def bvh_to_ted10(bvh: Bvh, source: str = "BVH") -> dict:
    """The 10 TED joints of every frame: positions (F, 10, 3) m in the TED frame at the file's
    rate (no low-pass), world10_cm (F, 10, 3) and the removed Hips yaw (F,) in radians."""
    missing = [j for j in REQUIRED_JOINTS if j not in bvh.names]
    if missing:
        raise S2AGInputError(f"{source}: the skeleton lacks joint(s) {', '.join(missing)} "
                             "needed for the 10-joint upper body")
    pos, rot = bvh_forward_kinematics(bvh)
    idx = {name: i for i, name in enumerate(bvh.names)}
    head = idx["Head"]
    head_top = pos[:, head] + rot[:, head] @ np.array([HEAD_TOP_OFFSET_CM, 0.0, 0.0])
    world = np.stack([head_top if name is None else pos[:, idx[name]]
                      for name in TED_SOURCE_JOINTS], axis=1)
    lateral = pos[:, idx["UpperLeg_L"]] - pos[:, idx["UpperLeg_R"]]
    lateral[:, 1] = 0.0
    forward = np.cross(lateral, np.array([0.0, 1.0, 0.0]))
    yaw = np.arctan2(forward[:, 0], forward[:, 2])
    c, s = np.cos(-yaw), np.sin(-yaw)  # rotate by -yaw about +Y: facing goes onto +Z
    undo = np.stack([np.stack([c, 0 * c, s], -1), np.stack([0 * c, 1 + 0 * c, 0 * c], -1),
                     np.stack([-s, 0 * c, c], -1)], -2)
    local = np.einsum("fij,fkj->fki", undo, world - world[:, :1])
    ted = local * np.array([-1.0, -1.0, 1.0]) / 100.0
    return {"positions": ted.astype(np.float32), "world10_cm": world.astype(np.float32),
            "yaw_rad": yaw.astype(np.float32)}


def downsample_30_to_15(positions: np.ndarray) -> np.ndarray:
    """The dataset's 30 -> 15 fps step: [1, 2, 1] / 4 low-pass (edges replicated), every 2nd."""
    p = np.concatenate([positions[:1], positions, positions[-1:]])
    smooth = (p[:-2] + 2 * p[1:-1] + p[2:]) / 4
    return smooth[::2].astype(np.float32)


def load_bvh_clip(path, actor: str = "extra-bvh") -> MotionClip:
    """A raw dataset BVH as a 15 fps clip (labels from the file name)."""
    path = Path(path)
    _, content, style = labels_from_name(path.stem)
    bvh = read_bvh(path)
    ted = bvh_to_ted10(bvh, str(path))
    fps = 1.0 / bvh.frame_time if bvh.frame_time > 0 else 0.0
    if abs(fps - 30.0) > 0.5:
        raise S2AGInputError(f"{path}: {fps:.1f} fps; the dataset's BVH files are 30 fps")
    positions = downsample_30_to_15(ted["positions"])
    if not np.isfinite(positions).all():
        raise S2AGInputError(f"{path}: non-finite joint positions")
    return MotionClip(path.stem, content, style, actor, positions)


def bone_lengths(clips: list[MotionClip]) -> np.ndarray:
    """Mean length of the 9 bones over all frames, metres."""
    parents, children = np.array(BONES).T
    total, count = np.zeros(9), 0
    for c in clips:
        total += np.linalg.norm(c.positions[:, children] - c.positions[:, parents], axis=-1).sum(0)
        count += len(c.positions)
    return (total / max(count, 1)).astype(np.float32)
