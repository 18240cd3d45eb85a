# SPDX-License-Identifier: GPL-3.0-or-later
"""Retargeting maths without bpy: random chains and humanoids, T- and A-pose, extra bones,
object transforms; direction accuracy, twist, untouched bones, sign continuity, the seed."""

import numpy as np
import pytest

from model_runtime import retarget as rt
from model_runtime.bone_map import SLOTS
from model_runtime.errors import S2AGInputError
from model_runtime.skeleton import TED_MEAN_DIR_VEC, TED_TO_BLENDER

TOL_RAD = 1e-4


# --- an independent forward kinematics with 4x4 matrices, as Blender composes them -------------

def quat_matrix(q):
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_matrices(rig, quats, frame=None):
    """Armature-space pose matrices: pose[b] = pose[p] @ inv(rest[p]) @ rest[b] @ R(q[b])."""
    out = {}
    for i, name in enumerate(rig.names):
        q = quats.get(name, rt.IDENTITY)
        q = np.asarray(q)[frame] if frame is not None and np.ndim(q) == 2 else q
        basis = np.eye(4)
        basis[:3, :3] = quat_matrix(q)
        p = rig.parents[i]
        if p < 0:
            out[name] = rig.rest[i] @ basis
        else:
            out[name] = out[rig.names[p]] @ np.linalg.inv(rig.rest[p]) @ rig.rest[i] @ basis
    return out


def world_dir(rig, pose, name):
    d = rig.world[:3, :3] @ pose[name][:3, 1]
    return d / np.linalg.norm(d)


def angle(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1))


# --- rigs ------------------------------------------------------------------------------------

def bone_matrix(head, tail, hint):
    """A Blender-like bone frame: Y along the bone, Z from a roll hint, at the head."""
    y = np.subtract(tail, head, dtype=np.float64)
    y /= np.linalg.norm(y)
    z = np.asarray(hint, np.float64) - np.dot(hint, y) * y
    z /= np.linalg.norm(z)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = np.cross(y, z), y, z, head
    return m


def random_rotation(rng):
    q = rng.normal(size=4)
    return quat_matrix(q / np.linalg.norm(q))


def object_matrix(rot=None, scale=(1, 1, 1), loc=(0, 0, 0)):
    m = np.eye(4)
    m[:3, :3] = (np.eye(3) if rot is None else np.asarray(rot)) @ np.diag(scale)
    m[:3, 3] = loc
    return m


def rot_x(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def humanoid(arms="T", data_rot=None, world=None, rng=None):
    """A Blender-convention upper body (faces -Y, left +X, Z up) with extra bones everywhere:
    three spine bones under the chest, a second neck bone, twist bones on both arm segments,
    hands, legs. Random rolls. `data_rot` turns the whole armature data (e.g. Y-up FBX data)."""
    rng = rng or np.random.default_rng(1)
    data_rot = np.eye(3) if data_rot is None else data_rot
    drop = {"T": 0.0, "A": 45.0}[arms]
    bones = {}

    def add(name, parent, head, tail):
        head, tail = data_rot @ np.asarray(head, float), data_rot @ np.asarray(tail, float)
        hint = rng.normal(size=3)
        bones[name] = (parent, bone_matrix(head, tail, hint), np.linalg.norm(tail - head))

    add("root", None, (0, 0, 0), (0, 0.3, 0))
    add("hips", "root", (0, 0, 1.0), (0, 0.01, 1.1))
    add("spine.001", "hips", (0, 0.01, 1.1), (0, 0.0, 1.22))
    add("spine.002", "spine.001", (0, 0.0, 1.22), (0, -0.01, 1.34))
    add("chest", "spine.002", (0, -0.01, 1.34), (0, 0.01, 1.5))
    add("neck", "chest", (0, 0.01, 1.5), (0, -0.01, 1.58))
    add("neck.001", "neck", (0, -0.01, 1.58), (0, -0.02, 1.65))
    add("head", "neck.001", (0, -0.02, 1.65), (0, -0.02, 1.85))
    for side, sx in (("L", 1.0), ("R", -1.0)):
        c = np.cos(np.radians(drop))
        s = np.sin(np.radians(drop))
        sh = np.array([sx * 0.18, 0.02, 1.47])
        el = sh + 0.28 * np.array([sx * c, 0.0, -s])
        wr = el + 0.26 * np.array([sx * c, -0.05, -s])
        add(f"clavicle.{side}", "chest", (sx * 0.02, -0.02, 1.46), sh)
        add(f"upper_arm.{side}", f"clavicle.{side}", sh, el)
        add(f"upper_arm_twist.{side}", f"upper_arm.{side}", (sh + el) / 2, el)
        add(f"forearm.{side}", f"upper_arm.{side}", el, wr)
        add(f"forearm_twist.{side}", f"forearm.{side}", (el + wr) / 2, wr)
        add(f"hand.{side}", f"forearm.{side}", wr, wr + (wr - el) * 0.3)
        add(f"thigh.{side}", "hips", (sx * 0.1, 0, 1.0), (sx * 0.1, 0, 0.55))
    return rt.RigRest.build(bones, world)


MAPPING = {"spine": "chest", "neck": "neck", "head": "head", "clavicle.L": "clavicle.L",
           "upper_arm.L": "upper_arm.L", "forearm.L": "forearm.L", "clavicle.R": "clavicle.R",
           "upper_arm.R": "upper_arm.R", "forearm.R": "forearm.R"}


def ted_motion(frames=120, seed=0, swing=1.0):
    """Smooth TED-frame directions around the mean pose, with big arm swings."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 15.0
    phase = rng.uniform(0, 2 * np.pi, (1, 9, 3))
    freq = rng.uniform(0.3, 1.2, (1, 9, 3))
    amp = np.full((1, 9, 3), 0.25)
    amp[:, [4, 5, 7, 8]] = 0.9 * swing
    d = TED_MEAN_DIR_VEC.reshape(1, 9, 3) + amp * np.sin(2 * np.pi * freq * t + phase)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def check_directions(rig, mapping, quats, targets_world, base=None):
    got = rt.world_directions(rig, {**(base or {}), **quats})
    errs = [angle(got[b], targets_world[..., SLOTS.index(s), :]).max()
            for s, b in mapping.items() if b]
    return max(errs)


# --- tests -----------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(6))
def test_random_trees_hit_every_target(seed):
    rng = np.random.default_rng(seed)
    n = 30
    bones = {}
    for i in range(n):
        parent = None if i == 0 else f"b{rng.integers(0, i)}"
        m = np.eye(4)
        m[:3, :3] = random_rotation(rng)
        m[:3, 3] = rng.normal(size=3)
        bones[f"b{i}"] = (parent, m, rng.uniform(0.1, 1.0))
    world = object_matrix(random_rotation(rng), rng.uniform(0.01, 3.0, 3), rng.normal(size=3))
    rig = rt.RigRest.build(dict(reversed(list(bones.items()))), world)   # any input order
    mapping = dict(zip(SLOTS, (f"b{i}" for i in rng.choice(n, 9, replace=False))))
    base = {f"b{i}": rng.normal(size=4) for i in range(n)}
    targets = rng.normal(size=(50, 9, 3))
    targets /= np.linalg.norm(targets, axis=-1, keepdims=True)
    quats = rt.retarget(rig, mapping, targets, base)
    assert set(quats) == set(mapping.values())
    assert all(q.shape == (50, 4) and q.dtype == np.float32 for q in quats.values())
    assert check_directions(rig, mapping, quats, targets, base) < TOL_RAD
    # The independent 4x4 forward kinematics agrees (frame 7).
    pose = pose_matrices(rig, {**base, **quats}, frame=7)
    for slot, bone in mapping.items():
        assert angle(world_dir(rig, pose, bone), targets[7, SLOTS.index(slot)]) < TOL_RAD


OBJECTS = {
    "identity": (np.eye(3), object_matrix()),
    # Mixamo FBX import: Y-up armature data, the object turned 90 degrees about X, scale 0.01.
    "mixamo fbx": (rot_x(-90), object_matrix(rot_x(90), (0.01,) * 3, (1, 2, 3))),
    # UE-style data facing +Y, the object turned about Z and moved.
    "ue turned": (rot_z(180), object_matrix(rot_z(30), (1,) * 3, (-4, 0, 0.5))),
    "non-uniform": (np.eye(3), object_matrix(rot_z(-70) @ rot_x(20), (0.5, 2.0, 1.3), (0, 5, 0))),
    "mirrored": (np.eye(3), object_matrix(np.eye(3), (-1, 1, 1))),
}


@pytest.mark.parametrize("arms", ["T", "A"])
@pytest.mark.parametrize("obj", list(OBJECTS))
def test_humanoids_follow_the_generated_motion(arms, obj):
    data_rot, world = OBJECTS[obj]
    rig = humanoid(arms, data_rot, world)
    ted = ted_motion(90)
    frame = rt.character_frame(rig, MAPPING)
    targets = rt.ted_to_world(ted, frame)
    quats = rt.retarget_ted(rig, MAPPING, ted)
    assert check_directions(rig, MAPPING, quats, targets) < TOL_RAD
    pose = pose_matrices(rig, quats, frame=40)
    for slot, bone in MAPPING.items():
        assert angle(world_dir(rig, pose, bone), targets[40, SLOTS.index(slot)]) < TOL_RAD


def test_character_frame_follows_the_rig_not_its_data_axes():
    # Y-up data under Rx(90): the character stands upright in the world, facing -Y.
    rig = humanoid("T", *OBJECTS["mixamo fbx"])
    np.testing.assert_allclose(rt.character_frame(rig, MAPPING), np.eye(3), atol=1e-9)
    rig = humanoid("A", *OBJECTS["ue turned"])
    np.testing.assert_allclose(rt.character_frame(rig, MAPPING), rot_z(30) @ rot_z(180),
                               atol=1e-9)
    # A T-pose character in the world: TED "down" is world -Z, TED "forward" is the facing.
    rig = humanoid("T", np.eye(3), object_matrix(rot_z(90)))
    down_fwd = rt.ted_to_world(np.tile([[0, 1, 0], [0, 0, 1], [1, 0, 0]], (3, 1)),
                               rt.character_frame(rig, MAPPING))
    np.testing.assert_allclose(down_fwd[:3], [[0, 0, -1], [1, 0, 0], [0, -1, 0]], atol=1e-9)
    # Without arms mapped the object's rotation is all there is.
    partial = {"neck": "neck", "head": "head"}
    np.testing.assert_allclose(rt.character_frame(rig, partial), rot_z(90), atol=1e-9)


def test_mirrored_data_under_a_mirroring_object_faces_as_the_world_shows_it():
    """Left and up alone cannot tell a mirrored character (the object's scale -1) from
    mirrored data that the object mirrors back; the rest pose's lean (elbows, neck) can."""
    mirror = np.diag([-1.0, 1.0, 1.0])
    # A mirrored character: its .L side at world -X, still facing -Y.
    rig = humanoid("A", np.eye(3), object_matrix(mirror))
    np.testing.assert_allclose(rt.character_frame(rig, MAPPING), mirror, atol=1e-9)
    # Mirrored (and Y-up, centimetre) data that the object puts back: the plain rig's frame.
    for data, world in ((mirror, mirror), (100 * rot_x(-90) @ mirror, mirror @ rot_x(90) / 100)):
        rig = humanoid("T", data, object_matrix(world))
        np.testing.assert_allclose(rt.character_frame(rig, MAPPING), np.eye(3), atol=1e-9)


def test_rest_pose_targets_give_identity_and_mean_pose_is_reachable():
    rig = humanoid("A")
    dirs = rt.world_directions(rig)
    rest_targets = np.stack([dirs[MAPPING[s]] for s in SLOTS])[None]
    quats = rt.retarget(rig, MAPPING, rest_targets)
    for q in quats.values():
        np.testing.assert_allclose(q[0], [1, 0, 0, 0], atol=1e-6)


def test_twist_is_kept_and_unmapped_bones_are_untouched():
    rng = np.random.default_rng(3)
    rig = humanoid("A", rng=rng)
    base = {n: np.array([1.0, *rng.normal(scale=0.2, size=3)]) for n in rig.names}
    ted = ted_motion(30, seed=2)
    quats = rt.retarget_ted(rig, MAPPING, ted, base)
    assert set(quats) == set(MAPPING.values())      # keys for mapped bones only
    for f in (0, 17, 29):
        before = pose_matrices(rig, base, frame=f)
        after = pose_matrices(rig, {**base, **quats}, frame=f)
        # Bones outside the mapped chains keep their pose exactly.
        for name in ("root", "hips", "spine.001", "spine.002", "thigh.L", "thigh.R"):
            np.testing.assert_allclose(after[name], before[name], atol=1e-12)
        # Each mapped bone turns by a swing about an axis perpendicular to where its parent
        # chain put it: no twist about its own axis.
        for name in MAPPING.values():
            i = rig.index(name)
            p = rig.names[rig.parents[i]]
            current = (after[p] @ np.linalg.inv(rig.rest[rig.parents[i]]) @ rig.rest[i]
                       @ _basis(base[name]))
            delta = after[name][:3, :3] @ current[:3, :3].T
            axis = _rotation_axis(delta)
            if axis is not None:
                assert abs(axis @ current[:3, 1]) < 1e-6, name
    # Extra bones in the chains keep their own (base) rotation: their keys are not written,
    # and the mapped children compensate (checked above by exact directions).
    assert check_directions(rig, MAPPING, quats, rt.ted_to_world(
        ted, rt.character_frame(rig, MAPPING)), base) < TOL_RAD


def _basis(q):
    m = np.eye(4)
    m[:3, :3] = quat_matrix(q)
    return m


def _rotation_axis(r):
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    n = np.linalg.norm(v)
    return None if n < 1e-9 else v / n


def test_quaternions_are_sign_continuous():
    rig = humanoid("T")
    frames = 400
    t = np.linspace(0, 6 * np.pi, frames)    # three full turns of every target
    spin = np.stack([np.cos(t), np.sin(t) * 0.3, np.sin(t)], -1)
    targets = np.repeat(spin[:, None, :], 9, axis=1)
    targets /= np.linalg.norm(targets, axis=-1, keepdims=True)
    quats = rt.retarget(rig, MAPPING, targets)
    for name, q in quats.items():
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        assert dots.min() > 0, name
        assert q[0, 0] >= 0 or abs(q[0, 0]) < 1e-6  # first frame in the identity's hemisphere
    assert check_directions(rig, MAPPING, quats, targets) < TOL_RAD
    # Batched takes: (K, F, 9, 3) -> (K, F, 4), continuous along frames.
    batch = rt.retarget(rig, MAPPING, np.stack([targets, targets[::-1]]))
    assert batch["forearm.L"].shape == (2, frames, 4)
    np.testing.assert_allclose(batch["forearm.L"][0], quats["forearm.L"], atol=1e-6)
    assert np.sum(batch["head"][1, 1:] * batch["head"][1, :-1], -1).min() > 0


def test_seed_pose_inverts_the_retarget():
    for obj in ("identity", "mixamo fbx", "non-uniform"):
        rig = humanoid("A", *OBJECTS[obj])
        ted = ted_motion(20, seed=5)
        quats = rt.retarget_ted(rig, MAPPING, ted)
        seed = rt.seed_pose_directions(rig, MAPPING, {n: q[11] for n, q in quats.items()})
        assert seed.shape == (27,) and seed.dtype == np.float32
        np.testing.assert_allclose(seed, ted[11].reshape(-1), atol=1e-5)
    # Unmapped slots take the mean; the rest pose of a Blender rig reads back as TED.
    partial = {k: v for k, v in MAPPING.items() if k not in ("head", "forearm.R")}
    rig = humanoid("T")
    seed = rt.seed_pose_directions(rig, partial, {}).reshape(9, 3)
    mean = TED_MEAN_DIR_VEC.reshape(9, 3)
    for slot in ("head", "forearm.R"):
        k = SLOTS.index(slot)
        np.testing.assert_allclose(seed[k], mean[k] / np.linalg.norm(mean[k]), atol=1e-6)
    up_arm = rt.world_directions(rig)["upper_arm.L"]   # T-pose: along +X = TED -x
    np.testing.assert_allclose(seed[SLOTS.index("upper_arm.L")], up_arm @ TED_TO_BLENDER,
                               atol=1e-6)


def test_bad_input_is_reported():
    rig = humanoid("T")
    ok = rt.ted_to_world(ted_motion(4), np.eye(3))
    with pytest.raises(S2AGInputError, match="not in the armature"):
        rt.retarget(rig, {**MAPPING, "head": "Head"}, ok)
    with pytest.raises(S2AGInputError, match="unknown slot"):
        rt.retarget(rig, {"tail": "head"}, ok)
    with pytest.raises(S2AGInputError, match="both"):
        rt.retarget(rig, {"neck": "head", "head": "head"}, ok)
    with pytest.raises(S2AGInputError, match="empty"):
        rt.retarget(rig, {}, ok)
    bad = ok.copy()
    bad[2, 4, 1] = np.nan
    with pytest.raises(S2AGInputError, match="NaN"):
        rt.retarget(rig, MAPPING, bad)
    bad[2, 4] = 0.0
    with pytest.raises(S2AGInputError, match="zero-length"):
        rt.retarget(rig, MAPPING, bad)
    with pytest.raises(S2AGInputError, match=r"\(\.\.\., 27\)"):
        rt.retarget(rig, MAPPING, np.zeros((4, 8, 3)))
    bones = {"a": (None, np.eye(4), 1.0), "b": ("a", np.eye(4), 0.0)}
    with pytest.raises(S2AGInputError, match="zero length"):
        rt.retarget(rt.RigRest.build(bones), {"head": "b"}, ok)
    with pytest.raises(S2AGInputError, match="not in the armature"):
        rt.RigRest.build({"a": ("ghost", np.eye(4))})
    with pytest.raises(S2AGInputError, match="cycle"):
        rt.RigRest.build({"a": ("b", np.eye(4)), "b": ("a", np.eye(4))})
    with pytest.raises(S2AGInputError, match="not a rotation"):
        rt.RigRest.build({"a": (None, np.diag([2.0, 1, 1, 1]))})
    with pytest.raises(S2AGInputError, match="zero scale"):
        rt.RigRest.build({"a": (None, np.eye(4))}, np.diag([1.0, 0, 1, 1]))
    with pytest.raises(S2AGInputError, match="no bones"):
        rt.RigRest.build({})


@pytest.mark.parametrize("rate, count", [(24.0, 153), (24000 / 1001, 152), (25.0, 159),
                                         (30.0, 191), (60.0, 381), (15.0, 96)])
def test_resampling_to_scene_rates(rate, count):
    rng = np.random.default_rng(0)
    q = rt.make_continuous(rt.qnormalize(np.cumsum(rng.normal(scale=0.05, size=(96, 4)), 0)
                                         + [4, 0, 0, 0]))
    assert rt.scene_frame_count(96, 15, rate) == count     # last key within (96 - 1) / 15 s
    i0, i1, a = rt.resample_positions(len(q), 15, rate)
    out = rt.make_continuous(rt.slerp(q[i0], q[i1], a), q[0])   # slerped to the scene rate
    assert out.shape == (count, 4)
    assert np.sum(out[1:] * out[:-1], -1).min() > 0
    # Scene frames that fall on a source frame reproduce it.
    k = np.arange(count)
    on_source = np.isclose((k * 15 / rate) % 1, 0) | np.isclose((k * 15 / rate) % 1, 1)
    src = np.rint(k[on_source] * 15 / rate).astype(int)
    np.testing.assert_allclose(out[on_source], q[src], atol=1e-6)


def test_slerp_and_direction_resampling():
    a = np.array([1.0, 0, 0, 0])
    b = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])   # 90 degrees about Z
    mid = rt.slerp(a, -b, 0.5)                                   # takes the short way
    np.testing.assert_allclose(np.abs(mid), [np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)],
                               atol=1e-12)
    d = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    half = rt.resample_directions(d, 15, 30)
    np.testing.assert_allclose(half[1], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-12)


def test_partial_follow_of_a_constrained_parent():
    """follow < 1 (a bone held part-way by a constraint, like Rigify's neck_follow)."""
    up = bone_matrix((0, 0, 0), (0, 0, 1), (0, 1, 0))
    bones = {"chest": (None, up, 1.0), "neck": ("chest", bone_matrix((0, 0, 1), (0, 0, 2),
                                                                     (0, 1, 0)), 1.0, 0.5),
             "head": ("chest", bone_matrix((0, 0, 2), (0, 0, 3), (0, 1, 0)), 1.0, 0.0)}
    rig = rt.RigRest.build(bones)
    # 60 degrees about the chest's own X axis, which is world -X here
    turn = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0, 0])
    d = rt.world_directions(rig, {"chest": turn})
    np.testing.assert_allclose(d["chest"], [0, np.sin(np.pi / 3), np.cos(np.pi / 3)],
                               atol=1e-12)
    np.testing.assert_allclose(d["neck"], [0, np.sin(np.pi / 6), np.cos(np.pi / 6)],
                               atol=1e-12)                      # half of it: 30 degrees
    np.testing.assert_allclose(d["head"], [0, 0, 1], atol=1e-12)  # none of it
    rng = np.random.default_rng(4)
    targets = rng.normal(size=(20, 9, 3))
    targets /= np.linalg.norm(targets, axis=-1, keepdims=True)
    mapping = {"spine": "chest", "neck": "neck", "head": "head"}
    quats = rt.retarget(rig, mapping, targets)
    assert check_directions(rig, mapping, quats, targets) < TOL_RAD


def test_follow_weights_of_a_turned_and_an_unturnable_bone():
    """The probe's follow weights: a rigid child takes all of the turn, a half-follower half;
    a fully constrained bone does not turn, so nothing follows it (no division by zero)."""
    import warnings

    def turn(angle):
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    turns = np.stack([turn(0.2), turn(0.2), turn(0.1), np.eye(3)])
    np.testing.assert_allclose(rt.follow_weights(turns[0], turns), [1, 1, 0.5, 0],
                               atol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")            # no "invalid value encountered in divide"
        w = rt.follow_weights(np.eye(3), np.stack([np.eye(3), turn(0.2)]))
    assert np.array_equal(w, [0.0, 0.0])


def _joint_x_along_bone(rig):
    """The same rig with every bone's frame turned 90 degrees about its Z axis, so its X axis
    runs along the bone and its Y axis is off it (FBX joints whose axes are not Blender's)."""
    bones = {}
    for i, name in enumerate(rig.names):
        m = rig.rest[i].copy()
        m[:3, 0], m[:3, 1] = rig.rest[i, :3, 1], -rig.rest[i, :3, 0]
        parent = rig.names[rig.parents[i]] if rig.parents[i] >= 0 else None
        bones[name] = (parent, m, rig.lengths[i])
    return bones


def test_bones_whose_y_axis_is_off_their_limb_are_aimed_along_it():
    plain = humanoid("A", *OBJECTS["mixamo fbx"])
    heads = {n: (parent, m[:3, 3], m[:3, 1]) for n, (parent, m, _) in
             _joint_x_along_bone(plain).items()}
    ends = rt.limb_ends(heads, MAPPING)
    assert ends["chest"] == "neck" and ends["neck"] == "head"       # the next slot's bone
    assert ends["forearm.L"] == "hand.L"                            # past the twist bone
    assert ends["upper_arm.R"] == "forearm.R" and ends["clavicle.L"] == "upper_arm.L"
    assert "head" not in ends                                        # no child: its Y axis
    # A conventional rig, whose bones point along their limbs, keeps every Y axis.
    conventional = {n: (plain.names[plain.parents[i]] if plain.parents[i] >= 0 else None,
                        plain.rest[i, :3, 3], plain.rest[i, :3, 1])
                    for i, n in enumerate(plain.names)}
    assert rt.limb_ends(conventional, MAPPING) == {}
    bones = _joint_x_along_bone(plain)
    rig = rt.RigRest.build(bones, plain.world, {b: bones[e][1][:3, 3] for b, e in ends.items()})
    ted = ted_motion(30, seed=2)
    quats = rt.retarget_ted(rig, MAPPING, ted)
    targets = rt.ted_to_world(ted, rt.character_frame(rig, MAPPING))
    for f in (0, 13, 29):
        pose = pose_matrices(rig, quats, f)
        for slot, b in MAPPING.items():
            if b in ends:   # what the mesh shows: the line from the head to the limb's end
                d = rig.world[:3, :3] @ (pose[ends[b]][:3, 3] - pose[b][:3, 3])
            else:
                d = world_dir(rig, pose, b)
            assert angle(d, targets[f, SLOTS.index(slot)]) < 1e-6, (slot, f)
    seed = rt.seed_pose_directions(rig, MAPPING, {n: q[13] for n, q in quats.items()})
    np.testing.assert_allclose(seed, ted[13].reshape(-1), atol=1e-5)
