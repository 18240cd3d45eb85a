# SPDX-License-Identifier: GPL-3.0-or-later
"""The retarget does not depend on how a rig is parameterised (issue 26, item 1).

The installed add-on animates the mannequin and then copies of it whose armature data was
changed rigidly (turned by +-90 or 180 degrees about an axis, scaled 0.01-100, maybe mirrored,
bones maybe rolled, arms maybe raised into a T-pose) under an object transform that puts the
rig back where it was, as Blender's FBX importer leaves a Mixamo file (Y-up centimetres
under a 90-degree X turn and a 0.01 scale). With the same speech, every mapped bone points
the same way in the world after Blend In, within 2 degrees; and so does the mannequin after
a round trip through Blender's FBX exporter and importer. One bpy session
(tests/addon_rig_layout_driver.py) does it all.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from addon_support import build_zip, run_driver

from model_runtime.generate import ASSETS_DIR
from model_runtime.text import read_transcript
from model_runtime.untrained import untrained_bundle
from model_runtime.weights import save_bundle

DRIVER = Path(__file__).with_name("addon_rig_layout_driver.py")
SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"
N_LAYOUTS = 50
MAX_DEGREES = 2.0
# The issue's reproduction: obj.data.transform(Scale(100) @ Rotation(-90, X)), the object
# turned +90 degrees on X and scaled 0.01.
MIXAMO_IMPORT = {"axis": "X", "angle": -90.0, "scale": 100.0, "mirror": False, "roll": False,
                 "t_pose": False, "seed": 0}


def drawn_layouts(n=N_LAYOUTS, seed=26):
    rng = np.random.default_rng(seed)
    cases = [MIXAMO_IMPORT]
    for i in range(n - 1):
        cases.append({"axis": str(rng.choice(list("XYZ"))),
                      "angle": float(rng.choice([90.0, -90.0, 180.0])),
                      "scale": float(10 ** rng.uniform(-2, 2)),
                      "mirror": bool(rng.integers(2)), "roll": bool(rng.integers(2)),
                      "t_pose": bool(rng.integers(2)), "seed": i + 1})
    return cases


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("rig_layouts")
    weights = save_bundle(untrained_bundle(read_transcript(SPEECH.with_suffix(".txt"))),
                          base / "untrained.safetensors")
    cases = base / "cases.json"
    cases.write_text(json.dumps(drawn_layouts()))
    zip_path = build_zip(tmp_path_factory.mktemp("dist"))
    work = base / "work"
    work.mkdir()
    return run_driver(DRIVER, zip_path, work, weights, SPEECH, work, cases, timeout=600)


def test_the_drawn_layouts_cover_every_kind_of_change():
    cases = drawn_layouts()
    assert len(cases) == N_LAYOUTS and cases[0] == MIXAMO_IMPORT
    for key in ("mirror", "roll", "t_pose"):
        assert {c[key] for c in cases} == {True, False}, key
    assert {c["axis"] for c in cases} == set("XYZ")
    assert {c["angle"] for c in cases} == {90.0, -90.0, 180.0}
    scales = [c["scale"] for c in cases]
    assert min(scales) < 0.1 and max(scales) > 10


def test_every_layout_moves_like_the_conventional_rig(run):
    r, log = run
    assert r["reference_error"] is None and r["reference_frames"] >= 20, r
    worst = sorted((((c["deg"] if c["deg"] is not None else np.inf), c["error"], c["case"])
                    for c in r["layouts"]), key=lambda row: -row[0])
    print("worst layouts (degrees):", worst[:5], f"in {r['seconds']:.0f} s")
    assert len(r["layouts"]) == N_LAYOUTS
    failed = [(deg, err, case) for deg, err, case in worst if not deg < MAX_DEGREES]
    assert not failed, failed


def test_the_mixamo_import_layout_is_the_issues(run):
    r, _ = run
    first = r["layouts"][0]
    assert first["case"] == MIXAMO_IMPORT
    world = np.array(first["world"])
    np.testing.assert_allclose(world[:3, :3], 0.01 * np.array(
        [[1, 0, 0], [0, 0, -1], [0, 1, 0]]), atol=1e-6)   # +90 degrees on X, scale 0.01
    assert first["deg"] < MAX_DEGREES, first


@pytest.mark.parametrize("import_options", ["defaults", "automatic_bone_orientation"])
def test_an_fbx_round_trip_moves_like_the_original(run, import_options):
    r, _ = run
    out = r["fbx"][import_options]
    assert out["error"] is None, out
    # The importer leaves Mixamo's layout: Y-up centimetres under a 90-degree X turn, 0.01.
    assert out["rotation"] == pytest.approx([90.0, 0.0, 0.0], abs=1e-3), out
    assert out["scale"] == pytest.approx([0.01] * 3, rel=1e-4), out
    assert abs(out["data_up"][1]) > 0.9, out     # the head bone runs along the data's Y
    assert out["deg"] < MAX_DEGREES, out
