# SPDX-License-Identifier: GPL-3.0-or-later
"""A generated motion -> each take's keys on a probed rig (bpy-free).

    shaped_directions   Expressiveness and Mirror on the model's directions
    eased               from the rig's start pose into the motion, and back at the end
    solve_takes         both, retargeted at the scene rate, a group of takes at a time

The keys are turns relative to the rig's pose at the start frame (`retarget.compose_on_current`
makes them whole local rotations), so "the start pose" is the identity turn and easing from
or to it is a slerp of each bone's turn by a smooth weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import bvh, retarget, skeleton
from .defaults import DEFAULTS
from .errors import S2AGInputError

RETARGET_FRAMES = 20_000   # scene frames of all takes solved in one vectorised pass
MAX_BLEND_S = 10.0


@dataclass(frozen=True)
class Shaping:
    """How the generated motion becomes keys. blend_in_s: seconds to ease from the rig's
    start pose into the motion (0: the take starts in the model's own talking pose);
    blend_out_s: seconds to ease back to the start pose at the end (None or 0: it ends as
    generated)."""

    expressiveness: float = DEFAULTS.expressiveness
    mirror: bool = DEFAULTS.mirror
    blend_in_s: float = DEFAULTS.blend_in_s if DEFAULTS.start_from_current else 0.0
    blend_out_s: float | None = DEFAULTS.blend_out_s if DEFAULTS.return_to_start else None

    def __post_init__(self):
        for name, v in (("the blend in", self.blend_in_s), ("the blend out", self.blend_out_s)):
            if v is not None and not (np.isfinite(v) and 0 <= v <= MAX_BLEND_S):
                raise S2AGInputError(f"{name} must be 0 to {MAX_BLEND_S:g} seconds; got {v}")

    @classmethod
    def of_options(cls, expressiveness, mirror, from_current_pose: bool, blend_in,
                   back_to_start: bool, blend_out) -> Shaping:
        """The panel's and the command line's options: the take eases in only when it starts
        from the current pose, and out only when asked to return to it."""
        return cls(float(expressiveness), bool(mirror),
                   float(blend_in) if from_current_pose else 0.0,
                   float(blend_out) if back_to_start else None)


def shaped_directions(dir_vec: np.ndarray, mean_dir_vec, expressiveness: float = 1.0,
                      mirror: bool = False) -> np.ndarray:
    """(K, F, 27) model directions -> (K, F, 9, 3) unit TED directions, Expressiveness (scales
    the offsets from the mean pose; 0 holds the mean pose) and then Mirror applied."""
    mean = np.asarray(mean_dir_vec, np.float64).reshape(9, 3)
    d = np.asarray(dir_vec, np.float64).reshape(np.shape(dir_vec)[0], -1, 9, 3)
    d = mean + expressiveness * (d - mean)
    if mirror:
        d = skeleton.mirror_dir_vec(d)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-8)


def ease_weights(n_frames: int, rate: float, blend_in_s: float,
                 blend_out_s: float | None) -> np.ndarray:
    """(n_frames,) share of the generated motion in each scene frame: 0 at the start pose,
    rising over blend_in_s (smoothstep, so the hands leave and arrive without a jolt), and
    falling back to 0 on the last frame over blend_out_s."""
    t = np.arange(n_frames) / rate
    w = np.ones(n_frames)
    if blend_in_s > 0:
        w *= _smoothstep(t / blend_in_s)
    if blend_out_s:
        w *= _smoothstep((t[-1] - t) / blend_out_s)
    return w


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def eased(turns: dict, weights: np.ndarray) -> dict:
    """Each bone's turns (..., N, 4) slerped from the identity (the start pose) by weights."""
    out = {}
    for bone, q in turns.items():
        q = np.asarray(q, np.float64)
        a = np.broadcast_to(weights, q.shape[:-1])
        out[bone] = retarget.slerp(np.broadcast_to(retarget.IDENTITY, q.shape), q, a)
    return out


def key_count(n_src: int, rate: float, model_fps: float) -> int:
    """Scene keys for a take of `n_src` model frames at `model_fps`: up to the first scene
    frame at or past the last model frame, so the last key reaches the end of the speech at
    any rate (a 1.4 s take at 1 fps is keyed at 0, 1 and 2 s, not at 0 and 1 s only)."""
    if n_src < 1:
        raise S2AGInputError("the take has no frames")
    return int(np.ceil((n_src - 1) * rate / model_fps - 1e-9)) + 1


def _held_to(directions: np.ndarray, n_keys: int, rate: float, model_fps: float) -> np.ndarray:
    """(K, F, 9, 3) directions with the last frame held for as long as `n_keys` scene keys
    need (resampling keys no scene frame past the source's last frame)."""
    need = int(np.ceil((n_keys - 1) * model_fps / rate - 1e-9)) + 1
    if need <= directions.shape[1]:
        return directions
    held = np.repeat(directions[:, -1:], need - directions.shape[1], axis=1)
    return np.concatenate([directions, held], axis=1)


def solve_takes(probed: retarget.RigRest, mapping: dict, frame: np.ndarray, base_quats: dict,
                dir_vec: np.ndarray, mean_dir_vec, shaping: Shaping, rate: float,
                model_fps: float):
    """Yield (take index, {bone: (N, 4) float32 whole local rotations at the scene rate})
    for (K, F, 27) directions at the model's `model_fps` (`Motion.fps`).

    Takes are solved in groups: one vectorised pass for short speech, bounded working memory
    for long speech. Solved at the scene's own frames: interpolating child-bone quaternions
    between the model's frames drifts from the generated directions on fast swings;
    directions resample cleanly.
    """
    directions = shaped_directions(dir_vec, mean_dir_vec, shaping.expressiveness,
                                   shaping.mirror)
    k, n_src = directions.shape[:2]
    n_keys = key_count(n_src, rate, model_fps)
    directions = _held_to(directions, n_keys, rate, model_fps)
    weights = ease_weights(n_keys, rate, shaping.blend_in_s, shaping.blend_out_s)
    group = max(1, int(RETARGET_FRAMES // max(n_src * rate / model_fps, 1.0)))
    for first in range(0, k, group):
        part = directions[first:first + group]
        turns = retarget.retarget_ted(probed, mapping, part.reshape(part.shape[:2] + (27,)),
                                      None, frame, model_fps, rate)
        turns = {bone: q[..., :n_keys, :] for bone, q in turns.items()}
        if not np.all(weights == 1.0):
            turns = eased(turns, weights)
        quats = retarget.compose_on_current(base_quats, turns)
        for i in range(len(part)):
            yield first + i, {bone: q[i] for bone, q in quats.items()}


def take_bvh_text(motion, mean_dir_vec, shaping: Shaping, sample: int) -> str:
    """The 10-joint BVH of one take as shaped (Expressiveness, Mirror; no easing, which is
    the rig's), at the model's frame rate."""
    directions = shaped_directions(motion.trimmed(), mean_dir_vec, shaping.expressiveness,
                                   shaping.mirror)[sample]
    return bvh.ten_joint_bvh_text(directions.reshape(-1, 27), motion.fps)
