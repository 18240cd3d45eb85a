# SPDX-License-Identifier: GPL-3.0-or-later
"""model_runtime.bvh without Blender: the 10-joint writer against an independent reader,
seed poses from our own files and from the dataset's raw BVH, bad files."""

import numpy as np
import pytest

from model_runtime import bvh, skeleton
from model_runtime.errors import S2AGInputError
from support import ten_joint_positions


def _motion(n=40, spread=0.35, seed=0):
    rng = np.random.default_rng(seed)
    d = skeleton.TED_MEAN_DIR_VEC.reshape(9, 3)[None] + spread * rng.standard_normal((n, 9, 3))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_written_bvh_reads_back_to_the_generated_joints(tmp_path):
    d = _motion()
    path = bvh.write_text(tmp_path / "m.bvh", bvh.ten_joint_bvh_text(d, 15))
    parsed = bvh.read_bvh(path)
    assert parsed.names == list(bvh.TEN_JOINT_NAMES)
    assert len(parsed.frames) == len(d) and parsed.frame_time == pytest.approx(1 / 15)
    pos, rot = bvh.bvh_forward_kinematics(parsed)
    tails = bvh.bone_tails(parsed, pos, rot)
    expected = ten_joint_positions(d)
    for k, (a, b) in enumerate(skeleton.BONES):
        j = parsed.names.index(bvh.TEN_JOINT_NAMES[k])
        assert np.abs(pos[:, j] - expected[:, a]).max() < 1e-3      # cm, 5 decimals written
        if j in parsed.end_sites:
            assert np.abs(tails[:, j] - expected[:, b]).max() < 1e-3
    # Bone lengths are the skeleton's, every frame (a rigid skeleton, not stretched joints).
    lengths = np.linalg.norm(np.diff(expected[:, [0, 1]], axis=1), axis=-1)
    assert np.allclose(lengths, 100 * skeleton.TED_BONE_LENGTHS[0], atol=1e-6)
    # Euler angles are unwrapped: no 360-degree jumps between frames.
    assert np.abs(np.diff(parsed.frames[:, 6:], axis=0)).max() < 180


def test_seed_pose_from_our_own_bvh_is_that_frame(tmp_path):
    # Gesture-like spread: the shoulder line, which gives the character's facing, stays
    # within the 30 degrees that snap it to the file's axes.
    d = _motion(spread=0.12)
    path = tmp_path / "m.bvh"
    path.write_text(bvh.ten_joint_bvh_text(d, 15))
    for frame in (0, 7, 39):
        seed = bvh.seed_pose_from_bvh(path, frame).reshape(9, 3)
        assert np.abs(seed - d[frame]).max() < 1e-5


def test_seed_pose_from_the_dataset_bvh_matches_its_converted_joints(data_dir):
    expected = np.load(data_dir / "motion" / "bvh_samples_expected.npz")
    for i in range(int(expected["n_samples"])):
        path = data_dir / "motion" / "bvh_samples" / str(expected[f"file_{i}"])
        joints = expected[f"positions_{i}"][0]
        ref = np.stack([joints[b] - joints[a] for a, b in skeleton.BONES])
        ref /= np.linalg.norm(ref, axis=-1, keepdims=True)
        seed = bvh.seed_pose_from_bvh(path, 0).reshape(9, 3)
        angle = np.degrees(np.arccos(np.clip(np.sum(seed * ref, -1), -1, 1)))
        # Arms and spine agree; the collar (Shoulder_L joint vs the neck base) and the made-up
        # head top are defined differently by the two conversions; the bow leans the trunk,
        # which the dataset conversion keeps and the seed frame (snapped to axes) partly does.
        arms = [0, 4, 5, 7, 8]
        assert angle[arms].max() < 8.0, (path.name, angle.round(1))


def test_bad_bvh_files_are_named_with_the_problem(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\n")
    with pytest.raises(S2AGInputError, match="bad.bvh"):
        bvh.read_bvh(bad)
    good = tmp_path / "good.bvh"
    good.write_text(bvh.ten_joint_bvh_text(_motion(3), 15))
    with pytest.raises(S2AGInputError, match="outside the file's frames 0-2"):
        bvh.seed_pose_from_bvh(good, 3)
    with pytest.raises(S2AGInputError, match="no frames"):
        bvh.ten_joint_bvh_text(np.zeros((0, 27)), 15)
    with pytest.raises(S2AGInputError, match="exists"):
        bvh.write_text(good, "x")
    assert "ROOT Spine" in good.read_text()
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []


def test_a_bone_sweeping_past_the_opposite_of_its_rest_does_not_flip(tmp_path):
    """A smooth 3-degree-a-frame arm sweep through the direction opposite its rest: the
    written rotations and angle channels change smoothly too (no 180-degree flips)."""
    mean = skeleton.TED_MEAN_DIR_VEC.reshape(9, 3).astype(np.float64)
    mean /= np.linalg.norm(mean, axis=-1, keepdims=True)
    rest = mean[4]
    side = np.cross(rest, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    angles = np.radians(np.arange(120, 241, 3.0))          # passes 180: straight against rest
    d = np.repeat(mean[None], len(angles), axis=0)
    d[:, 4] = np.cos(angles)[:, None] * rest + np.sin(angles)[:, None] * side
    parsed_path = tmp_path / "sweep.bvh"
    parsed_path.write_text(bvh.ten_joint_bvh_text(d, 15))
    parsed = bvh.read_bvh(parsed_path)
    pos, rot = bvh.bvh_forward_kinematics(parsed)
    j = parsed.names.index("LeftUpperArm")
    step = np.einsum("fij,fik->fjk", rot[:-1, j], rot[1:, j])   # R_f^T R_{f+1}
    turn = np.degrees(np.arccos(np.clip((np.trace(step, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert turn.max() < 4.0, turn.max()                        # the bone's own 3 degrees
    assert np.abs(np.diff(parsed.frames[:, 6:], axis=0)).max() < 10.0
    tails = bvh.bone_tails(parsed, pos, rot)
    direction = tails[:, j] - pos[:, j]
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    assert np.abs(direction - d[:, 4] @ bvh.TED_TO_BVH.T).max() < 1e-4   # still exact


def test_a_seed_frame_full_of_nan_says_so(tmp_path):
    path = tmp_path / "m.bvh"
    text = bvh.ten_joint_bvh_text(_motion(spread=0.12), 15)
    head, motion = text.split("MOTION\n")
    lines = motion.split("\n")                      # "Frames:", "Frame Time:", frame 0, ...
    lines[2] = " ".join("nan" for _ in lines[2].split())
    path.write_text(head + "MOTION\n" + "\n".join(lines))
    with pytest.raises(S2AGInputError, match="frame 0 has .* not numbers .*pick another frame"):
        bvh.seed_pose_from_bvh(path, 0)
    assert bvh.seed_pose_from_bvh(path, 1).shape == (27,)
