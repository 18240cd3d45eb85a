# SPDX-License-Identifier: GPL-3.0-or-later
"""Bring captured arm motion into the conversational gesture space.

The Bandai clips wave and raise the hands mostly above the shoulders; speakers gesture in a
box in front of the torso (McNeill 1992). Each wrist is moved, relative to its own
shoulder, by a compressive map of its excursion from the clip's rest:

    rel' = rest' + soft(gain * (rel - rest))      per axis, soft = limit * tanh(. / limit)

so the timing and the shape of the captured trajectory are kept (every stroke stays a
stroke), its size shrinks, and the rest (arms hanging) becomes "hands loosely in front of
the belly". The elbow is then placed by two-bone inverse kinematics with the arm's own
lengths, bending outward and back as a relaxed arm does. Torso, neck and head are the
captured ones; the shoulders' shrug is halved.

TED frame: x to the character's right, y down, z forward; joints 4-6 are the left arm.
"""

from __future__ import annotations

import numpy as np

ARMS = ((4, 5, 6, -1.0), (7, 8, 9, 1.0))   # shoulder, elbow, wrist, outward sign of x
# A hand "at rest" in front of the belly, relative to its shoulder for the right arm
# (x mirrored for the left): 6 cm inward, 27 cm down, 25 cm forward.
REST_WRIST = np.array([-0.06, 0.27, 0.25])
# Per axis (outward, up, forward): gain on the captured excursion and the soft limit (m).
GAIN = np.array([0.45, 0.40, 0.45])
LIMIT = np.array([0.17, 0.22, 0.14])
RAISE_FORWARD = 0.35    # a raised hand also comes forward (gestures happen in front)
SHRUG = 0.5             # share of the captured shoulder motion that is kept
REACH = 0.97            # the wrist stays within this share of the arm's length
ELBOW_POLE = np.array([0.35, 1.0, -0.35])  # right arm: elbow out, down and back


def _side(v: np.ndarray, sign: float) -> np.ndarray:
    """A right-arm vector for the arm whose outward x has this sign."""
    return v * np.array([sign, 1.0, 1.0])


def source_rest(positions: np.ndarray) -> np.ndarray:
    """(2, 3) each wrist relative to its shoulder at the clip's first frame (its rest)."""
    first = positions[0]
    return np.stack([first[w] - first[s] for s, _, w, _ in ARMS])


def soft(x: np.ndarray, limit: np.ndarray) -> np.ndarray:
    return limit * np.tanh(x / limit)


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


def into_gesture_space(positions: np.ndarray, rest: np.ndarray,
                       amplitude: np.ndarray | float = 1.0, rest_frame=None) -> np.ndarray:
    """(T, 10, 3) captured joints -> the same motion with the arms in the gesture space.

    `rest` is `source_rest` of the clip (its arms hanging) and `rest_frame` the clip's rest
    frame (default: the first of `positions`); `amplitude` (scalar or (T,)) scales the
    excursion, so loud passages gesture larger."""
    pos = np.array(positions, np.float64)
    amp = np.broadcast_to(np.asarray(amplitude, np.float64), (len(pos),))[:, None]
    out = pos.copy()
    neck = pos[:, 1]
    first = pos[0] if rest_frame is None else np.asarray(rest_frame, np.float64)
    for k, (s, e, w, sign) in enumerate(ARMS):
        upper = np.linalg.norm(pos[:, e] - pos[:, s], axis=-1).mean()
        fore = np.linalg.norm(pos[:, w] - pos[:, e], axis=-1).mean()
        shoulder = neck + (first[s] - first[1]) + SHRUG * ((pos[:, s] - neck)
                                                           - (first[s] - first[1]))
        rel = pos[:, w] - pos[:, s]
        exc = _side(rel - rest[k], sign)             # right-arm axes: +x outward
        exc[:, 1] *= -1.0                            # +y up
        # louder speech reaches further out, but never past the limits
        new = soft(exc * GAIN * amp, LIMIT * np.clip(amp, 0.5, 1.0))
        new[:, 2] += RAISE_FORWARD * np.maximum(new[:, 1], 0.0)
        new[:, 1] *= -1.0
        target = _side(REST_WRIST + new, sign)
        reach = (upper + fore) * REACH
        dist = np.linalg.norm(target, axis=-1, keepdims=True)
        target *= np.minimum(1.0, reach / np.maximum(dist, 1e-8))
        wrist = shoulder + target
        out[:, s] = shoulder
        out[:, e] = two_bone_elbow(shoulder, wrist, upper, fore, _side(ELBOW_POLE, sign))
        out[:, w] = wrist
    return out.astype(np.float32)
