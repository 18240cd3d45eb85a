# SPDX-License-Identifier: GPL-3.0-or-later
"""A generated motion -> take keys: shaping, and easing from and back to the rig's start pose.

The issue this answers: seeded with each rig's own rest pose, a T-pose rig and an A-pose rig
differed by up to 112 degrees on the arms for the first 6 s of the same speech. Now the
model starts in its own talking pose and each take eases from its rig's pose into it.
"""

import numpy as np
import pytest
from test_retarget import MAPPING, angle, humanoid, pose_matrices, ted_motion, world_dir

from model_runtime import retarget, take_keys
from model_runtime.errors import S2AGInputError
from model_runtime.skeleton import TED_MEAN_DIR_VEC

RATE = 24.0
MODEL_FPS = 15     # ted_motion's


def test_ease_weights_rise_and_fall_smoothly():
    w = take_keys.ease_weights(49, RATE, 0.5, 0.25)
    assert w[0] == 0.0 and w[-1] == 0.0
    assert np.all(w[12:-6] == 1.0)                 # 0.5 s in, 0.25 s out
    assert np.all(np.diff(w[:13]) > 0) and np.all(np.diff(w[-7:]) < 0)
    assert w[6] == pytest.approx(0.5)              # smoothstep: half-way at half the time
    assert np.diff(w[:13])[0] < np.diff(w[:13])[5]   # slow out of the pose, not a jolt
    assert np.all(take_keys.ease_weights(49, RATE, 0.0, None) == 1.0)


def test_blends_outside_their_range_are_refused():
    for bad in (-0.1, float("nan"), take_keys.MAX_BLEND_S + 1):
        with pytest.raises(S2AGInputError, match="blend"):
            take_keys.Shaping(blend_in_s=bad)
        with pytest.raises(S2AGInputError, match="blend"):
            take_keys.Shaping(blend_out_s=bad)


def test_shaped_directions_scale_around_the_mean_and_mirror():
    ted = ted_motion(10, seed=3).reshape(1, 10, 27)
    mean = TED_MEAN_DIR_VEC
    held = take_keys.shaped_directions(ted, mean, expressiveness=0.0)
    m = mean.reshape(9, 3).astype(np.float64)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    np.testing.assert_allclose(held[0], np.broadcast_to(m, (10, 9, 3)), atol=1e-12)
    same = take_keys.shaped_directions(ted, mean)
    np.testing.assert_allclose(same.reshape(1, 10, 27), ted, atol=1e-6)
    twice = take_keys.shaped_directions(take_keys.shaped_directions(ted, mean, mirror=True)
                                        .reshape(1, 10, 27), mean, mirror=True)
    np.testing.assert_allclose(twice, same, atol=1e-6)


def _solve(rig, ted, shaping):
    frame = retarget.character_frame(rig, MAPPING)
    base = {b: retarget.IDENTITY for b in MAPPING.values()}
    (_, keys), = take_keys.solve_takes(rig, MAPPING, frame, base, ted[None], TED_MEAN_DIR_VEC,
                                       shaping, RATE, MODEL_FPS)
    return keys


def _directions(rig, keys, f):
    pose = pose_matrices(rig, keys, f)
    return np.stack([world_dir(rig, pose, b) for b in MAPPING.values()])


def test_t_pose_and_a_pose_rigs_agree_after_the_blend_and_start_and_end_at_their_pose():
    ted = ted_motion(60, seed=4).reshape(60, 27)        # 4 s at 15 fps
    shaping = take_keys.Shaping(blend_in_s=0.5, blend_out_s=0.5)
    rigs = {arms: humanoid(arms) for arms in ("T", "A")}
    keys = {arms: _solve(rig, ted, shaping) for arms, rig in rigs.items()}
    n = len(keys["T"]["upper_arm.L"])
    assert n == take_keys.key_count(60, RATE, MODEL_FPS)
    rest = {arms: _directions(rig, {}, 0) for arms, rig in rigs.items()}
    for arms, rig in rigs.items():        # the first and last keys are the rig's own pose
        for f in (0, n - 1):
            assert angle(_directions(rig, keys[arms], f), rest[arms]).max() < 1e-6
    t_vs_a = [angle(_directions(rigs["T"], keys["T"], f),
                    _directions(rigs["A"], keys["A"], f)).max() for f in range(n)]
    assert max(t_vs_a[:12]) > np.radians(30)               # the arms start 45 degrees apart
    assert max(t_vs_a[12:n - 12]) < 1e-6                   # from 0.5 s on: the same motion
    plain = _solve(rigs["A"], ted, take_keys.Shaping(blend_in_s=0.0))
    for f in (12, 30, n - 13):
        np.testing.assert_allclose(keys["A"]["forearm.L"][f], plain["forearm.L"][f], atol=1e-6)


@pytest.mark.parametrize("rate, keys", [(1, 3), (2, 4), (10, 15), (23.976, 33), (24, 33),
                                        (30, 41)])
def test_the_last_key_reaches_the_end_of_the_speech_at_any_rate(rate, keys):
    """21 model frames (1.4 s of speech): at 1 fps the keys were at 0 and 1 s only, so the
    take stopped 0.33 s before its last generated frame."""
    ted = ted_motion(21, seed=5).reshape(21, 27)
    rig = humanoid("A")
    frame = retarget.character_frame(rig, MAPPING)
    base = {b: retarget.IDENTITY for b in MAPPING.values()}
    (_, got), = take_keys.solve_takes(rig, MAPPING, frame, base, ted[None], TED_MEAN_DIR_VEC,
                                      take_keys.Shaping(blend_in_s=0.0), rate, MODEL_FPS)
    n = len(got["upper_arm.L"])
    assert n == keys == take_keys.key_count(21, rate, MODEL_FPS)
    assert (n - 1) / rate >= 20 / 15 - 1e-9 > (n - 2) / rate   # the first key past the end
    last, = take_keys.solve_takes(rig, MAPPING, frame, base, ted[None, -1:], TED_MEAN_DIR_VEC,
                                  take_keys.Shaping(blend_in_s=0.0), rate, MODEL_FPS)
    for bone, q in got.items():                  # the last key holds the last generated pose
        assert abs(abs(float(np.dot(q[-1], last[1][bone][0]))) - 1) < 1e-5
