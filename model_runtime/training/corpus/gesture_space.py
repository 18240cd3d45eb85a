# SPDX-License-Identifier: GPL-3.0-or-later
"""Bring captured arm motion into the conversational gesture space, at its captured size.

The Bandai clips wave and raise the hands from arms hanging at the sides; a talking speaker
gestures around a centre in front of the torso. Each wrist is moved, relative to its own
shoulder, so that the clip's mean wrist position lands on the style's centre and the
excursion around it keeps its captured size:

    rel' = centre(style) + amplitude * (rel - clip_mean)

The centre is the TED Gesture Dataset's mean pose (the average of thousands of real talks,
the paper's own training data): wrists 1.52 shoulder widths (sw) apart, 0.89 sw below the
shoulders and 0.81 sw in front of the neck, shifted by where the style's captured hands sit.
The excursion is limited only where a speaker does not go: above the head top, behind the
body, into the torso, past the arm's reach. The elbow is placed by two-bone inverse
kinematics with the arm's own lengths; torso, neck and head are the captured ones.

TED frame: x to the character's right, y down, z forward; joints 4-6 are the left arm.
Vectors named "right-arm axes" are (outward, up, forward).
"""

from __future__ import annotations

import numpy as np

ARMS = ((4, 5, 6, -1.0), (7, 8, 9, 1.0))   # shoulder, elbow, wrist, outward sign of x
NECK, HEAD_TOP, SPINE = 1, 3, 0
# The TED mean pose's wrist relative to its shoulder, in shoulder widths (right-arm axes):
# (1.52 - 1) / 2 outward, 0.89 down, 0.81 forward (shoulders are level with the neck).
CENTRE_SW = np.array([0.26, -0.89, 0.81])
# Settled hands (long silences): lower, a little closer and nearer the body than the centre.
REST_SHIFT_SW = np.array([-0.08, -0.45, -0.25])
STYLE_SHIFT_SHARE = 0.5   # share of a style's own hand position kept (its rest / its mean)
STYLE_SHIFT_MAX = 0.10    # m, per axis
# Below the centre the captured hands fall to arms hanging at the sides, their rest between
# gestures: that drop is limited (soft, in sw) to a relaxed hand's, about the depth of a rest.
DROP_LIMIT_SW = 0.75
SHRUG = 0.5               # share of the captured shoulder motion that is kept
REACH = 0.97              # the wrist stays within this share of the arm's length
HEAD_CLEARANCE = 0.9      # a wrist rises at most to this share of the head top's height
BEHIND = -0.04            # m: the wrist stays in front of this plane through the shoulder
TORSO_HALF_WIDTH = 0.11   # m from the midline: a wrist this close is in front of the chest
TORSO_FRONT = 0.12        # m in front of the shoulders
SOFT = 0.02               # m: the width of the soft limits' knee
ELBOW_POLE = np.array([0.35, 1.0, -0.35])  # right arm, TED axes: elbow out, down and back


def _side(v: np.ndarray, sign: float) -> np.ndarray:
    """A right-arm x for the arm whose outward x has this sign."""
    return v * np.array([sign, 1.0, 1.0])


def arm_axes(rel: np.ndarray, sign: float) -> np.ndarray:
    """TED-frame wrist-minus-shoulder -> right-arm axes (outward, up, forward)."""
    return rel * np.array([sign, -1.0, 1.0])


def ted_axes(v: np.ndarray, sign: float) -> np.ndarray:
    """Right-arm axes -> TED frame (the inverse of `arm_axes`)."""
    return v * np.array([sign, -1.0, 1.0])


def shoulder_width(j: np.ndarray) -> np.ndarray:
    """(..., T, 10, 3) -> (...) the mean distance between the two shoulder joints: the unit
    the corpus and the figures measure a body in, so bodies of any size compare."""
    j = np.asarray(j, np.float64)
    return np.linalg.norm(j[..., ARMS[0][0], :] - j[..., ARMS[1][0], :], axis=-1).mean(-1)


def wrist_offsets(positions: np.ndarray) -> np.ndarray:
    """(T, 2, 3) each wrist relative to its shoulder, right-arm axes."""
    p = np.asarray(positions, np.float64)
    return np.stack([arm_axes(p[:, w] - p[:, s], sign) for s, _, w, sign in ARMS], axis=1)


def clip_centre(positions: np.ndarray) -> np.ndarray:
    """(2, 3) each wrist's mean offset from its shoulder over the clip (right-arm axes)."""
    return wrist_offsets(positions).mean(0)


def style_centre(sw: float, shift: np.ndarray) -> np.ndarray:
    """(2, 3) the wrists' centre for a style: the TED mean pose plus the style's shift."""
    return CENTRE_SW * sw + np.clip(STYLE_SHIFT_SHARE * np.asarray(shift, np.float64),
                                    -STYLE_SHIFT_MAX, STYLE_SHIFT_MAX)


def rest_of(centre: np.ndarray, sw: float) -> np.ndarray:
    return centre + REST_SHIFT_SW * sw


def _smooth_max(x, floor):
    """max(x, floor) with a knee of width SOFT (so limits bend the path, not break it)."""
    return floor + SOFT * np.logaddexp(0.0, (x - floor) / SOFT)


def _smooth_min(x, ceiling):
    return -_smooth_max(-x, -ceiling)


def limit(offset: np.ndarray, sw: float, head_height: np.ndarray, reach: float) -> np.ndarray:
    """Keep a wrist offset (T, 3; right-arm axes) where a speaker's hand goes: under the head
    top, in front of the body, out of the torso, within the arm's reach."""
    o = np.array(offset, np.float64)
    o[:, 1] = _smooth_min(o[:, 1], HEAD_CLEARANCE * head_height)
    o[:, 2] = _smooth_max(o[:, 2], BEHIND)
    # a wrist near the midline and below the shoulder is in front of the chest
    from_midline = o[:, 0] + 0.5 * sw
    inside = np.clip((TORSO_HALF_WIDTH - from_midline) / TORSO_HALF_WIDTH + 0.5, 0.0, 1.0)
    inside *= np.clip(-o[:, 1] / 0.05, 0.0, 1.0)
    o[:, 2] = _smooth_max(o[:, 2], BEHIND + inside * (TORSO_FRONT - BEHIND))
    dist = np.linalg.norm(o, axis=-1, keepdims=True)
    return o * np.minimum(1.0, reach * REACH / np.maximum(dist, 1e-8))


def two_bone_elbow(shoulder, wrist, upper, fore, pole):
    """Elbow positions (T, 3) for arms of lengths `upper`, `fore` reaching `wrist`, bending
    toward `pole` (a direction, projected off the shoulder-wrist line)."""
    axis = wrist - shoulder
    d = np.linalg.norm(axis, axis=-1, keepdims=True)
    u = axis / np.maximum(d, 1e-8)
    d = np.clip(d, abs(upper - fore) + 1e-3, upper + fore - 1e-4)
    along = (upper ** 2 - fore ** 2 + d ** 2) / (2 * d)
    out = np.sqrt(np.maximum(upper ** 2 - along ** 2, 0.0))
    p = pole - np.sum(pole * u, -1, keepdims=True) * u
    p /= np.maximum(np.linalg.norm(p, axis=-1, keepdims=True), 1e-8)
    return shoulder + along * u + out * p


def place_wrists(positions: np.ndarray, offsets: np.ndarray,
                 rest_frame: np.ndarray | None = None) -> np.ndarray:
    """(T, 10, 3) with each wrist at `offsets` (T, 2, 3; right-arm axes) from its shoulder,
    limited, and the elbows solved; the shoulders keep SHRUG of their motion from
    `rest_frame` (default the first frame)."""
    pos = np.array(positions, np.float64)
    out = pos.copy()
    neck = pos[:, NECK]
    first = pos[0] if rest_frame is None else np.asarray(rest_frame, np.float64)
    sw = shoulder_width(first[None])
    for k, (s, e, w, sign) in enumerate(ARMS):
        upper = np.linalg.norm(pos[:, e] - pos[:, s], axis=-1).mean()
        fore = np.linalg.norm(pos[:, w] - pos[:, e], axis=-1).mean()
        shoulder = neck + (first[s] - first[NECK]) + SHRUG * ((pos[:, s] - neck)
                                                              - (first[s] - first[NECK]))
        head_height = shoulder[:, 1] - pos[:, HEAD_TOP, 1]      # y is down
        o = limit(np.broadcast_to(offsets[:, k], (len(pos), 3)), sw, head_height,
                  upper + fore)
        wrist = shoulder + ted_axes(o, sign)
        out[:, s] = shoulder
        out[:, e] = two_bone_elbow(shoulder, wrist, upper, fore, _side(ELBOW_POLE, sign))
        out[:, w] = wrist
    return out


def into_gesture_space(positions: np.ndarray, source_centre: np.ndarray,
                       centre: np.ndarray, amplitude: np.ndarray | float = 1.0,
                       rest_frame=None) -> np.ndarray:
    """(T, 10, 3) captured joints -> the same motion around `centre` (2, 3).

    `source_centre` is `clip_centre` of the captured clip the motion comes from;
    `amplitude` (scalar or (T,)) scales the excursion around it."""
    pos = np.asarray(positions, np.float64)
    amp = np.broadcast_to(np.asarray(amplitude, np.float64), (len(pos),))[:, None, None]
    exc = amp * (wrist_offsets(pos) - source_centre[None])
    first = pos[0] if rest_frame is None else np.asarray(rest_frame, np.float64)
    drop = DROP_LIMIT_SW * shoulder_width(first[None])
    exc[..., 1] = np.where(exc[..., 1] < 0, drop * np.tanh(exc[..., 1] / drop), exc[..., 1])
    offsets = centre[None] + exc
    return place_wrists(pos, offsets, rest_frame).astype(np.float32)


def rest_pose(torso: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(10, 3) a captured rest frame with the wrists at `rest` (2, 3; right-arm axes)."""
    return place_wrists(np.asarray(torso)[None], rest[None])[0].astype(np.float32)
