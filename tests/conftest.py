# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared test fixtures: where the reference fixtures and data live."""

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared() -> Path:
    """../shared beside the checkout; else $S2AG_SHARED; else beside the checkout this one
    was cloned from (a throw-away clone in a temporary folder, as CI checks are run)."""
    beside = REPO.parent / "shared"
    if beside.is_dir():
        return beside
    if os.environ.get("S2AG_SHARED"):
        return Path(os.environ["S2AG_SHARED"])
    origin = subprocess.run(["git", "-C", str(REPO), "config", "--get", "remote.origin.url"],
                            capture_output=True, text=True).stdout.strip()
    if origin and Path(origin).is_dir():
        candidate = Path(origin).resolve().parent / "shared"
        if candidate.is_dir():
            return candidate
    return beside


SHARED = _shared()
REFERENCE = SHARED / "reference"
DATA = SHARED / "data"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    if not REFERENCE.is_dir():
        pytest.fail(f"reference fixtures not found at {REFERENCE}; clone the repo beside "
                    "shared/ or set S2AG_SHARED")
    return REFERENCE


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.fail(f"shared data not found at {DATA}; clone the repo beside shared/ or set "
                    "S2AG_SHARED")
    return DATA


# Test files that run Blender (the bpy module, in-process or in subprocesses): marked `bpy`,
# so `make test-fast` (`-m "not bpy and not slow"`) leaves them out. A file importing one of
# the bpy drivers' helpers is marked too.
BPY_TEST_FILES = {"test_addon_animate.py", "test_addon_rig_layouts.py", "test_addon_transcribe.py",
                  "test_blender_versions.py", "test_builds.py", "test_cli.py",
                  "test_extension.py", "test_keyframes_bpy.py"}
_BPY_HELPERS = ("addon_support", "cli_support", "blender_install_helper",
                "keyframes_bpy_helper", "build_extension")


def _runs_blender(path: Path) -> bool:
    if path.name in BPY_TEST_FILES:
        return True
    source = path.read_text(encoding="utf-8")
    return any(f"import {h}" in source or f"from {h} import" in source for h in _BPY_HELPERS)


def pytest_collection_modifyitems(config, items):
    seen: dict = {}
    for item in items:
        path = Path(str(item.fspath))
        if path not in seen:
            seen[path] = _runs_blender(path)
        if seen[path]:
            item.add_marker(pytest.mark.bpy)
