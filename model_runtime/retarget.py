# SPDX-License-Identifier: GPL-3.0-or-later
"""Generated bone directions -> pose-bone rotations on any armature (bpy-free, numpy only).

Conventions, exactly:

- Quaternions are (w, x, y, z) unit quaternions, Blender's `rotation_quaternion` order. A pose
  bone's quaternion is its rotation relative to its rest pose, in its own rest (bone) space.
- `RigRest` holds, per bone, its parent and Blender's `bone.matrix_local` (the rest matrix in
  armature space), and the armature object's `matrix_world`.
- Pose model: Blender's bone chain with default options, location and scale left alone:
  pose[b] = pose[parent] @ inv(rest[parent]) @ rest[b] @ R(q[b]), a bone inheriting a share
  `follow` (default 1) of its parent's rotation. Constraints and drivers are not read from
  plain data; the bpy layer's `rig.probe` measures them instead and hands over a
  RigRest of the mapped bones whose "rest" is their evaluated current pose and whose parents
  are the bones they really follow (see `compose_on_current`).
- A bone's direction is its Y axis (head -> tail), unless that axis is more than 30 degrees
  off its limb (the line from its head to the joint its limb ends at: `limb_ends`), as in FBX
  imports whose joints' axes are not Blender's; such a bone is aimed along its limb (`aim`).
  Its WORLD direction is normalize(M @ pose[b] aim) with M the 3x3 part of matrix_world, so
  any object rotation, uniform or non-uniform scale, mirroring and translation is handled.
- Targets are unit directions in WORLD space, shape (..., F, 9, 3), in `bone_map.SLOTS` order
  (= the TED bone order). Each mapped bone gets the minimal rotation (swing, no twist about its
  own axis) that turns its direction, as posed by its parent chain, onto the target; bones are
  solved parents first, so a child accounts for its parent's new pose and every mapped bone is
  exact. Unmapped bones (hips, extra spine bones, twist bones, clavicles left unmapped) keep
  their base pose (identity, or `base_quats`).
- Character frame: the generated motion is in the TED frame; `skeleton.ted_to_blender` takes it
  to Blender's character frame (the character faces -Y, its left is +X, Z up). The rig's own
  character frame in armature space is read off its rest pose (left = right shoulder -> left
  shoulder, up = spine -> head) and snapped to the nearest armature axes when within 30 degrees,
  so Blender-built rigs (Z up) and FBX imports (Y up data under a 90-degree X rotation) both get
  the frame they face. Under a mirroring object the rest pose's lean (elbows, neck) says
  whether the data or the world is the mirrored character (`_forward_cue`). World =
  orthogonal part of matrix_world (scale removed, mirroring kept) @ that armature-space
  frame: `character_frame()`. So the generated character stands and faces
  the way the rig stands and faces, wherever the object is and however it is rotated.
- Time: source frames are at the model's `src_fps`; resampled to a scene rate they have keys
  at scene frames k = 0..N-1 (time k / rate), N = floor((F - 1) * rate / src_fps) + 1. Best:
  slerp the target directions to the scene rate and solve there (`retarget_ted(scene_rate=)`),
  exact on every keyed frame; slerping the solved quaternions instead is close.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import S2AGInputError
from .skeleton import N_BONES, TED_MEAN_DIR_VEC, TED_TO_BLENDER

# The 9 slots in TED bone order; bone_map re-exports this (kept here to stay import-light).
SLOTS = ("spine", "neck", "head", "clavicle.L", "upper_arm.L", "forearm.L",
         "clavicle.R", "upper_arm.R", "forearm.R")
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
SNAP_DEGREES = 30.0
FACING_CUE = 0.02     # sines: a rest pose leaning less than this towards a side says nothing
LIMB_DEGREES = 30.0   # a Y axis further than this off its limb is not the bone's direction
# the slot whose bone's head ends each slot's limb (the head and forearms end at a child)
NEXT_SLOT = {"spine": "neck", "neck": "head", "clavicle.L": "upper_arm.L",
             "upper_arm.L": "forearm.L", "clavicle.R": "upper_arm.R", "upper_arm.R": "forearm.R"}


# --- batched quaternion maths (w, x, y, z), any leading shape ---------------------------------

# Dot products and cross products over a short last axis, 2-3x faster than np.sum(a * b, -1)
# and np.cross on the (takes, frames, bones) arrays the add-on solves.

def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., n) . (..., n) -> (..., 1)."""
    return np.einsum("...i,...i->...", a, b)[..., None]


def norm(v: np.ndarray) -> np.ndarray:
    """|v| over the last axis, kept: (..., 1)."""
    return np.sqrt(dot(v, v))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3) x (..., 3) -> (..., 3) float64."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ValueError(f"cross products need 3-vectors; got shapes {a.shape} and {b.shape}")
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(a[..., i], b[..., j], out=out[..., k])
        out[..., k] -= a[..., j] * b[..., i]
    return out


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def qnormalize(q: np.ndarray) -> np.ndarray:
    return q / norm(q)


def follow_weights(turn_a: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """How much of bone a's test turn (3, 3) each bone's turn (N, 3, 3) took over: 1 for a
    rigid child, 0.5 half-followed, 0 none. A bone that did not turn at all (every channel
    constrained) is followed by none."""
    q = quat_from_matrix(np.concatenate([turn_a[None], turns]))
    sin = np.linalg.norm(q[:, 1:], axis=-1)
    angle = 2 * np.arctan2(sin, q[:, 0])
    if angle[0] < 1e-6:
        return np.zeros(len(turns))
    axis = q[:, 1:] / np.maximum(sin, 1e-300)[:, None]
    along = axis[1:] @ axis[0]
    weight = np.clip(angle[1:] * along / angle[0], 0.0, 1.0)
    return np.where(angle[1:] < 1e-4, 0.0, weight)


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4), w >= 0 (Shepperd's method)."""
    m = np.asarray(m, np.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack([
        np.stack([1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                  m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                  m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                  1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                  m[..., 1, 2] + m[..., 2, 1], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
    ], axis=-2)
    # The candidate with the largest diagonal term is the numerically safe one.
    diag = np.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = qnormalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, np.float64)
    eye = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3))
    return np.stack([qrotate(q, eye[..., :, i]) for i in range(3)], axis=-1)


def swing_between(c: np.ndarray, t: np.ndarray, fallback_axis: np.ndarray) -> np.ndarray:
    """The minimal rotation taking unit vectors c onto t (..., 3) -> (..., 4).

    Its axis is c x t, perpendicular to c, so it adds no twist about c. When c and t are
    opposite the axis is undefined; `fallback_axis` (a unit vector perpendicular to c, the
    bone's X axis) is used for that 180-degree turn.
    """
    cos = dot(c, t)
    q = np.concatenate([1.0 + cos, cross(c, t)], axis=-1)
    opposite = (1.0 + cos) < 1e-10
    q = np.where(opposite, np.concatenate([np.zeros_like(cos), fallback_axis], -1), q)
    return qnormalize(q)


def make_continuous(q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Flip signs along the frame axis (-2) so consecutive quaternions have dot >= 0.

    q and -q are the same rotation, but F-curves interpolate each channel, so a sign jump makes
    a bone spin. The first frame takes the hemisphere of `reference` (default identity): (4,)
    or shaped like q (its first frame is used).
    """
    q = np.array(q, np.float64, copy=True)
    ref = IDENTITY if reference is None else np.asarray(reference, np.float64)
    if q.ndim < 2:
        return np.where(dot(q, ref) < 0, -q, q)
    ref0 = ref[..., :1, :] if ref.ndim >= 2 else ref
    first = dot(q[..., :1, :], ref0) < 0
    steps = dot(q[..., 1:, :], q[..., :-1, :]) < 0
    flips = np.cumsum(np.concatenate([first, steps], axis=-2), axis=-2)
    return np.where(flips % 2 == 1, -q, q)


def slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4) by a (...,); shortest path."""
    a = np.asarray(a, np.float64)[..., None]
    cos = dot(q0, q1)
    q1 = np.where(cos < 0, -q1, q1)
    theta = np.arccos(np.clip(np.abs(cos), -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    return qnormalize(w0 * q0 + w1 * q1)


# --- the rig ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class RigRest:
    """An armature's rest pose as plain data; bones sorted parents first."""

    names: tuple[str, ...]
    parents: tuple[int, ...]   # index into names, -1 for a root
    rest: np.ndarray           # (N, 4, 4) bone.matrix_local, armature space
    lengths: np.ndarray        # (N,) bone lengths (armature units)
    world: np.ndarray          # (4, 4) the armature object's matrix_world
    follow: np.ndarray | None = None   # (N,) share of the parent's rotation inherited (1)
    aims: np.ndarray | None = None     # (N, 3) each bone's direction in its own space (Y)

    @classmethod
    def build(cls, bones: Mapping[str, tuple], world=None, ends=None) -> RigRest:
        """bones: name -> (parent, 4x4 matrix_local[, length[, follow]]); world: 4x4 or None.

        Without a length, it is taken as 1 (directions do not depend on it). follow (default 1)
        is the share of its parent's rotation a bone inherits: 1 for plain parenting, 0.5 for a
        bone held half-way by a constraint (Rigify's neck_follow), 0 for none. ends: bone ->
        the armature-space point its limb ends at, for bones aimed along their limb instead
        of their Y axis (`limb_ends`).
        """
        if not bones:
            raise S2AGInputError("the armature has no bones: add bones or pick another rig")
        parent_of, mats, lengths, follow = {}, {}, {}, {}
        for name, entry in bones.items():
            if not isinstance(name, str):
                raise S2AGInputError(f"bone names must be strings; got {name!r}")
            parent, mat = entry[0], np.asarray(entry[1], np.float64)
            if mat.shape != (4, 4) or not np.isfinite(mat).all():
                raise S2AGInputError(f"bone '{name}': its rest matrix must be a finite 4x4 "
                                     "matrix (Blender's bone.matrix_local)")
            rot = mat[:3, :3]
            if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-4) or np.linalg.det(rot) < 0:
                raise S2AGInputError(f"bone '{name}': its rest matrix is not a rotation "
                                     "(matrix_local must be orthonormal); re-import the rig")
            if parent is not None and parent not in bones:
                raise S2AGInputError(f"bone '{name}' names a parent '{parent}' that is not in "
                                     "the armature")
            parent_of[name], mats[name] = parent, mat
            lengths[name] = float(entry[2]) if len(entry) > 2 else 1.0
            follow[name] = float(entry[3]) if len(entry) > 3 else 1.0
        order = _parents_first(parent_of)
        index = {n: i for i, n in enumerate(order)}
        w = np.eye(4) if world is None else np.asarray(world, np.float64)
        if w.shape != (4, 4) or not np.isfinite(w).all():
            raise S2AGInputError("the object's world matrix must be a finite 4x4 matrix")
        if abs(np.linalg.det(w[:3, :3])) < 1e-12:
            raise S2AGInputError("the armature object has zero scale on some axis: set its "
                                 "scale to non-zero values")
        return cls(names=tuple(order),
                   parents=tuple(index[parent_of[n]] if parent_of[n] is not None else -1
                                 for n in order),
                   rest=np.stack([mats[n] for n in order]),
                   lengths=np.array([lengths[n] for n in order]),
                   world=w, follow=np.array([follow[n] for n in order]),
                   aims=_aims(order, mats, ends or {}))

    def parent_delta(self, i: int, delta: dict, ident: np.ndarray) -> np.ndarray:
        """The armature-space rotation bone i inherits from its parent's posed delta."""
        parent = delta.get(self.parents[i], ident)
        w = 1.0 if self.follow is None else float(self.follow[i])
        return parent if w == 1.0 else slerp(ident, parent, np.full(parent.shape[:-1], w))

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise S2AGInputError(f"there is no bone '{name}' in the armature") from None

    @property
    def rest_quats(self) -> np.ndarray:
        return quat_from_matrix(self.rest[:, :3, :3])

    def head(self, name: str) -> np.ndarray:
        """Rest head position in armature space."""
        return self.rest[self.index(name), :3, 3]

    def tail(self, name: str) -> np.ndarray:
        """Rest tail: the head moved by the bone's length along its direction."""
        i = self.index(name)
        return self.rest[i, :3, 3] + self.lengths[i] * self.aim(i)

    def aim(self, i: int) -> np.ndarray:
        """Bone i's rest direction in armature space: its Y axis, or its limb."""
        return self.rest[i, :3, 1] if self.aims is None else self.rest[i, :3, :3] @ self.aims[i]


def _aims(order, mats, ends) -> np.ndarray:
    """(N, 3) unit directions in bone space: Y, or towards the bone's limb end."""
    aims = np.tile([0.0, 1.0, 0.0], (len(order), 1))
    for k, name in enumerate(order):
        if name in ends:
            d = np.asarray(ends[name], np.float64) - mats[name][:3, 3]
            if not np.isfinite(d).all() or np.linalg.norm(d) < 1e-12:
                raise S2AGInputError(f"bone '{name}': the end of its limb must be a point "
                                     "away from its head")
            aims[k] = mats[name][:3, :3].T @ (d / np.linalg.norm(d))
    return aims


def limb_ends(bones: Mapping[str, tuple], mapping: Mapping) -> dict[str, str]:
    """Mapped bone -> the bone whose head ends its limb, for the bones whose Y axis is more
    than LIMB_DEGREES off that limb.

    bones: name -> (parent, head (3,), Y axis (3,)), armature space at rest. A limb ends at
    the next slot's bone where that bone descends from this one (the upper arm at the
    forearm), else at the child whose head lies furthest (the forearm at the hand, past its
    twist bones; the head at its top). FBX imports whose joints' axes are not Blender's leave
    every bone pointing along its joint's Y axis, not at its child: those bones are aimed
    along their limbs. A bone within LIMB_DEGREES keeps its Y axis, as its author made it.
    """
    m = _mapped(mapping)
    children = {}
    for name, (parent, _, _) in bones.items():
        children.setdefault(parent, []).append(name)

    def descends(b, a):
        while b is not None and b in bones:
            b = bones[b][0]
            if b == a:
                return True
        return False

    out = {}
    for slot, b in m.items():
        if b not in bones:
            continue
        head, y = np.asarray(bones[b][1], np.float64), np.asarray(bones[b][2], np.float64)

        def reach(c, head=head):   # how far bone c's head lies from this bone's
            return float(np.linalg.norm(np.asarray(bones[c][1], np.float64) - head))

        nxt = m.get(NEXT_SLOT.get(slot))
        apart = [c for c in children.get(b, []) if reach(c) > 1e-9]
        if nxt in bones and descends(nxt, b) and reach(nxt) > 1e-9:
            end = nxt
        elif apart:
            end = max(apart, key=reach)
        else:
            continue
        d = (np.asarray(bones[end][1], np.float64) - head) / reach(end)
        if np.dot(d, y) / max(np.linalg.norm(y), 1e-12) < np.cos(np.radians(LIMB_DEGREES)):
            out[b] = end
    return out


def _parents_first(parent_of: dict) -> list[str]:
    """Names sorted so that every parent comes before its children; cycles are an error."""
    order, state = [], {}
    for start in parent_of:
        chain, node = [], start
        while node is not None and state.get(node) != "done":
            if state.get(node) == "open":
                raise S2AGInputError(f"the bone hierarchy has a cycle through '{node}'")
            state[node] = "open"
            chain.append(node)
            node = parent_of[node]
        for n in reversed(chain):
            state[n] = "done"
            order.append(n)
    return order


# --- frames -----------------------------------------------------------------------------------

def _orthogonal_part(m3: np.ndarray) -> np.ndarray:
    """The orthogonal factor of a 3x3 matrix (polar decomposition): rotation, mirror kept."""
    u, _, vt = np.linalg.svd(m3)
    return u @ vt


def _axis_frames() -> np.ndarray:
    """The 24 rotations that map coordinate axes onto signed coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[list(perm), range(3)] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(out)


_AXIS_FRAMES = _axis_frames()


def _mapped(mapping: Mapping | None) -> dict[str, str]:
    if not mapping:
        return {}
    return {s: b for s, b in mapping.items() if b}


def armature_character_axes(rig: RigRest, mapping: Mapping | None = None) -> np.ndarray:
    """(3, 3): columns are the character's left, back and up in ARMATURE space.

    Read off the rest pose: left from the right shoulder to the left one, up from the spine
    to the head; snapped to the armature's axes within 30 degrees. Without both arms or without
    the central chain mapped, Blender's convention (identity) is assumed.
    """
    m = _mapped(mapping)

    def point(candidates):
        for slot, end in candidates:
            if slot in m and m[slot] in rig.names:
                return rig.head(m[slot]) if end == "head" else rig.tail(m[slot])
        return None

    left_pt = point([("upper_arm.L", "head"), ("forearm.L", "head"), ("clavicle.L", "tail")])
    right_pt = point([("upper_arm.R", "head"), ("forearm.R", "head"), ("clavicle.R", "tail")])
    low = point([("spine", "head"), ("neck", "head"), ("head", "head")])
    high = point([("head", "tail"), ("neck", "tail"), ("spine", "tail")])
    if left_pt is None or right_pt is None or low is None or high is None:
        return np.eye(3)
    left, up = left_pt - right_pt, high - low
    if np.linalg.norm(left) < 1e-9 or np.linalg.norm(up) < 1e-9:
        return np.eye(3)
    left = left / np.linalg.norm(left)
    up = up - np.dot(up, left) * left   # the shoulder line is the more reliable axis
    if np.linalg.norm(up) < 1e-9:
        return np.eye(3)
    up = up / np.linalg.norm(up)
    est = np.stack([left, np.cross(up, left), up], axis=-1)
    # Nearest axis-aligned frame: the one with the largest trace of P^T E.
    traces = np.einsum("kij,ij->k", _AXIS_FRAMES, est)
    k = int(np.argmax(traces))
    angle = np.degrees(np.arccos(np.clip((traces[k] - 1.0) / 2.0, -1.0, 1.0)))
    axes = _AXIS_FRAMES[k].copy() if angle <= SNAP_DEGREES else est
    if np.linalg.det(rig.world[:3, :3]) < 0 and _forward_cue(rig, m, axes[:, 1]) < -FACING_CUE:
        axes[:, 1] *= -1.0   # mirrored data under a mirroring object: it faces the other way
    return axes


def _forward_cue(rig: RigRest, m: dict, back: np.ndarray) -> float:
    """How far the rig's rest pose leans towards -back: the elbows' bend (the wrists in front
    of the elbows) and the neck's lean, as sines summed over the bones that are mapped.

    Left and up alone cannot say which way a mirrored rig faces: a mirrored character (the
    object's scale -1) and mirrored armature data that the object mirrors back look alike
    but face opposite ways. The armature data is taken to be an unmirrored character unless
    the object mirrors it and the pose says the data faces the other way."""
    cue = 0.0
    for slot in ("forearm.L", "forearm.R", "neck"):
        if slot in m and m[slot] in rig.names:
            cue -= float(np.dot(rig.aim(rig.index(m[slot])), back))
    return cue


def character_frame(rig: RigRest, mapping: Mapping | None = None) -> np.ndarray:
    """(3, 3) orthogonal: columns are the character's left, back and up in WORLD space.

    World direction of a Blender character-frame vector v = character_frame @ v.
    """
    return _orthogonal_part(rig.world[:3, :3]) @ armature_character_axes(rig, mapping)


def ted_to_world(dir_vec: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """TED-frame bone directions (..., 27) or (..., 9, 3) -> unit WORLD directions (..., 9, 3)."""
    d = _unit(_bones64(dir_vec), "motion")
    to_world = np.asarray(frame, np.float64) @ TED_TO_BLENDER.astype(np.float64)
    return d @ to_world.T


def _bones64(v) -> np.ndarray:
    """(..., 27) or (..., 9, 3) -> (..., 9, 3) float64 (skeleton's helper is float32)."""
    v = np.asarray(v, np.float64)
    if v.shape[-1:] == (27,):
        return v.reshape(v.shape[:-1] + (N_BONES, 3))
    if v.shape[-2:] == (N_BONES, 3):
        return v
    raise S2AGInputError(f"bone directions must be (..., 27) or (..., 9, 3); got {v.shape}")


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    if not np.isfinite(v).all():
        bad = np.argwhere(~np.isfinite(v).all(axis=-1))[0]
        raise S2AGInputError(f"the {what} has NaN or infinite directions (first at index "
                             f"{tuple(int(i) for i in bad)}); regenerate it")
    n = norm(v)
    if np.any(n < 1e-8):
        bad = np.argwhere(n[..., 0] < 1e-8)[0]
        raise S2AGInputError(f"the {what} has zero-length directions (first at index "
                             f"{tuple(int(i) for i in bad)}); regenerate it")
    return v / n


# --- solving and forward kinematics -----------------------------------------------------------

def _check_mapping(rig: RigRest, mapping: Mapping) -> dict[str, int]:
    """slot -> bone index for the mapped slots; bad slots, missing or duplicate bones raise."""
    unknown = [s for s in mapping if s not in SLOTS]
    if unknown:
        raise S2AGInputError(f"unknown slot(s) {unknown} in the bone mapping; the slots are "
                             f"{list(SLOTS)}")
    out, seen = {}, {}
    for slot, bone in _mapped(mapping).items():
        if not isinstance(bone, str):
            raise S2AGInputError(f"slot '{slot}' maps to {bone!r}; bone names must be strings")
        if bone not in rig.names:
            raise S2AGInputError(f"slot '{slot}' maps to bone '{bone}', which is not in the "
                                 "armature: pick another bone or clear the slot")
        if bone in seen:
            raise S2AGInputError(f"bone '{bone}' is mapped to both '{seen[bone]}' and "
                                 f"'{slot}': a bone can drive one slot only")
        seen[bone] = slot
        i = rig.index(bone)
        if rig.lengths[i] < 1e-9:
            raise S2AGInputError(f"bone '{bone}' (slot '{slot}') has zero length, so it has no "
                                 "direction: give it a length in Edit Mode or map another bone")
        out[slot] = i
    if not out:
        raise S2AGInputError("the bone mapping is empty: detect the bones or map them by hand")
    return out


def _with_ancestors(rig: RigRest, indices) -> list[int]:
    keep = set()
    for i in indices:
        while i >= 0 and i not in keep:
            keep.add(i)
            i = rig.parents[i]
    return sorted(keep)   # names are parents first, so index order is hierarchy order


def _base(rig: RigRest, base_quats: Mapping | None, lead: tuple) -> dict[int, np.ndarray]:
    out = {}
    for name, q in (base_quats or {}).items():
        if name not in rig.names:
            continue  # a pose may hold more bones than the rig snapshot; ignore them
        q = np.asarray(q, np.float64)
        bad = not np.isfinite(q).all() or np.any(np.linalg.norm(q, axis=-1) < 1e-8)
        if q.shape[-1] != 4 or bad:
            raise S2AGInputError(f"bone '{name}': its pose quaternion must be 4 finite, "
                                 "non-zero numbers (w, x, y, z)")
        if q.shape[:-1] and q.shape[:-1] != lead[len(lead) - q.ndim + 1:]:
            raise S2AGInputError(f"bone '{name}': its pose has shape {q.shape}, which does not "
                                 f"match the motion's frames {lead}")
        out[rig.index(name)] = qnormalize(q)   # (4,) stays (4,): constants broadcast later
    return out


def retarget(rig: RigRest, mapping: Mapping, targets_world: np.ndarray,
             base_quats: Mapping | None = None) -> dict[str, np.ndarray]:
    """Local pose quaternions that point every mapped bone along its target.

    targets_world: (..., F, 9, 3) or (..., F, 27) WORLD directions in SLOTS order.
    base_quats: the current pose (bone -> (4,) or (..., F, 4)); unmapped bones keep it and
    mapped bones keep its twist. Returns mapped bone -> (..., F, 4) float32, sign-continuous.
    """
    slot_index = _check_mapping(rig, mapping)
    t = _bones64(targets_world)
    lead = t.shape[:-2]
    slots = sorted(slot_index, key=SLOTS.index)
    t_sel = _unit(t[..., [SLOTS.index(s) for s in slots], :], "target motion")
    # World -> armature directions: the inverse of the object's linear part, renormalised.
    t_arm = _unit(t_sel @ np.linalg.inv(rig.world[:3, :3]).T, "target motion")
    target_of = {slot_index[s]: t_arm[..., k, :] for k, s in enumerate(slots)}

    base = _base(rig, base_quats, lead)
    q_rest = rig.rest_quats
    ident = IDENTITY   # constant rotations stay (4,) until a solved bone makes them per-frame
    delta = {}   # armature-space pose rotation relative to rest: pose = delta @ rest
    out = {}
    for i in _with_ancestors(rig, target_of):
        qr = q_rest[i]
        parent = rig.parent_delta(i, delta, ident)
        local = base.get(i, ident)
        current = qmul(parent, qmul(qmul(qr, local), qconj(qr)))
        if i in target_of:
            shape = target_of[i].shape
            aim = rig.aim(i)
            c = np.broadcast_to(qrotate(current, aim), shape)
            x_axis = np.broadcast_to(qrotate(current, _perpendicular(aim, rig.rest[i, :3, 0])),
                                     shape)
            current = qmul(swing_between(c, target_of[i], x_axis), current)
            local_new = qmul(qconj(qr), qmul(qmul(qconj(parent), current), qr))
            out[rig.names[i]] = make_continuous(qnormalize(local_new), base.get(i))
        delta[i] = current
    return {n: q.astype(np.float32) for n, q in out.items()}


def _perpendicular(v: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to unit v, near `hint` (the bone's X axis)."""
    for h in (hint, np.array([1.0, 0, 0]), np.array([0, 0, 1.0])):
        p = h - np.dot(h, v) * v
        if np.linalg.norm(p) > 1e-6:
            return p / np.linalg.norm(p)
    raise AssertionError("unreachable: a unit vector cannot be parallel to two axes")


def retarget_ted(rig: RigRest, mapping: Mapping, dir_vec_ted: np.ndarray,
                 base_quats: Mapping | None = None, frame: np.ndarray | None = None,
                 src_fps: float | None = None, scene_rate: float | None = None
                 ) -> dict[str, np.ndarray]:
    """`retarget` for model output: TED directions (..., F, 27) through `character_frame`.

    With scene_rate, the directions are first slerped from src_fps (the model's frame rate)
    to the scene's frames and solved there, so every keyed frame is exact. Solving at the
    model's rate and slerping the quaternions is close but not exact: during fast swings a
    forearm can be off by a few degrees between source frames.
    """
    frame = character_frame(rig, mapping) if frame is None else frame
    targets = ted_to_world(dir_vec_ted, frame)
    if scene_rate is not None:
        if src_fps is None:
            raise ValueError("retarget_ted: resampling to scene_rate needs the model's src_fps")
        targets = np.moveaxis(resample_directions(np.moveaxis(targets, -3, 0), src_fps,
                                                  scene_rate), 0, -3)
    return retarget(rig, mapping, targets, base_quats)


def compose_on_current(current: Mapping, turns: Mapping) -> dict[str, np.ndarray]:
    """Whole local rotations from turns solved on a probed rig (whose "rest" is the current
    pose): key = current[b] (4,) composed with turn (..., F, 4); float32, sign-continuous."""
    out = {}
    for b, q in turns.items():
        now = np.asarray(current[b], np.float64)
        full = qmul(now, np.asarray(q, np.float64))
        out[b] = make_continuous(full, now).astype(np.float32)
    return out


def world_directions(rig: RigRest, local_quats: Mapping | None = None,
                     bones=None) -> dict[str, np.ndarray]:
    """Forward kinematics: bone -> unit WORLD direction (..., 3) of its aim (Y, or its limb).

    local_quats: bone -> (4,) or (..., 4) pose quaternions (missing bones: identity). bones:
    which bones to return (default all); only they and their ancestors are evaluated.
    """
    local_quats = local_quats or {}
    shapes = [np.shape(q)[:-1] for q in local_quats.values()]
    lead = np.broadcast_shapes(*shapes) if shapes else ()
    base = _base(rig, local_quats, lead)
    wanted = [rig.index(b) for b in (rig.names if bones is None else bones)]
    q_rest = rig.rest_quats
    ident = IDENTITY
    m3 = rig.world[:3, :3]
    delta, out = {}, {}
    for i in _with_ancestors(rig, wanted):
        qr = q_rest[i]
        local = base.get(i, ident)
        delta[i] = qmul(rig.parent_delta(i, delta, ident), qmul(qmul(qr, local), qconj(qr)))
    for i in wanted:
        d = qrotate(delta[i], rig.aim(i)) @ m3.T
        out[rig.names[i]] = np.broadcast_to(d / norm(d),
                                            lead + (3,)).copy()
    return out


def seed_pose_directions(rig: RigRest, mapping: Mapping, current_local_quats: Mapping | None,
                         mean_dir_vec: np.ndarray = TED_MEAN_DIR_VEC,
                         frame: np.ndarray | None = None) -> np.ndarray:
    """The rig's current pose as the model's seed: (27,) unit TED directions, float32.

    The inverse of `retarget_ted`: world -> character frame -> TED. Unmapped slots take the
    model's mean direction (`mean_dir_vec`, (27,)).
    """
    slot_index = _check_mapping(rig, mapping)
    mean = _unit(_bones64(mean_dir_vec), "mean pose")
    if mean.shape != (N_BONES, 3):
        raise S2AGInputError(f"the mean direction must be (27,); got {np.shape(mean_dir_vec)}")
    frame = character_frame(rig, mapping) if frame is None else np.asarray(frame, np.float64)
    quats = {n: np.asarray(q, np.float64).reshape(-1, 4)[0]
             for n, q in (current_local_quats or {}).items()}
    world = world_directions(rig, quats, [rig.names[i] for i in slot_index.values()])
    out = mean.copy()
    for slot, i in slot_index.items():
        char = world[rig.names[i]] @ frame     # frame is orthogonal: inverse = transpose
        out[SLOTS.index(slot)] = (char / np.linalg.norm(char)) @ TED_TO_BLENDER.astype(np.float64)
    return out.reshape(-1).astype(np.float32)


# --- time -------------------------------------------------------------------------------------

def scene_frame_count(n_src: int, src_fps: float, dst_fps: float) -> int:
    """Keys at every scene frame from 0 to the last one within the source's last sample."""
    if n_src < 1:
        raise S2AGInputError("the take has no frames")
    if not (src_fps > 0 and dst_fps > 0):
        raise S2AGInputError(f"frame rates must be positive; got {src_fps} and {dst_fps}")
    return int(np.floor((n_src - 1) * dst_fps / src_fps + 1e-9)) + 1


def resample_positions(n_src: int, src_fps: float, dst_fps: float):
    """For each scene frame: (lower source index, upper source index, blend factor)."""
    n = scene_frame_count(n_src, src_fps, dst_fps)
    s = np.arange(n) * (src_fps / dst_fps)
    i0 = np.minimum(np.floor(s + 1e-9).astype(np.int64), n_src - 1)
    i1 = np.minimum(i0 + 1, n_src - 1)
    return i0, i1, np.clip(s - i0, 0.0, 1.0)


def resample_directions(d: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """(F, ..., 3) unit directions -> (N, ..., 3) by spherical interpolation (for checks)."""
    d = np.asarray(d, np.float64)
    i0, i1, a = resample_positions(d.shape[0], src_fps, dst_fps)
    a = a.reshape((-1,) + (1,) * (d.ndim - 1))
    v0, v1 = d[i0], d[i1]
    theta = np.arccos(np.clip(dot(v0, v1), -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    out = np.where(small, (1 - a) * v0 + a * v1,
                   (np.sin((1 - a) * theta) * v0 + np.sin(a * theta) * v1) / safe)
    return out / norm(out)
