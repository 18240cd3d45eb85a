# SPDX-License-Identifier: GPL-3.0-or-later
"""Runtime benchmark: features + synthesis for 60 s of real speech, training throughput,
and peak memory for 30 minutes of speech. Prints tables; run by hand (`make bench`).

    python bench/bench_runtime.py [--repeats 3] [--reference DIR] [--skip-memory]
                                  [--skip-training]

--reference DIR times the authors' generator beside ours (`reference_s2ag.py`; DIR is a
checkout of UttaranB127/speech2affective_gestures, which this project does not ship).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from model_runtime import audio, backend, blas_kernels  # noqa: E402
from model_runtime.align import align_words  # noqa: E402
from model_runtime.config import preset  # noqa: E402
from model_runtime.skeleton import TED_MEAN_DIR_VEC  # noqa: E402
from model_runtime.synthesis import Style, synthesize  # noqa: E402
from model_runtime.text import TimedWord, Vocab, tokenize  # noqa: E402

SPEECH = REPO.parent / "shared" / "data" / "speech"


def real_speech(seconds: float):
    """The shared public-domain clips back to back (16 kHz), with their words aligned."""
    manifest = json.loads((SPEECH / "manifest.json").read_text())
    wav, words, offset = [], [], 0.0
    while offset < seconds:
        for clip in manifest["clips"]:
            x, _ = audio.load_speech(SPEECH / clip["path"])
            timed = align_words(clip["transcript"], x)
            words += [TimedWord(w.word, w.start + offset, w.end + offset) for w in timed]
            wav.append(x)
            offset += len(x) / 16000
            if offset >= seconds:
                break
    wav = np.concatenate(wav)[:int(seconds * 16000)]
    return wav, [w for w in words if w.start < seconds]


def random_model(name: str, vocab: Vocab, variant: str = "s2ag"):
    import torch

    from model_runtime.model_torch import PoseGenerator, canonical_tensors
    torch.manual_seed(0)
    cfg = preset(name, n_words=len(vocab), n_speakers=8, variant=variant)
    return cfg, canonical_tensors(PoseGenerator(cfg).eval())


def time_synthesis(engine, wav, words, vocab, k, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        synthesize(engine, wav, words, vocab, TED_MEAN_DIR_VEC, n_samples=k, style=Style(seed=1))
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


# the speed goals: (preset, K) -> ours numpy over the authors' (paper) or seconds (compact)
RATIO_GOALS = {("paper", 1): 0.5, ("paper", 8): 0.5}
SECONDS_GOALS = {("compact", 8): 0.12}


def _runner(engine, wav, words, vocab, k):
    return lambda: synthesize(engine, wav, words, vocab, TED_MEAN_DIR_VEC, n_samples=k,
                              style=Style(seed=1))


def _cell(c, ref) -> str:
    """best / median, and the best over the authors' best where there is one."""
    if c is None:
        return "-"
    return f"{c[0]:.3f} / {c[1]:.3f}" + (f" ({c[0] / ref[0]:.2f}x)" if ref else "")


def synthesis_table(repeats: int, reference: str | None = None):
    """Ours (numpy, torch) and, with `reference`, the authors' generator on 60 s of speech;
    the runs interleaved round by round, so that every ratio compares runs made under the
    same machine load."""
    wav, words = real_speech(60.0)
    vocab = Vocab.from_words(tokenize(" ".join(w.word for w in words)))
    authors = None
    if reference:
        import reference_s2ag
        try:
            authors = reference_s2ag.load(reference, len(vocab))
        except reference_s2ag.ReferenceMissing as exc:
            print(f"\nno authors' row: {exc}")
    else:
        print("\nno authors' row: give --reference DIR (a checkout of "
              "UttaranB127/speech2affective_gestures) to time their generator beside ours")
    cases = {}
    for name in ("paper", "compact"):
        cfg, tensors = random_model(name, vocab)
        for engine_name in ("numpy", "torch"):
            engine = backend.load_engine(cfg, tensors, engine_name)
            synthesize(engine, wav[:48000], words, vocab, TED_MEAN_DIR_VEC)  # warm-up
            for k in (1, 8):
                cases.setdefault((name, k), {})[engine_name] = _runner(engine, wav, words,
                                                                       vocab, k)
        if authors and name == "paper":
            authors(wav[:48000], words, vocab, 1)                          # warm-up
            for k in (1, 8):
                cases[(name, k)]["authors"] = (lambda k=k: authors(wav, words, vocab, k))
    times: dict = {}
    for _ in range(repeats):
        for case, runs in cases.items():
            for who, run in runs.items():
                t0 = time.perf_counter()
                run()
                times.setdefault((case, who), []).append(time.perf_counter() - t0)
    print(f"\n60 s of real speech ({len(words)} words), features + synthesis, seconds, "
          f"best / median of {repeats}, interleaved; (x) = best over the authors' best")
    print(f"{'preset':8} {'K':>2} {'authors, torch':>16} {'ours, torch':>22} "
          f"{'ours, numpy':>22} {'goal':>16}  met")
    rows = []
    for name, k in cases:
        cell = {}
        for who in ("authors", "torch", "numpy"):
            t = times.get(((name, k), who))
            cell[who] = (min(t), statistics.median(t)) if t else None
        ref = cell["authors"]
        goal, met = "-", ""
        if (name, k) in RATIO_GOALS:
            goal = f"numpy <= {RATIO_GOALS[(name, k)]}x"
            if ref:
                met = "yes" if cell["numpy"][0] <= RATIO_GOALS[(name, k)] * ref[0] else "NO"
        elif (name, k) in SECONDS_GOALS:
            goal = f"numpy <= {SECONDS_GOALS[(name, k)]} s"
            met = "yes" if cell["numpy"][0] <= SECONDS_GOALS[(name, k)] else "NO"
        print(f"{name:8} {k:2d} {_cell(ref, None):>16} {_cell(cell['torch'], ref):>22} "
              f"{_cell(cell['numpy'], ref):>22} {goal:>16}  {met}")
        rows.append(((name, k), cell))
    return rows


def training_table(batch: int = 128, steps: int = 3):
    import torch

    from model_runtime.training.step import Batch, S2AGTrainer
    print(f"\nOne training step (generator + discriminator, batch {batch}, CPU, "
          f"{torch.get_num_threads()} threads)")
    print(f"{'preset':8} {'s/step':>8} {'windows/s':>10}")
    for name in ("paper", "compact"):
        cfg = preset(name, n_words=2000, n_speakers=8)
        trainer = S2AGTrainer(cfg)
        g = torch.Generator().manual_seed(0)
        pre = torch.zeros(batch, 34, 28)
        pre[:, :4, :27] = torch.randn(batch, 4, 27, generator=g) * 0.2
        pre[:, :4, 27] = 1
        b = Batch(pre, torch.randint(0, 2000, (batch, 34), generator=g),
                  torch.randn(batch, 37, 71, generator=g) * 0.05,
                  torch.randint(0, 8, (batch,), generator=g),
                  torch.randn(batch, 34, 27, generator=g) * 0.2)
        trainer.step(b)  # warm-up
        t0 = time.perf_counter()
        for _ in range(steps):
            trainer.step(b)
        dt = (time.perf_counter() - t0) / steps
        print(f"{name:8} {dt:8.2f} {batch / dt:10.1f}")


def memory_table(full: bool):
    """Peak traced allocations during synthesis, for 1 and 30 minutes (numpy engine).

    Without `full`, the paper preset's long run is 5 minutes (30 takes minutes of CPU)."""
    wav, words = real_speech(60.0)
    vocab = Vocab.from_words(tokenize(" ".join(w.word for w in words)))
    print("\nPeak memory during synthesis (numpy engine, traced allocations, MB)")
    print(f"{'preset':8} {'speech':>7} {'K':>2} {'input':>7} {'output':>7} {'peak':>7} "
          f"{'working':>8} {'seconds':>8}")
    for name, lengths in (("compact", (1, 30)), ("paper", (1, 30) if full else (1, 5))):
        cfg, tensors = random_model(name, vocab)
        engine = backend.NumpyEngine(cfg, tensors)
        for minutes in lengths:
            long_wav = np.tile(wav, minutes)
            long_words = [TimedWord(w.word, w.start + 60 * m, w.end + 60 * m)
                          for m in range(minutes) for w in words]
            k = 8
            tracemalloc.start()
            t0 = time.perf_counter()
            motion = synthesize(engine, long_wav, long_words, vocab, TED_MEAN_DIR_VEC,
                                n_samples=k)
            seconds = time.perf_counter() - t0
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            out_mb = motion.dir_vec.nbytes / 2**20
            in_mb = long_wav.nbytes / 2**20
            working = peak / 2**20 - out_mb
            print(f"{name:8} {minutes:5d} m {k:2d} {in_mb:7.1f} {out_mb:7.1f} "
                  f"{peak / 2**20:7.1f} {working:8.1f} {seconds:8.1f}")


def environment():
    info = f"python {platform.python_version()}, numpy {np.__version__}"
    try:
        import threadpoolctl
        blas = threadpoolctl.threadpool_info()
        info += ", " + ", ".join(f"{b['internal_api']} {b.get('architecture')} "
                                 f"x{b['num_threads']}" for b in blas if b["user_api"] == "blas")
    except ImportError:
        pass
    try:
        import torch
        info += f", torch {torch.__version__} ({torch.get_num_threads()} threads)"
    except ImportError:
        pass
    env = {k: v for k, v in os.environ.items() if k.startswith(("OPENBLAS", "OMP_", "MKL_"))}
    return info + (f", env {env}" if env else "") + f", {os.cpu_count()} cores"


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--reference", default=None,
                    help="a checkout of the authors' repository: their generator's row")
    ap.add_argument("--skip-training", action="store_true")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--full-memory", action="store_true",
                    help="30 minutes of speech for the paper preset too (slow)")
    ap.add_argument("--keep-blas-core", action="store_true",
                    help="leave OpenBLAS's own kernel choice (the add-on mends a fallback)")
    args = ap.parse_args()
    if not args.keep_blas_core:   # as the add-on does when it is enabled
        print(blas_kernels.use_cpu_kernels() or "OpenBLAS kernels: left as OpenBLAS chose them")
    print(environment())
    synthesis_table(args.repeats, args.reference)
    if not args.skip_training:
        training_table()
    if not args.skip_memory:
        memory_table(args.full_memory)


if __name__ == "__main__":
    main()
