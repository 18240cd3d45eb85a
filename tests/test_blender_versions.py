# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension on the Blender releases animators run: 4.2 LTS, 4.5 LTS and 5.2 LTS (5.0 runs
every other bpy test). Each is the bpy module in its own environment, made by `make blenders`
(.venv-bpy42, .venv-bpy45, .venv-bpy52); the fixtures are files (the built zip, the bundled
weights, the shared speech), so those environments need no torch.

Per version: the zip installs and enables with Blender's own installer; the add-on detects the
mannequin's bones, animates it from the speech (a sound strip; on the 4.2 wheel, built without
Blender's audio library, the audio file), keys quaternions on the mapped bones that point where
the generated motion points, switches takes with the style slider, and one undo removes the
batch; the command line writes a BVH and an MP4 (with sound where Blender has audio).
"""

import os
import shutil
from pathlib import Path

import pytest
from addon_support import REPO, build_zip, run_driver
from cli_support import HERE, install, probe, run_cli

from model_runtime import bvh

VERSIONS = {"4.2": ".venv-bpy42", "4.5": ".venv-bpy45", "5.2": ".venv-bpy52"}
SPEECH = REPO / "model_runtime" / "assets" / "speech" / "austen_0870.wav"
SLOTS = ["chest", "clavicle.L", "clavicle.R", "forearm.L", "forearm.R", "head", "neck",
         "upper_arm.L", "upper_arm.R"]


def blender_python(version: str) -> Path:
    python = REPO / VERSIONS[version] / "bin" / "python"
    if not python.exists():
        # `make test` builds them and sets S2AG_REQUIRE_BLENDERS, so CI cannot skip these
        if os.environ.get("S2AG_REQUIRE_BLENDERS"):
            pytest.fail(f"{python} is missing: run `make blenders`")
        pytest.skip(f"Blender {version} is not set up here: run `make blenders`")
    return python


@pytest.fixture(scope="module")
def zip_path(tmp_path_factory):
    return build_zip(tmp_path_factory.mktemp("dist"))


@pytest.mark.parametrize("version", VERSIONS)
def test_the_add_on_animates_a_rig_from_speech(version, zip_path, tmp_path):
    python = blender_python(version)
    r, log = run_driver(HERE / "version_driver.py", zip_path, tmp_path, SPEECH, python=python)
    assert r["blender"][:2] == [int(v) for v in version.split(".")]
    assert r["panel_registered"] and r["add_mannequin"] == ["FINISHED"]
    assert r["sound_strip"] == (version != "4.2")   # the 4.2 wheel has no Audaspace
    assert r["detect"] == ["FINISHED"] and r["mapped"]
    assert r["animate"] == ["FINISHED"], r["animate_error"]
    assert len(r["takes"]) == 3 and r["takes"][0].endswith("take 0")
    # From the strip's frame to the first frame at or past the speech's last model frame
    # (take_keys.key_count: 7.1 s are 107 frames at 15 fps, the last at 169.6 frames at 24 fps).
    assert r["frame_range"] == [10.0, 180.0]
    assert r["keyed_bones"] == SLOTS
    assert r["channels"] == [["rotation_quaternion", i] for i in range(4)]
    assert r["assigned"] == r["takes"][0] and r["assigned_after_slider"] == r["takes"][2]
    assert r["direction_error_deg"] < 2.0 and r["direction_frames"] >= 5
    assert r["undo"] == ["FINISHED"] and r["actions_after_undo"]
    assert r["assigned_after_undo"] is None


@pytest.mark.parametrize("version", VERSIONS)
def test_the_command_line_writes_a_bvh_and_an_mp4(version, zip_path, tmp_path):
    python = blender_python(version)
    profile = tmp_path / "profile"
    installed = install(zip_path, profile, python=python)
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", SPEECH, "--text", SPEECH.with_suffix(".txt"),
                   "--out", out, "--outputs", "bvh,mp4", "--samples", "2", "--engine", "numpy",
                   python=python)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    motion = bvh.read_bvh(out / "austen_0870.bvh")
    assert motion.frame_time == pytest.approx(1 / 15, abs=1e-6) and len(motion.frames) > 100
    info = probe(out / "austen_0870.mp4")
    assert info["video"]["codec_name"] == "h264"
    if version == "4.2":
        assert "audio" not in info and "built without its audio library" in proc.stderr
    else:
        assert info["audio"]["codec_name"] == "aac"
    assert float(info["format"]["duration"]) == pytest.approx(7.1, abs=0.3)   # the speech
    shutil.rmtree(profile)   # each Blender profile holds a copy of the extension
