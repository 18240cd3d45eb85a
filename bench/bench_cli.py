# SPDX-License-Identifier: GPL-3.0-or-later
"""Command-line benchmark: preview rendering speed, batch throughput, peak memory.

Runs `python -m s2ag_blender` from the source tree in fresh processes, on speech made of the
shared real clips (looped, with their transcripts, to any length), the bundled weights, the
numpy engine and the demo mannequin. Prints three tables:

  1. Preview rendering at 480x270 (Workbench, H.264 + AAC): frames rendered per second.
  2. A batch of ten 30 s clips: clips per minute, with and without the MP4.
  3. Peak memory (max RSS of the whole process) for 1, 10 and 30 minutes of speech.

Run by hand:  .venv/bin/python bench/bench_cli.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_addon import _runtime, _write_wav   # this folder is on sys.path as a script

REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO.parent / "shared" / "data" / "speech" / "manifest.json"
RENDER_TARGET_FPS = 60.0   # previews at 60 frames a second (the speed issue's goal)


def write_speech(path: Path, seconds: float, offset: int = 0) -> Path:
    """`seconds` of the shared clips in a loop (starting at clip `offset`), 0.4 s apart, and
    their transcripts in a .txt beside it."""
    clips = json.loads(MANIFEST.read_text())["clips"]
    gap = np.zeros(int(0.4 * 16000), np.float32)
    parts, words, total, i = [], [], 0, offset
    while total < seconds * 16000:
        clip = clips[i % len(clips)]
        w = _runtime().load_speech(MANIFEST.parent / clip["path"])[0]
        if total + len(w) > seconds * 16000:
            break
        parts += [w, gap]
        words.append(clip["transcript"])
        total += len(w) + len(gap)
        i += 1
    samples = np.concatenate(parts)
    samples = np.pad(samples, (0, max(int(seconds * 16000) - len(samples), 0)))
    _write_wav(path, samples)
    path.with_suffix(".txt").write_text(" ".join(words) + "\n", encoding="utf-8")
    return path


def run_cli(*args) -> tuple[subprocess.CompletedProcess, float, float]:
    """(process, wall seconds, peak RSS MB) of one command-line run."""
    env = {**os.environ, "OMP_NUM_THREADS": "2"}
    cmd = ["/usr/bin/time", "-f", "MAXRSS_KB %M", sys.executable, "-m", "s2ag_blender",
           *map(str, args)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    rss = int(re.findall(r"MAXRSS_KB (\d+)", proc.stderr)[-1]) / 1024
    return proc, wall, rss


def _render_fps(proc) -> list[float]:
    return [float(v) for v in re.findall(r"video rendered at ([\d.]+) frames/s", proc.stderr)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter speech, fewer clips")
    ap.add_argument("--tables", default="1,2,3", help="which tables to run (default 1,2,3)")
    args = ap.parse_args(argv)
    clip_s = 10 if args.quick else 30
    n_clips = 3 if args.quick else 10
    lengths_min = (1, 2) if args.quick else (1, 10, 30)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          "engine numpy, bundled weights, demo mannequin, 8 style samples")
    with tempfile.TemporaryDirectory(prefix="s2ag-bench-cli-") as tmp:
        tmp = Path(tmp)
        clip = write_speech(tmp / "clip.wav", clip_s)
        tables = {int(t) for t in args.tables.split(",")}
        if 1 in tables:
            render_table(tmp, clip, clip_s)
        if 2 in tables:
            batch_table(tmp, clip_s, n_clips)
        if 3 in tables:
            memory_table(tmp, lengths_min)
    return 0


def render_table(tmp: Path, clip: Path, clip_s: int) -> None:
    print(f"\n1. Preview rendering, {clip_s} s of speech at 30 fps "
          f"({clip_s * 30} frames), Workbench, H.264 + AAC")
    print("| video | resolution | frames/s rendered | target |")
    print("|---|---|---|---|")
    for label, extra in (("1 take", []), ("3 takes side by side", ["--side-by-side", "3"])):
        out = tmp / f"render-{len(extra)}"
        out.mkdir()
        proc, _, _ = run_cli("--audio", clip, "--text", clip.with_suffix(".txt"), "--out",
                             out, "--outputs", "mp4", "--fps", "30", "--engine", "numpy",
                             *extra)
        fps = _render_fps(proc)[0]
        verdict = "met" if fps >= RENDER_TARGET_FPS else "MISSED"
        print(f"| {label} | 480x270 | {fps:.1f} | >= {RENDER_TARGET_FPS:.0f}: {verdict} |")


def batch_table(tmp: Path, clip_s: int, n_clips: int) -> None:
    folder = tmp / "batch"
    folder.mkdir()
    for i in range(n_clips):
        write_speech(folder / f"line{i:02d}.wav", clip_s, offset=i)
    print(f"\n2. Batch: {n_clips} clips of {clip_s} s, one process, 30 fps")
    print("| outputs | wall s | clips per minute |")
    print("|---|---|---|")
    for outputs in ("blend,bvh", "blend,bvh,rig_bvh,mp4"):
        out = tmp / f"out-{outputs.count(',')}"
        out.mkdir()
        _, wall, _ = run_cli("--input-folder", folder, "--out", out, "--outputs", outputs,
                             "--fps", "30", "--engine", "numpy")
        print(f"| {outputs} | {wall:.1f} | {n_clips / wall * 60:.1f} |")


def memory_table(tmp: Path, lengths_min) -> None:
    print("\n3. Peak memory (max RSS of the process), outputs .blend + BVH, 30 fps")
    print("| speech | takes | wall s | peak RSS MB | keys written | .blend MB |")
    print("|---|---|---|---|---|---|")
    runs = [(m, 8) for m in lengths_min] + [(lengths_min[-1], 1)]
    for minutes, takes in runs:
        speech = tmp / f"long{minutes}.wav"
        if not speech.exists():
            write_speech(speech, minutes * 60)
        out = tmp / f"mem{minutes}-{takes}"
        out.mkdir()
        _, wall, rss = run_cli("--audio", speech, "--text", speech.with_suffix(".txt"),
                               "--out", out, "--outputs", "blend,bvh", "--fps", "30",
                               "--samples", str(takes), "--engine", "numpy")
        keys = takes * (minutes * 60 * 30) * 10 * 4
        size = (out / f"{speech.stem}.blend").stat().st_size / 1e6
        print(f"| {minutes} min | {takes} | {wall:.1f} | {rss:.0f} | {keys / 1e6:.1f} M "
              f"| {size:.0f} |")
        for p in out.iterdir():
            p.unlink()


if __name__ == "__main__":
    sys.exit(main())
