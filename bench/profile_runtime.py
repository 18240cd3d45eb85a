# SPDX-License-Identifier: GPL-3.0-or-later
"""Where the numpy engine's time goes: 60 s of real speech, one preset and sample count, each
stage timed inclusively (the GRU's input projections apart from its recurrence), and the
recurrence's floor: its numpy calls per step times what one such call costs here when it
does nothing but be called. Run by hand:

    python bench/profile_runtime.py [--preset compact] [--samples 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_runtime import environment, random_model, real_speech  # noqa: E402
from model_runtime import backend, engine_numpy, mfcc, synthesis  # noqa: E402
from model_runtime.skeleton import TED_MEAN_DIR_VEC  # noqa: E402
from model_runtime.text import Vocab, tokenize  # noqa: E402

# (label, owner, attribute): timed inclusively; nested stages are subtracted from their owner
STAGES = (
    ("MFCC front end", mfcc, "window_features"),
    ("text encoder (TCN)", engine_numpy.TextEncoder, "__call__"),
    ("MFCC encoder", engine_numpy.MFCCEncoder, "__call__"),
    ("affective encoder (ST-GCN)", engine_numpy.AffectiveEncoder, "__call__"),
    ("GRU recurrence", engine_numpy.GRU, "_run"),
    ("GRU input projections", engine_numpy.GRU, "__call__"),
)
CALLS_PER_STEP = 10   # GRU._run's loop: 1 product (3 where split per gate) + 9 elementwise


class StageClock:
    """Wraps each stage's method with an inclusive timer while in use, and restores them.
    The times are inclusive: the GRU's call contains its recurrence (`main` subtracts it)."""

    def __init__(self):
        self.seconds = defaultdict(float)
        self.saved = []

    def wrap(self, label, owner, attr):
        original = getattr(owner, attr)
        clock = self

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                clock.seconds[label] += time.perf_counter() - t0

        self.saved.append((owner, attr, original))
        setattr(owner, attr, timed)

    def __enter__(self):
        for stage in STAGES:
            self.wrap(*stage)
        return self

    def __exit__(self, *exc):
        for owner, attr, original in reversed(self.saved):
            setattr(owner, attr, original)


def call_floor_us(batch: int, hidden: int, rounds: int = 20000) -> float:
    """One in-place elementwise call on a recurrence-sized array: the per-call cost that no
    rearrangement of the arithmetic removes."""
    a = np.ones((2, batch, hidden), np.float32)
    t0 = time.perf_counter()
    for _ in range(rounds):
        a += 0.0
    return (time.perf_counter() - t0) / rounds * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", choices=("compact", "paper"), default="compact")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    wav, words = real_speech(60.0)
    vocab = Vocab.from_words(tokenize(" ".join(w.word for w in words)))
    cfg, tensors = random_model(args.preset, vocab)
    engine = backend.NumpyEngine(cfg, tensors)

    def run():
        synthesis.synthesize(engine, wav, words, vocab, TED_MEAN_DIR_VEC,
                             n_samples=args.samples, style=synthesis.Style(seed=1))

    run()                                                     # warm-up, and the step choice
    totals, per_stage = [], defaultdict(list)
    for _ in range(args.repeats):
        with StageClock() as clock:
            t0 = time.perf_counter()
            run()
            totals.append(time.perf_counter() - t0)
        clock.seconds["GRU input projections"] -= clock.seconds["GRU recurrence"]
        for label, s in clock.seconds.items():
            per_stage[label].append(s)
    total = statistics.median(totals)
    n_windows = len(synthesis.plan_windows(len(wav)))
    steps = n_windows * cfg.n_poses * cfg.gru_layers   # both directions advance together
    print(f"\n{environment()}")
    print(f"numpy engine, {args.preset} preset, {args.samples} samples, 60 s of speech "
          f"({n_windows} windows), median of {args.repeats}: {total:.3f} s")
    print(f"{'stage':28} {'seconds':>8} {'share':>6}")
    accounted = 0.0
    for label, *_ in STAGES:
        s = statistics.median(per_stage[label])
        accounted += s
        print(f"{label:28} {s:8.3f} {s / total:6.0%}")
    rest = total - accounted
    print(f"{'rest (windows, blend, noise)':28} {rest:8.3f} {rest / total:6.0%}")
    floor = call_floor_us(args.samples, cfg.gru_hidden)
    rec = statistics.median(per_stage["GRU recurrence"])
    print(f"\nGRU recurrence: {steps} sequential steps, {rec / steps * 1e6:.1f} us a step; "
          f"one empty in-place numpy call on (2, {args.samples}, {cfg.gru_hidden}) costs "
          f"{floor:.1f} us here, so {CALLS_PER_STEP} calls a step cannot take under "
          f"{CALLS_PER_STEP * floor:.1f} us: {steps * CALLS_PER_STEP * floor * 1e-3:.0f} ms "
          f"for the recurrence alone")


if __name__ == "__main__":
    main()
