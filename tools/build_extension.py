# SPDX-License-Identifier: GPL-3.0-or-later
"""Build the extension's two zips from this tree with Blender's own builder (`make extension`).

    python tools/build_extension.py [--out dist]

- `s2ag-<version>.zip`, the platform build: the code (GPL-3.0-or-later) and the public-domain
  demo speech, no model. The Blender Extensions Platform requires assets to be CC0, and the
  bundled weights are CC BY-NC 4.0 (the motion they were trained on), so they stay out; the
  panel and the command line then ask for a weights file.
- `s2ag-<version>-full-<platform>.zip`, for direct installs, one per platform
  (`--split-platforms`: linux_x64, macos_arm64, macos_x64, windows_x64): the same plus the
  trained weights and pocketsphinx 5.1.1's wheels for Python 3.11 and 3.13 (its US English
  model inside: forced alignment and recognition), with every licence in its manifest. The
  wheels come from `wheels/` (`make wheels` fetches them; they are never committed).

Each is validated by the builder before it is written. Run with the bpy module's Python.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from model_runtime.bundled import MODELS  # noqa: E402  (the repository's own list)

SHIPPED = ("__init__.py", "blender_manifest.toml", "LICENSE", "README.md", "model_runtime",
           "s2ag_blender")
WEIGHTS = tuple(m.path.relative_to(REPO).as_posix() for m in MODELS)
PLATFORM_LICENCE = 'license = ["SPDX:GPL-3.0-or-later"]'
# pocketsphinx's code and its en-us acoustic model, dictionary and language model: BSD-2-Clause
# (CMU; the acoustic model Alpha Cephei). Shipped in the full builds only (see the README).
WHEELS_DIR = REPO / "wheels"
POCKETSPHINX = "pocketsphinx-5.1.1"
WHEEL_PYTHONS = ("cp311", "cp313")     # Blender 4.2-5.0, Blender 5.1+
# Blender platform -> the wheel platform tag that serves it (universal2 serves both Macs).
PLATFORMS = {"linux-x64": "manylinux2014_x86_64", "macos-arm64": "universal2",
             "macos-x64": "universal2", "windows-x64": "win_amd64"}
FULL_LICENCE_EXTRA = "SPDX:BSD-2-Clause"


def bpy_file(rel: str) -> Path:
    """A file inside the installed bpy wheel, found without importing bpy."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise RuntimeError("bpy is not installed here (run `make venv`)")
    found = sorted(Path(spec.origin).parent.glob(f"*/{rel}"))
    if not found:
        raise RuntimeError(f"{rel} is not in this bpy wheel")
    return found[-1]


def blender_ext_path() -> Path:
    """Blender's extension validator and builder."""
    return bpy_file("scripts/addons_core/bl_pkg/cli/blender_ext.py")


def valid_tags_path() -> Path:
    """Blender's list of the tags a manifest may use."""
    return bpy_file("scripts/modules/_bpy_internal/extensions/tags.py")


def run_builder(*args) -> None:
    """`blender_ext.py ARGS --valid-tags ...`; RuntimeError with its output when it fails."""
    cmd = [sys.executable, str(blender_ext_path()), *map(str, args),
           "--valid-tags", str(valid_tags_path())]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise RuntimeError(f"Blender's builder failed: {' '.join(cmd)}\n{proc.stdout}"
                           f"{proc.stderr}")


def _version() -> str:
    text = (REPO / "blender_manifest.toml").read_text(encoding="utf-8")
    return re.search(r'^version = "([^"]+)"', text, re.M).group(1)


def platform_tree(dest: Path) -> Path:
    """What ships, without the weights, and a manifest naming the code's licence only."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "training")
    for name in SHIPPED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        else:
            shutil.copy2(src, dest / name)
    for rel in WEIGHTS:
        (dest / rel).unlink(missing_ok=True)
    manifest = dest / "blender_manifest.toml"
    text, n = re.subn(r"^license = \[.*\]$", PLATFORM_LICENCE,
                      manifest.read_text(encoding="utf-8"), flags=re.M)
    if n != 1:
        raise RuntimeError("blender_manifest.toml: expected one `license = [...]` line")
    manifest.write_text(text, encoding="utf-8")
    return dest


def bundled_wheels(folder: Path = WHEELS_DIR) -> list[Path]:
    """pocketsphinx's wheels for every Python and platform the full builds serve."""
    found = sorted(folder.glob(f"{POCKETSPHINX}-*.whl"))
    missing = [f"{py} {tag}" for py in WHEEL_PYTHONS for tag in sorted(set(PLATFORMS.values()))
               if not any(f"-{py}-" in w.name and tag in w.name for w in found)]
    if missing:
        raise RuntimeError(f"{folder} lacks the {POCKETSPHINX} wheels for {', '.join(missing)}: "
                           "run `make wheels`")
    return found


def full_tree(dest: Path, wheels: list[Path]) -> Path:
    """What ships plus the wheels, its manifest naming them, their platforms and licence."""
    for name in SHIPPED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns(
                "__pycache__", "*.pyc", "training"))
        else:
            shutil.copy2(src, dest / name)
    (dest / "wheels").mkdir()
    for wheel in wheels:
        shutil.copy2(wheel, dest / "wheels" / wheel.name)
    manifest = dest / "blender_manifest.toml"
    text = manifest.read_text(encoding="utf-8")
    text, n = re.subn(r'^(license = \[.*)\]$', rf'\1, "{FULL_LICENCE_EXTRA}"]', text, flags=re.M)
    listed = ",\n".join(f'  "./wheels/{w.name}"' for w in wheels)
    platforms = ", ".join(f'"{p}"' for p in PLATFORMS)
    text, m = re.subn(r"^\[permissions\]$", f"platforms = [{platforms}]\n"
                      f"wheels = [\n{listed},\n]\n\n[permissions]", text, flags=re.M)
    if n != 1 or m != 1:
        raise RuntimeError("blender_manifest.toml: expected one `license` line and one "
                           "[permissions] table")
    manifest.write_text(text, encoding="utf-8")
    return dest


def build(out: Path, wheels_dir: Path = WHEELS_DIR) -> tuple[Path, list[Path]]:
    """(the platform build, the full builds, one per platform)."""
    out.mkdir(parents=True, exist_ok=True)
    version = _version()
    full = out / f"s2ag-{version}-full.zip"
    platform = out / f"s2ag-{version}.zip"
    for rel in WEIGHTS:
        if not (REPO / rel).is_file():
            raise RuntimeError(f"{rel} is missing: the full build needs the trained weights")
    wheels = bundled_wheels(wheels_dir)
    run_builder("validate", REPO)
    with tempfile.TemporaryDirectory(prefix="s2ag-full-") as tmp:
        tree = full_tree(Path(tmp), wheels)
        run_builder("build", "--source-dir", tree, "--output-filepath", full,
                    "--split-platforms")
    fulls = [out / f"s2ag-{version}-full-{p.replace('-', '_')}.zip" for p in PLATFORMS]
    with tempfile.TemporaryDirectory(prefix="s2ag-platform-") as tmp:
        tree = platform_tree(Path(tmp))
        run_builder("build", "--source-dir", tree, "--output-filepath", platform)
    for zip_path in (platform, *fulls):
        run_builder("validate", zip_path)
    return platform, fulls


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(REPO / "dist"), help="folder for the zips")
    args = ap.parse_args(argv)
    platform, fulls = build(Path(args.out))
    for path in (platform, *fulls):
        print(f"{path}  {path.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
