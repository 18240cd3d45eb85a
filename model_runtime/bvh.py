# SPDX-License-Identifier: GPL-3.0-or-later
"""BVH files, bpy-free: read any BVH, write the generated 10-joint motion, take a seed pose.

The 10-joint skeleton as BVH: one joint per generated bone, sitting at the bone's parent
joint and turning it, so every bone can point anywhere (the three bones that leave the neck
base are three joints at the same place: Neck, LeftCollar, RightCollar, all children of
Spine). Frame: Y up, the character faces +Z (what Blender's importer expects by default,
-Z forward / Y up), centimetres. From the TED frame that is (x, y, z) -> (-x, -y, z).
Rotation channels Z X Y: local rotation Rz @ Rx @ Ry, as most BVH tools write them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import bone_map, retarget
from .atomic_file import write_atomically
from .errors import S2AGInputError
from .skeleton import BONES, TED_BONE_LENGTHS, TED_MEAN_DIR_VEC

# TED frame -> BVH frame (Y up, facing +Z): a proper rotation.
TED_TO_BVH = np.diag([-1.0, -1.0, 1.0])
# BVH joints of the 10-joint skeleton, one per TED bone (same order as skeleton.BONES).
TEN_JOINT_NAMES = ("Spine", "Neck", "Head", "LeftCollar", "LeftUpperArm", "LeftForeArm",
                   "RightCollar", "RightUpperArm", "RightForeArm")
ROOT_HEIGHT_CM = 110.0   # the spine joint's height, so the figure stands above the floor


@dataclass
class Bvh:
    names: list          # joint names in file order (End Sites excluded)
    parents: list        # parent index per joint, -1 for the root
    offsets: np.ndarray  # (J, 3)
    channels: list       # per joint, its channel names
    frames: np.ndarray   # (F, total channels)
    frame_time: float
    end_sites: dict = field(default_factory=dict)   # joint index -> End Site offset (3,)


# --------------------------------------------------------------------------- reading

_NAME_LINE = re.compile(r"^(\s*(?:ROOT|JOINT))\s+(.+?)\s*$", re.MULTILINE)


def _tokens(text: str) -> list[str]:
    # Joint names may hold spaces (3ds Max's "Bip01 L UpperArm"): joined with "_", as
    # Blender's importer names them.
    text = _NAME_LINE.sub(lambda m: m.group(1) + " " + "_".join(m.group(2).split()), text)
    return text.replace("{", " { ").replace("}", " } ").split()


def read_bvh(path) -> Bvh:
    """Parse a BVH file; S2AGInputError names the file and what is wrong with it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise S2AGInputError(f"{path}: cannot read the BVH file ({exc})") from None
    head, sep, motion = text.partition("MOTION")
    if not sep or "HIERARCHY" not in head:
        raise S2AGInputError(f"{path}: no HIERARCHY and MOTION sections, not a BVH file")
    try:
        bvh = _parse_hierarchy(_tokens(head))
        bvh.frames, bvh.frame_time = _parse_motion(motion, sum(map(len, bvh.channels)))
    except (ValueError, IndexError) as exc:
        raise S2AGInputError(f"{path}: malformed BVH ({exc})") from None
    return bvh


def _parse_hierarchy(tok: list[str]) -> Bvh:
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack, i, pending_end = [], 0, False
    while i < len(tok):
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            names.append(tok[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            pending_end = True
            i += 2  # "End Site"
        elif t == "{":
            stack.append(None if pending_end else len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            pending_end = False
            i += 1
        elif t == "OFFSET":
            values = [float(v) for v in tok[i + 1:i + 4]]
            if pending_end:
                end_sites[[s for s in stack if s is not None][-1]] = np.array(values)
            else:
                offsets.append(values)
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            channels.append(tok[i + 2:i + 2 + n])
            i += 2 + n
        else:
            i += 1
    if not names or len(offsets) != len(names) or len(channels) != len(names):
        raise ValueError("joint, OFFSET and CHANNELS counts differ")
    return Bvh(names, parents, np.array(offsets, np.float64), channels, None, 0.0, end_sites)


def _parse_motion(text: str, n_channels: int) -> tuple[np.ndarray, float]:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    n_frames = int(lines[0].split(":")[1])
    frame_time = float(lines[1].split(":")[1])
    rows = np.array([[float(v) for v in ln.split()] for ln in lines[2:2 + n_frames]])
    if rows.shape != (n_frames, n_channels):
        raise ValueError(f"expected {n_frames} frames of {n_channels} values, got {rows.shape}")
    return rows, frame_time


def _axis_rotation(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {"X": ((one, zero, zero), (zero, c, -s), (zero, s, c)),
            "Y": ((c, zero, s), (zero, one, zero), (-s, zero, c)),
            "Z": ((c, -s, zero), (s, c, zero), (zero, zero, one))}[axis]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def bvh_forward_kinematics(bvh: Bvh) -> tuple[np.ndarray, np.ndarray]:
    """World positions (F, J, 3) and world rotations (F, J, 3, 3) of every joint."""
    n_frames = len(bvh.frames)
    pos = np.zeros((n_frames, len(bvh.names), 3))
    rot = np.zeros((n_frames, len(bvh.names), 3, 3))
    col = 0
    for j, chans in enumerate(bvh.channels):
        values = bvh.frames[:, col:col + len(chans)]
        col += len(chans)
        local_t = np.broadcast_to(bvh.offsets[j], (n_frames, 3)).copy()
        local_r = np.broadcast_to(np.eye(3), (n_frames, 3, 3)).copy()
        for k, ch in enumerate(chans):
            if ch.endswith("position"):
                local_t[:, "XYZ".index(ch[0])] = values[:, k]  # replaces the OFFSET
            elif ch.endswith("rotation"):
                local_r = local_r @ _axis_rotation(ch[0], values[:, k])
        p = bvh.parents[j]
        if p < 0:
            pos[:, j], rot[:, j] = local_t, local_r
        else:
            pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
            rot[:, j] = rot[:, p] @ local_r
    return pos, rot


# --------------------------------------------------------------------------- writing

def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) taking unit vectors a onto b by the shortest turn
    (retarget.swing_between; for opposite vectors a half turn about an axis across a)."""
    across = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    across /= np.linalg.norm(across, axis=-1, keepdims=True)
    return retarget.matrix_from_quat(retarget.swing_between(a, b, across))


def _continuous_rotations(rest: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(F, J, 3, 3) rotations taking each rest direction (J, 3) onto d (F, J, 3): frame 0 by
    the shortest turn, every later frame by turning the previous frame's rotation the
    shortest way onto the new direction. Always the shortest turn from rest would flip by
    180 degrees where a bone passes the direction opposite its rest."""
    out = np.empty(d.shape[:2] + (3, 3))
    out[0] = _swing(rest, d[0])
    for f in range(1, len(d)):
        now = np.einsum("jab,jb->ja", out[f - 1], rest)       # where last frame put the bone
        out[f] = _swing(now, d[f]) @ out[f - 1]
    return out


def _euler_zxy(r: np.ndarray) -> np.ndarray:
    """Degrees (z, x, y) with r = Rz @ Rx @ Ry for (F, J, 3, 3): of the two solutions, each
    frame takes the one nearest the previous frame's angles (no jumps near x = +-90, no
    360-degree wraps), so tools that interpolate the channels do not spin the bones."""
    x = np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
    y = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    z = np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    first = np.stack([z, x, y], -1)                                    # (F, J, 3)
    second = np.stack([z + np.pi, np.pi - x, y + np.pi], -1)
    out = np.empty_like(first)
    out[0] = first[0]
    two_pi = 2 * np.pi
    for f in range(1, len(first)):
        prev = out[f - 1]
        a = first[f] + two_pi * np.round((prev - first[f]) / two_pi)
        b = second[f] + two_pi * np.round((prev - second[f]) / two_pi)
        near_a = np.abs(a - prev).sum(-1, keepdims=True) <= np.abs(b - prev).sum(-1, keepdims=True)
        out[f] = np.where(near_a, a, b)
    return np.degrees(out)


def ten_joint_bvh_text(dir_vec: np.ndarray, fps: float, lengths=TED_BONE_LENGTHS,
                       rest_dir_vec=TED_MEAN_DIR_VEC) -> str:
    """BVH text of generated motion: dir_vec (F, 27) unit TED directions at `fps`.

    Rest pose: the model's mean pose (so an animator sees small rotations); bone lengths in
    TED units (metres) written as centimetres.
    """
    d = np.asarray(dir_vec, np.float64).reshape(-1, 9, 3)
    if len(d) < 1 or not np.isfinite(d).all():
        raise S2AGInputError("the motion to write as BVH has no frames or non-finite values")
    if not fps > 0:
        raise S2AGInputError(f"the BVH frame rate must be positive; got {fps}")
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    d = d @ TED_TO_BVH.T
    rest = np.asarray(rest_dir_vec, np.float64).reshape(9, 3) @ TED_TO_BVH.T
    rest /= np.linalg.norm(rest, axis=-1, keepdims=True)
    length_cm = 100.0 * np.asarray(lengths, np.float64)
    # Joint k turns bone k; its parent is the joint of the bone that ends where bone k starts.
    ends = {child: k for k, (_, child) in enumerate(BONES)}
    parent = [ends.get(p, -1) for p, _ in BONES]
    world = _continuous_rotations(rest, d)                           # (F, 9, 3, 3)
    local = np.stack([world[:, k] if parent[k] < 0 else
                      np.swapaxes(world[:, parent[k]], -1, -2) @ world[:, k]
                      for k in range(9)], axis=1)
    angles = _euler_zxy(local)                                        # (F, 9, 3)

    lines = ["HIERARCHY"]

    def emit(k: int, depth: int) -> None:
        order.append(k)
        pad = "\t" * depth
        kind = "ROOT" if parent[k] < 0 else "JOINT"
        p = parent[k]
        offset = (np.zeros(3) if p < 0 else rest[p] * length_cm[p])
        lines.append(f"{pad}{kind} {TEN_JOINT_NAMES[k]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        chans = ("6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if p < 0
                 else "3 Zrotation Xrotation Yrotation")
        lines.append(f"{pad}\tCHANNELS {chans}")
        children = [c for c in range(9) if parent[c] == k]
        for c in children:
            emit(c, depth + 1)
        if not children:
            tip = rest[k] * length_cm[k]
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                          f"{pad}\t\tOFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}",
                          f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    order = []   # the joints in the order emit() writes them: their channels' order
    emit(0, 0)
    lines += ["MOTION", f"Frames: {len(d)}", f"Frame Time: {1.0 / fps:.8f}"]
    root = np.array([0.0, ROOT_HEIGHT_CM, 0.0])
    for f in range(len(d)):
        values = list(root) + [v for k in order for v in angles[f, k]]
        lines.append(" ".join(f"{v:.5f}" for v in values))
    return "\n".join(lines) + "\n"


def write_text(path, text: str, overwrite: bool = False) -> Path:
    """Write BVH text whole or not at all (refusing an existing file unless `overwrite`)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise S2AGInputError(f"{path} exists; pass overwrite to replace it")
    return write_atomically(path, lambda f: f.write(text), text=True,
                            refuse_existing=not overwrite)


# --------------------------------------------------------------------------- seed pose

def _bone_matrix(head: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """A 4x4 rest matrix with its Y axis along head -> tail (roll does not matter here)."""
    y = (tail - head) / np.linalg.norm(tail - head)
    ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, ref)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, np.cross(x, y), head
    return m


def bone_tails(bvh: Bvh, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Where each joint's bone ends, as Blender's importer places it: its only child, the
    mean of several children, or its End Site. (..., J, 3); NaN where there is none."""
    tails = np.full_like(pos, np.nan)
    for j in range(len(bvh.names)):
        kids = [c for c, p in enumerate(bvh.parents) if p == j]
        if kids:
            tails[..., j, :] = pos[..., kids, :].mean(axis=-2)
        elif j in bvh.end_sites:
            tails[..., j, :] = pos[..., j, :] + np.einsum("...ij,j->...i", rot[..., j, :, :],
                                                          bvh.end_sites[j])
    return tails


def seed_pose_from_bvh(path, frame: int = 0, mean_dir_vec=TED_MEAN_DIR_VEC) -> np.ndarray:
    """One frame of a BVH file as the model's seed pose: (27,) unit TED directions.

    The joints are found by name as on a rig (bone_map.detect). The character's left, back and
    up are read off that frame's own shoulders and spine, snapped to the file's axes (within
    30 degrees), so any BVH axis convention works, even files whose rest pose is not a pose
    (all offsets along one axis). Bones not found take the mean pose.
    """
    bvh = read_bvh(path)
    n = len(bvh.frames)
    if not 0 <= frame < n:
        raise S2AGInputError(f"{path}: seed frame {frame} is outside the file's frames 0-{n - 1}")
    if not np.isfinite(bvh.frames[frame]).all():
        bad = int(np.count_nonzero(~np.isfinite(bvh.frames[frame])))
        raise S2AGInputError(f"{path}: frame {frame} has {bad} channel values that are not "
                             "numbers (NaN or infinite); pick another frame or export the BVH "
                             "again")
    one = replace(bvh, frames=bvh.frames[frame:frame + 1])
    pos, rot = bvh_forward_kinematics(one)
    pos, tails = pos[0], bone_tails(bvh, pos, rot)[0]
    bones = {}
    for j, name in enumerate(bvh.names):
        if np.isfinite(tails[j]).all() and np.linalg.norm(tails[j] - pos[j]) > 1e-6:
            p = bvh.parents[j]
            while p >= 0 and bvh.names[p] not in bones:
                p = bvh.parents[p]
            bones[name] = (bvh.names[p] if p >= 0 else None, _bone_matrix(pos[j], tails[j]))
    parents = {name: entry[0] for name, entry in bones.items()}
    mapping = {s: b for s, b in bone_map.detect(list(bones), parents).items() if b}
    if not mapping:
        raise S2AGInputError(f"{path}: none of its joints could be matched to the upper body "
                             "(spine, neck, head, collars, arms)")
    # the frame's bones as a rig at rest: its pose directions are the bones' own
    return retarget.seed_pose_directions(retarget.RigRest.build(bones), mapping, None,
                                         mean_dir_vec)
