# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared by the command-line tests: install the built zip into a temporary Blender profile,
run `python -m s2ag_blender` from the installed folder, read a video back with ffmpeg."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from addon_support import profile_env, run_driver

HERE = Path(__file__).resolve().parent


def install(zip_path: Path, profile: Path, python=sys.executable) -> Path:
    """Blender's own installer into `profile`; the installed extension's folder."""
    result, _ = run_driver(HERE / "cli_install_driver.py", zip_path, profile, python=python)
    return Path(result["installed"])


def run_cli(installed: Path, profile: Path, *args, timeout=600,
            python=sys.executable) -> subprocess.CompletedProcess:
    """`python -m s2ag_blender ARGS` as a user runs it, from the installed extension."""
    return subprocess.run([str(python), "-m", "s2ag_blender", *map(str, args)],
                          cwd=installed, env=profile_env(profile), capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def start_cli(installed: Path, profile: Path, *args) -> subprocess.Popen:
    """`run_cli` without waiting: for signals sent while it works."""
    return subprocess.Popen([sys.executable, "-m", "s2ag_blender", *map(str, args)],
                            cwd=installed, env=profile_env(profile), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def probe(path: Path) -> dict:
    """Stream facts from ffprobe: {'video': {...}, 'audio': {...}, 'duration': s}."""
    out = subprocess.run(["ffprobe", "-v", "error", "-show_entries",
                          "stream=codec_type,codec_name,duration,nb_frames,width,height,"
                          "r_frame_rate:format=duration", "-of", "default=nw=0", str(path)],
                         capture_output=True, text=True, check=True).stdout
    info, current = {}, None
    for line in out.splitlines():
        if line in ("[STREAM]", "[FORMAT]"):
            current = {}
        elif line in ("[/STREAM]", "[/FORMAT]"):
            key = current.get("codec_type", "format")
            info[key] = current
        elif "=" in line:
            k, v = line.split("=", 1)
            current[k] = v
    return info


def gray_frames(path: Path, width=160, height=90) -> np.ndarray:
    """(F, height, width) uint8: every frame of the video, scaled, in grey."""
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(path), "-vf",
                          f"scale={width}:{height},format=gray", "-f", "rawvideo", "-"],
                         capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, height, width)
