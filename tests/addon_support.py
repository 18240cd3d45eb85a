# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared by the add-on tests: build the extension zip, run a driver script in bpy.

bpy can be imported once per process and must not see the source tree, so each driver runs
as ``python -I DRIVER ZIP ARGS...`` with Blender's profile folders in a temporary directory,
exactly as tests/blender_install_helper.py does, and prints one ``RESULT:`` JSON line.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
from build_extension import run_builder  # noqa: E402


def build_zip(out_dir: Path, source: Path = REPO) -> Path:
    """Blender's own builder on the tree (the full build, with the weights)."""
    run_builder("build", "--source-dir", source, "--output-dir", out_dir)
    return sorted(out_dir.glob("*.zip"))[-1]


def profile_env(profile: Path) -> dict:
    """The environment of a bpy process whose Blender profile folders live in `profile`."""
    env = {**os.environ}
    for name in ("BLENDER_USER_RESOURCES", "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS"):
        folder = profile / name.lower()
        folder.mkdir(parents=True, exist_ok=True)
        env[name] = str(folder)
    env.pop("PYTHONPATH", None)
    env["OMP_NUM_THREADS"] = env.get("OMP_NUM_THREADS", "2")  # a shared 2-core machine
    return env


def run_driver(driver: Path, zip_path: Path, tmp_path: Path, *args, timeout=300,
               python=sys.executable) -> tuple:
    """(result dict, log) of one driver run in a fresh bpy process (`python`: another
    Blender's, see test_blender_versions.py)."""
    proc = subprocess.run([str(python), "-I", str(driver), str(zip_path), *map(str, args)],
                          capture_output=True, text=True, env=profile_env(tmp_path),
                          cwd=tmp_path, timeout=timeout, stdin=subprocess.DEVNULL)
    log = f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT:")]
    if proc.returncode != 0 or len(lines) != 1:
        raise AssertionError(f"driver failed (exit {proc.returncode})\n{log}")
    return json.loads(lines[0][len("RESULT:"):]), log
