# SPDX-License-Identifier: GPL-3.0-or-later
"""The extension package: Blender's validator, the built zip, and a real install into bpy.

Blender's own `blender_ext.py` (shipped inside the bpy wheel) validates and builds, so
these tests need no Blender binary. The install runs in a subprocess: bpy can be imported
only once per process, and its profile folders are pointed at tmp_path.
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
import build_extension  # noqa: E402
from model_runtime.generate import BUNDLED_WEIGHTS  # noqa: E402
HELPER = Path(__file__).with_name("blender_install_helper.py")

# What the zip may hold at its top level, and what it must hold.
ALLOWED_TOP = {
    "__init__.py",
    "blender_manifest.toml",
    "LICENSE",
    "README.md",
    "model_runtime",
    "s2ag_blender",
}
REQUIRED_FILES = {
    "__init__.py",
    "blender_manifest.toml",
    "LICENSE",
    "model_runtime/__init__.py",
    "s2ag_blender/__init__.py",
    "s2ag_blender/__main__.py",
    "s2ag_blender/cli.py",
    "model_runtime/bvh.py",
}


@pytest.fixture(scope="module")
def blender_ext():
    return build_extension.blender_ext_path()


@pytest.fixture(scope="module")
def valid_tags():
    return build_extension.valid_tags_path()


def _run_ext(blender_ext, *args, cwd=None):
    return subprocess.run(
        [sys.executable, str(blender_ext), *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )


@pytest.fixture(scope="module")
def built_zip(blender_ext, valid_tags, tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    proc = _run_ext(
        blender_ext, "build", "--valid-tags", valid_tags, "--source-dir", REPO, "--output-dir", out
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    zips = sorted(out.glob("*.zip"))
    assert [z.name for z in zips] == ["s2ag-0.1.0.zip"], proc.stdout
    return zips[0]


def test_manifest_passes_blenders_validator(blender_ext, valid_tags):
    proc = _run_ext(blender_ext, "validate", "--valid-tags", valid_tags, REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout


def test_built_zip_holds_the_package_and_nothing_else(built_zip, blender_ext, valid_tags):
    names = zipfile.ZipFile(built_zip).namelist()
    assert REQUIRED_FILES <= set(names), sorted(REQUIRED_FILES - set(names))
    assert any(n.startswith("model_runtime/") and n.endswith(".py") for n in names)
    top = {n.split("/", 1)[0] for n in names}
    assert top <= ALLOWED_TOP, (
        f"unexpected entries in the zip: {sorted(top - ALLOWED_TOP)}; "
        "exclude them in blender_manifest.toml [build] paths_exclude_pattern"
    )
    for n in names:
        parts = n.split("/")
        assert "__pycache__" not in parts and not n.endswith(".pyc"), n
        assert not any(p.startswith(".") for p in parts), n
        assert parts[0] not in {"tests", "bench", "docs", "out", "dist", "build"}, n
    # What animating needs ships; the torch-only training and evaluation tooling does not.
    assert "model_runtime/assets/speech/austen_0870.wav" in names
    for weights in BUNDLED_WEIGHTS.values():
        rel = weights.relative_to(REPO).as_posix()
        assert not weights.exists() or rel in names, rel
    # What ships is exactly the inference runtime: every module but the training wing.
    runtime = {p.relative_to(REPO).as_posix() for p in (REPO / "model_runtime").rglob("*.py")
               if "training" not in p.relative_to(REPO / "model_runtime").parts
               and "__pycache__" not in p.parts}
    assert {n for n in names if n.startswith("model_runtime/") and n.endswith(".py")} == runtime
    assert not any(n.startswith("model_runtime/training/") for n in names)
    # The validator also accepts the archive itself.
    proc = _run_ext(blender_ext, "validate", "--valid-tags", valid_tags, built_zip)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_zip_installs_enables_and_uninstalls_in_bpy(built_zip, tmp_path):
    profile = {
        "BLENDER_USER_RESOURCES": tmp_path / "resources",
        "BLENDER_USER_CONFIG": tmp_path / "config",
        "BLENDER_USER_SCRIPTS": tmp_path / "scripts",
    }
    for d in profile.values():
        d.mkdir()
    env = {**os.environ, **{k: str(v) for k, v in profile.items()}}
    env.pop("PYTHONPATH", None)
    # -I: the source tree is not on sys.path, so everything comes from the installed copy.
    proc = subprocess.run(
        [sys.executable, "-I", str(HELPER), str(built_zip)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    log = f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert proc.returncode == 0, log
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT:")]
    assert len(lines) == 1, log
    r = json.loads(lines[0][len("RESULT:"):])

    installed = Path(r["repo_directory"]) / "s2ag"
    assert Path(r["repo_directory"]).is_relative_to(profile["BLENDER_USER_RESOURCES"]), r
    assert r["install"] == ["FINISHED"], log
    assert r["enabled_after_install"], log
    assert Path(r["addon_file"]) == installed / "__init__.py", r
    assert Path(r["model_runtime_file"]) == installed / "model_runtime" / "__init__.py", r
    assert not r["top_level_model_runtime_imported"], "the source tree's model_runtime was imported"
    assert r["addon_id"] == "bl_ext.user_default.s2ag", r
    assert r["preferences_class"] == "S2AG_AddonPreferences", r
    assert r["engine"] in {"torch", "numpy", "unknown"}, r
    assert r["preferences_labels"][0] == f"Inference engine: {r['engine']}", r

    # Enabling moved numpy's OpenBLAS off its fallback kernels where this CPU allows better
    # (this test process never switches: it shows what OpenBLAS chose on its own).
    from model_runtime import blas_kernels
    lib = blas_kernels.loaded_openblas()
    here = lib.core() if lib else None
    wanted = blas_kernels.core_for_flags(blas_kernels.cpu_flags())
    if here == blas_kernels.FALLBACK and wanted and lib.can_reselect:
        assert r["blas_core"] == wanted, r
        assert f"S2AG: {r['blas_line']}" in proc.stdout and r["blas_line"], log
        assert r["blas_line"] in r["preferences_labels"], r
    else:
        assert r["blas_line"] == "" and r["blas_core"] == here, r

    assert r["cli_registered"], r
    assert (r["cli_help_exit"], r["cli_bad_option_exit"]) == (0, 2), r
    assert "usage: s2ag" in proc.stdout, log

    assert r["uninstall"] == ["FINISHED"], log
    assert not r["cli_registered_after_uninstall"], r
    assert not r["enabled_after_uninstall"], log
    assert not r["installed_dir_exists"], log
    assert not r["preferences_class_still_registered"], log
