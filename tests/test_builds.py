# SPDX-License-Identifier: GPL-3.0-or-later
"""The zips one tree builds (tools/build_extension.py): the platform build without the
CC BY-NC weights (and without pocketsphinx), which the Blender Extensions Platform can list,
and the full builds with them and pocketsphinx's wheels, one per platform. Both pass Blender's validator (the script validates each); the platform build installs,
says that no model is installed, keys nothing until a weights file is chosen, and then works,
in the panel and on the command line."""

import subprocess
import sys
import tomllib
import zipfile

import pytest
from addon_support import REPO, run_driver
from cli_support import HERE, install, run_cli

from model_runtime.generate import DEFAULT_WEIGHTS

sys.path.insert(0, str(REPO / "tools"))
import build_extension  # noqa: E402

SPEECH = REPO / "model_runtime" / "assets" / "speech" / "austen_0870.wav"


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    return build_extension.build(tmp_path_factory.mktemp("dist"))


def _manifest(zip_path):
    with zipfile.ZipFile(zip_path) as z:
        return tomllib.loads(z.read("blender_manifest.toml").decode()), z.namelist()


def test_the_platform_build_leaves_the_weights_out_and_names_its_licence(zips):
    platform, fulls = zips
    assert platform.name == "s2ag-0.1.0.zip"
    assert [f.name for f in fulls] == [f"s2ag-0.1.0-full-{p}.zip" for p in
                                       ("linux_x64", "macos_arm64", "macos_x64", "windows_x64")]
    manifest, names = _manifest(platform)
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "wheels" not in manifest and "platforms" not in manifest   # every platform
    assert not any(n.endswith((".safetensors", ".whl")) for n in names)
    assert "model_runtime/assets/speech/austen_0870.wav" in names    # public domain
    tags = {"linux_x64": "manylinux", "macos_arm64": "universal2", "macos_x64": "universal2",
            "windows_x64": "win_amd64"}
    for full in fulls:
        full_manifest, full_names = _manifest(full)
        platform_name = full.stem.split("-full-")[1]
        assert full_manifest["license"] == ["SPDX:GPL-3.0-or-later", "SPDX:CC-BY-NC-4.0",
                                            "SPDX:BSD-2-Clause"]
        assert platform_name.replace("_", "-") in full_manifest["platforms"]
        wheels = [n for n in full_names if n.endswith(".whl")]
        assert sorted(w.split("/")[-1].split("-")[2] for w in wheels) == ["cp311", "cp313"]
        assert all(tags[platform_name] in w for w in wheels), wheels
        assert {f"./{w}" for w in wheels} <= set(full_manifest["wheels"])
        weights = set(build_extension.WEIGHTS)
        assert weights <= set(full_names)
        assert set(names) == set(full_names) - weights - set(wheels)
        assert full.stat().st_size > 10 * platform.stat().st_size


def test_the_linux_build_installs_its_pocketsphinx_wheel(zips, tmp_path):
    linux = zips[1][0]
    profile = tmp_path / "profile"
    install(linux, profile)
    found = sorted(profile.glob("**/site-packages/pocketsphinx/__init__.py"))
    assert found, "Blender's installer did not unpack the wheel"
    site = found[0].parents[1]
    # Only the installed copy on the path (-S: not this venv's site-packages).
    code = (f"import sys; sys.path.insert(0, {str(site)!r}); import pocketsphinx; "
            "d = pocketsphinx.Decoder(samprate=16000, loglevel='FATAL'); "
            "print(pocketsphinx.__file__, d.lookup_word('dashwood'))")
    proc = subprocess.run([sys.executable, "-I", "-S", "-c", code], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(str(site)) and "D AE SH W UH D" in proc.stdout


def test_the_platform_build_asks_for_a_model_and_keys_nothing_without_one(zips, tmp_path):
    platform, _ = zips
    r, _ = run_driver(HERE / "platform_driver.py", platform, tmp_path, SPEECH, DEFAULT_WEIGHTS)
    assert r["bundled"] is False
    assert "No S2AG model installed: choose a Weights file (the full build has one)" in \
        r["panel_labels"]
    assert r["animate"] is None and "no trained weights are bundled" in r["animate_error"]
    assert r["actions_after_refusal"] == 0
    assert r["animate_with_weights"] == ["FINISHED"], r["error_with_weights"]
    assert r["actions_with_weights"] == 2


def test_the_platform_builds_command_line_asks_for_weights(zips, tmp_path):
    platform, _ = zips
    profile = tmp_path / "profile"
    installed = install(platform, profile)
    out = tmp_path / "out"
    out.mkdir()
    args = ("--audio", SPEECH, "--text", SPEECH.with_suffix(".txt"), "--out", out,
            "--outputs", "bvh", "--samples", "1", "--engine", "numpy")
    proc = run_cli(installed, profile, *args)
    assert proc.returncode == 2 and "no trained weights are bundled" in proc.stderr
    assert "--weights" in proc.stderr and list(out.iterdir()) == []
    proc = run_cli(installed, profile, *args, "--weights", DEFAULT_WEIGHTS)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / "austen_0870.bvh").is_file()
