# SPDX-License-Identifier: GPL-3.0-or-later
"""`make demo`: the bundled speech and its transcript -> a motion file under out/.

    python -m model_runtime.demo [--out DIR] [--samples K] [--seed N] [--engine auto|torch|numpy]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from . import backend
from .errors import S2AGInputError
from .generate import ASSETS_DIR, DEFAULT_WEIGHTS, Request, generate
from .motion_io import save_motion
from .synthesis import Style
from .text import read_transcript
from .weights import load_bundle

DEMO_SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"
DEMO_TEXT = ASSETS_DIR / "speech" / "austen_0870.txt"


def demo_bundle(text: str):
    """The bundled weights, or, until they exist, an untrained compact model (said loudly)."""
    if DEFAULT_WEIGHTS.exists():
        return load_bundle(DEFAULT_WEIGHTS), f"bundled weights {DEFAULT_WEIGHTS.name}"
    from .untrained import untrained_bundle
    return (untrained_bundle(text, seed=0),
            "UNTRAINED compact model (seed 0): no trained weights are bundled yet, so the motion "
            "shows the pipeline working, not learned gestures")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m model_runtime.demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out/)")
    ap.add_argument("--samples", type=int, default=8, help="style samples to generate (default 8)")
    ap.add_argument("--seed", type=int, default=0, help="random seed of the style noise")
    ap.add_argument("--engine", default="auto", choices=backend.ENGINES)
    args = ap.parse_args(argv)
    try:
        text = read_transcript(DEMO_TEXT)
        bundle, what = demo_bundle(text)
        engine = backend.load_engine(bundle.config, bundle.generator, args.engine)
        args.out.mkdir(parents=True, exist_ok=True)
        target = args.out / "demo_motion.npz"  # the demo's own file: replaced on each run
        t0 = time.perf_counter()
        motion = generate(bundle, Request(DEMO_SPEECH, text, n_samples=args.samples,
                                          style=Style(seed=args.seed)), engine=engine)
        seconds = time.perf_counter() - t0
        path = save_motion(target, motion, overwrite=True,
                           info={"speech": DEMO_SPEECH.name, "weights": what,
                                 "engine": engine.name, "seed": args.seed})
    except S2AGInputError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    takes = motion.trimmed()
    wrist_speed = np.linalg.norm(np.diff(takes.reshape(*takes.shape[:2], 9, 3)[:, :, 5], axis=1),
                                 axis=-1).mean() * motion.fps
    print(f"demo: speech   {DEMO_SPEECH} ({motion.audio_frames / motion.fps:.1f} s)")
    print(f"demo: model    {what}")
    print(f"demo: engine   {engine.name}, {motion.n_windows} windows, {seconds:.2f} s")
    print(f"demo: wrote    {path.resolve()}")
    print(f"demo:          {takes.shape[0]} style samples x {takes.shape[1]} frames at "
          f"{motion.fps} fps; arrays dir_vec, joints_ted, joints_blender "
          f"(mean left-forearm direction change {wrist_speed:.2f} /s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
