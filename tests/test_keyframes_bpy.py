# SPDX-License-Identifier: GPL-3.0-or-later
"""Takes written into bpy 5.0.1 on Rigify-, Mixamo- and UE-style rigs, checked frame by frame.

The bpy work runs in a subprocess (tests/keyframes_bpy_helper.py; bpy can be imported once
per process and must not leak into other tests) with its profile folders in tmp_path. Motions
are made here: a real generated one (untrained compact model on the bundled speech) and a
synthetic one with big arm swings.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model_runtime import backend
from model_runtime.generate import ASSETS_DIR, Request, generate
from model_runtime.skeleton import TED_MEAN_DIR_VEC
from model_runtime.untrained import untrained_bundle

REPO = Path(__file__).resolve().parents[1]
HELPER = Path(__file__).with_name("keyframes_bpy_helper.py")
SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"
MAX_DEGREES = 2.0


def swinging_motion(frames=90):
    """Unit TED directions: from the mean pose the arms swing through 150 degrees and more
    (upper arms +-75 degrees at 0.6 Hz, forearms +-80 degrees at 0.5 Hz), the head nods."""
    t = np.arange(frames) / 15.0
    mean = TED_MEAN_DIR_VEC.reshape(9, 3).astype(np.float64)
    d = np.tile(mean / np.linalg.norm(mean, axis=-1, keepdims=True), (frames, 1, 1))
    swings = {1: ((1, 0, 0), 20, 0.4, 0.0), 4: ((0, 0, 1), 75, 0.6, 0.0),
              5: ((1, 0, 0), 80, 0.5, 1.0), 7: ((0, 0, 1), 75, 0.6, 2.0),
              8: ((0, 1, 0), 80, 0.5, 3.0)}
    for bone, (axis, amp_deg, freq, phase) in swings.items():
        angle = np.radians(amp_deg) * np.sin(2 * np.pi * freq * t + phase)
        d[:, bone] = _rotate(d[:, bone], np.asarray(axis, np.float64), angle)
    return d


def _rotate(v, axis, angle):
    """Rodrigues: rotate vectors v (F, 3) about a unit axis by angles (F,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * (v @ axis)[:, None] * (1 - c)


@pytest.fixture(scope="module")
def helper_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("keyframes_bpy")
    text = SPEECH.with_suffix(".txt").read_text()
    bundle = untrained_bundle(text, seed=0)
    engine = backend.load_engine(bundle.config, bundle.generator, "numpy")   # quicker here
    motion = generate(bundle, Request(SPEECH, text, n_samples=1), engine=engine)
    # 3 s of each keeps the frame-by-frame check quick.
    generated = motion.trimmed()[0, :45].reshape(-1, 9, 3).astype(np.float64)
    np.savez(tmp / "motions.npz", generated=generated, swinging=swinging_motion(45))
    profile = {k: tmp / k.lower() for k in
               ("BLENDER_USER_RESOURCES", "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS")}
    for d in profile.values():
        d.mkdir()
    env = {**os.environ, **{k: str(v) for k, v in profile.items()}}
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(
        [sys.executable, "-I", str(HELPER), str(REPO), str(tmp / "motions.npz"), str(tmp)],
        capture_output=True, text=True, env=env, cwd=tmp, timeout=300, stdin=subprocess.DEVNULL)
    log = f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    assert proc.returncode == 0, log
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT:")]
    assert len(lines) == 1, log
    result = json.loads(lines[0][len("RESULT:"):])
    result["n_generated"] = len(generated)
    return result


RIGS = ("rigify", "mixamo", "ue", "rigify_generated", "mixamo_fbx", "ue_parented",
        "rigify_mirrored", "mixamo_stretched")
# Mixamo's FBX as the importer leaves it (bones' Y axes off their limbs), a rig under a turned
# and scaled parent, a mirrored one and a non-uniformly scaled one: checked at one rate.
ALL_RATES = {"rigify", "mixamo", "ue"}


@pytest.mark.parametrize("rig", RIGS)
def test_every_mapped_bone_follows_the_motion_on_every_frame(helper_result, rig):
    r = helper_result
    assert r[f"{rig}_mapping_ok"], "bone detection on the built rig"
    assert r[f"{rig}_facing_error_deg"] < 1e-3
    errors = r[f"{rig}_errors_deg"]
    rates = ("24", "23.976", "60") if rig in ALL_RATES else ("24",)
    assert r[f"{rig}_rates"] == list(rates)
    expected = {f"{m}@{rate}/{path}" for m in ("generated", "swinging")
                for rate in rates for path in ("quat15", "scene")}
    if rig == "rigify_generated":
        expected |= {k + "/deform" for k in expected}
    else:
        expected |= {f"{m}@24/plain" for m in ("generated", "swinging")}
    assert set(errors) == expected
    print(rig, {k: round(v, 4) for k, v in errors.items()})
    # Solved at the scene rate: exact up to float32 keys, on every frame, on the keyed bones
    # and (generated Rigify rig) on the deforming bones that follow them through constraints.
    assert max(v for k, v in errors.items() if "/quat15" not in k) < 0.05, errors
    # Solved at 15 fps and slerped to the scene rate: within 2 degrees on the generated motion;
    # the violent synthetic swings (forearms 16 degrees a source frame) stay within a few.
    assert max(v for k, v in errors.items() if k.startswith("generated")) < MAX_DEGREES, errors
    assert max(errors.values()) < 6.0, errors


@pytest.mark.parametrize("rig", RIGS)
def test_takes_are_new_quaternion_actions_with_the_right_range(helper_result, rig):
    r = helper_result
    names = r[f"{rig}_take_names"]
    label = f"{rig} take"
    assert names == [label] + [f"{label}.{i:03d}" for i in range(1, len(names))]
    for key, (got, want, n_src) in r[f"{rig}_ranges"].items():
        assert got == want, key
        rate = {"24": 24, "23.976": 24000 / 1001, "60": 60}[key.split("@")[1].split("/")[0]]
        assert want[0] == 11
        assert want[1] == 11 + int(np.floor((n_src - 1) * rate / 15 + 1e-9)), key
    channels = r[f"{rig}_channels"]
    bones = {c[0] for c in channels}
    assert len(bones) == 9 and len(channels) == 36
    assert all(prop == "rotation_quaternion" and group == bone and interp == "BEZIER"
               for bone, prop, _, group, interp in channels)
    assert {c[2] for c in channels} == {0, 1, 2, 3}
    switches = ['pose.bones["upper_arm_parent.L"]["IK_FK"]',
                'pose.bones["upper_arm_parent.R"]["IK_FK"]'] if rig == "rigify_generated" else []
    assert r[f"{rig}_fk_switches"] == r[f"{rig}_other_channels"] == switches
    assert r[f"{rig}_rotation_modes"] == ["QUATERNION"]
    assert r[f"{rig}_user_action_untouched"], "the user's action or NLA strips changed"
    # Replaced by the take, the user's action keeps a user: its NLA strip, else a fake user.
    users, fake = r[f"{rig}_user_action_users"]
    assert users >= 1 and fake == (rig != "rigify"), (users, fake)


def test_generated_motion_was_used(helper_result):
    assert helper_result["n_generated"] == 45


def test_nla_push_and_rotation_modes(helper_result):
    r = helper_result
    assert r["not_quaternion_listed"] == ["forearm.L"] and r["mode_after_refusal"] == "XYZ"
    assert r["mode_changed_listed"] == ["forearm.L"] and r["mode_after_switch"] == "QUATERNION"
    assert r["pose_kept_on_switch"]
    assert r["nla_old_tracks_untouched"]
    assert r["nla_new_track"] == [["nla take", [["nla take", 5.0]]]]


def test_bad_input_is_refused_without_leftovers(helper_result):
    errors = helper_result["errors"]
    assert "not an armature" in errors["mesh"]
    assert "no_such_bone" in errors["missing_bone"]
    assert "finite" in errors["nan"]
    assert "frame rate" in errors["fps"]
    assert "linked" in errors["linked"] and "override" in errors["linked"]
    assert helper_result["no_partial_actions"]
