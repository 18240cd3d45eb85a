# SPDX-License-Identifier: GPL-3.0-or-later
"""Train S2AG on a corpus built by `model_runtime.training.corpus.build` (or converted from TED).

    python -m model_runtime.training.train --corpus DIR --preset compact|paper
        --variant s2ag|no_mfcc|no_affective --out DIR [--epochs N] [--batch 128] [--seed 0]
        [--device cpu|cuda] [--resume CKPT] [--max-steps N] [--max-minutes M]

The objective and optimisers are `training.step.S2AGTrainer`'s (the reference's): 500 x
Huber + 5 x GAN + 0.1 x KLD + 0.05 x diversity, Adam (0.5, 0.999) at 5e-4 / 1e-4, on the
corpus's 34-frame windows (4 seed frames, stride 10). Writes into --out:
  train_log.csv          one row per step (losses, seconds)
  val_log.csv            the validation Huber loss after every epoch and at the end
  checkpoint.safetensors everything needed to resume: both networks, both Adam states
                         (flattened into tensors), the RNG states; metadata as JSON. No
                         pickles: it is read back with the same safe reader as the weights.
  summary.json           arguments, steps, wall time, final losses, corpus hash
  model.safetensors      the trained ModelBundle (or --final PATH)
Runs are reproducible: the batch order comes from (seed, epoch) and the torch RNG state is
checkpointed, so resuming gives the same next losses as not stopping.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import torch

from ..config import VARIANTS, preset
from .corpus.store import Corpus
from ..errors import S2AGInputError
from ..timing import STRIDE_FRAMES as SYNTHESIS_STRIDE
from ..timing import WINDOW_SAMPLES
from ..model_torch import PoseGenerator, canonical_tensors, load_tensors
from .step import Batch, LossWeights, S2AGTrainer, huber
from ..weights import ModelBundle, read_safetensors, save_bundle, write_safetensors

CHECKPOINT_FORMAT = "s2ag-train-checkpoint"
CHECKPOINT_VERSION = 1
LOSS_KEYS = ("total", "huber", "gan", "disc", "kld", "diversity", "seed_huber", "speed",
             "speed_level", "spread_level")
LICENCE = "CC BY-NC 4.0 (inherited from the Bandai-Namco-Research-Motiondataset motion)"
# args that must not change on --resume: they define the run
FIXED_ON_RESUME = ("corpus", "preset", "variant", "batch", "seed", "word_vectors",
                   "extra_vocab", "gan_warmup_steps", "seed_follow", "self_seed",
                   "speed_match", "speed_level", "spread_level", "gan_weight", "glide")


# --------------------------------------------------------------------------- data


class WindowData:
    """One split's windows as tensors, and batches of them."""

    def __init__(self, corpus: Corpus, split: str, variant: str):
        keys = ["target", "words", "speaker", "utterance", "start_frame"] + (
            ["wave_start"] if variant == "no_mfcc" else ["mfcc"])
        w = corpus.windows(split, keys)
        self.n = len(w["target"])
        self.previous = previous_windows(w["utterance"], w["start_frame"], SYNTHESIS_STRIDE)
        self.target = torch.from_numpy(w["target"].astype(np.float32))
        self.words = torch.from_numpy(w["words"].astype(np.int64))
        self.speaker = torch.from_numpy(np.maximum(w["speaker"], 0).astype(np.int64))
        self.variant = variant
        if variant == "no_mfcc":
            self.wave = corpus.wave()
            self.wave_start = w["wave_start"].astype(np.int64)
        else:
            self.mfcc = torch.from_numpy(w["mfcc"].astype(np.float32))

    def batch(self, idx: np.ndarray) -> Batch:
        target = self.target[idx]
        pre = torch.zeros(len(idx), target.shape[1], target.shape[2] + 1)
        pre[:, :4, :-1] = target[:, :4]
        pre[:, :4, -1] = 1.0
        if self.variant == "no_mfcc":
            at = self.wave_start[idx][:, None] + np.arange(WINDOW_SAMPLES)[None, :]
            audio = torch.from_numpy(self.wave[at].astype(np.float32) / 32768.0)
        else:
            audio = self.mfcc[idx]
        return Batch(pre, self.words[idx], audio, self.speaker[idx], target)


    def self_seed_rows(self, idx: np.ndarray, fraction: float, rng) -> tuple | None:
        """Which rows of batch idx to self-seed (those whose earlier window exists, each with
        probability `fraction`), and the batch of their earlier windows; None for none."""
        prev = self.previous[idx]
        rows = np.flatnonzero((prev >= 0) & (rng.random(len(idx)) < fraction))
        if fraction <= 0 or not len(rows):
            return None
        return torch.from_numpy(rows), self.batch(prev[rows])


def previous_windows(utterance: np.ndarray, start_frame: np.ndarray, gap: int) -> np.ndarray:
    """For each window, the index of the window of its utterance starting `gap` frames
    earlier, or -1 where there is none (the utterance's start, or a dropped window)."""
    key = utterance.astype(np.int64) * 1_000_000 + start_frame.astype(np.int64)
    order = np.argsort(key, kind="stable")
    want = key - gap
    at = np.clip(np.searchsorted(key[order], want), 0, len(key) - 1)
    found = key[order][at] == want
    return np.where(found, order[at], -1)


def epoch_order(seed: int, epoch: int, n: int) -> np.ndarray:
    return np.random.default_rng([seed, 1000 + epoch]).permutation(n)


# --------------------------------------------------------------------------- word vectors


def initial_vocab_and_embedding(corpus: Corpus, cfg_dim: int, mode: str, extra: int,
                                seed: int):
    """The bundle's vocabulary (corpus words, then frequent GloVe words) and GloVe rows."""
    vocab = list(corpus.vocab)
    if mode == "none" or cfg_dim != 50:
        note = "random init" + ("" if mode == "none" else
                                f" (GloVe is 50-d, this preset embeds {cfg_dim}-d)")
        return vocab, None, {"word_vectors": note}
    from .corpus import word_vectors
    try:
        glove = word_vectors.load_glove()
    except word_vectors.GloveUnavailable as exc:
        if mode == "glove":
            raise S2AGInputError(str(exc)) from None
        print(f"[train] {exc}; using random word vectors", file=sys.stderr)
        return vocab, None, {"word_vectors": "random init (GloVe package not installed)"}
    vocab += word_vectors.frequent_words(glove[0], extra, exclude=vocab)
    matrix, found = word_vectors.embedding_matrix(vocab, glove, seed=seed)
    info = {"word_vectors": word_vectors.GLOVE_LICENCE, "corpus_words": len(corpus.vocab) - 4,
            "corpus_words_in_glove": int(found - (len(vocab) - len(corpus.vocab))),
            "extra_glove_words": len(vocab) - len(corpus.vocab)}
    return vocab, matrix, info


# --------------------------------------------------------------------------- checkpoints


def _adam_tensors(prefix: str, opt: torch.optim.Optimizer, names: dict) -> dict:
    out = {}
    for p, state in opt.state.items():
        for key, value in state.items():
            out[f"{prefix}/{names[p]}/{key}"] = value.detach().cpu().numpy().reshape(
                value.shape)
    return out


def _load_adam(opt: torch.optim.Optimizer, module: torch.nn.Module, tensors: dict,
               prefix: str, device) -> None:
    by_name = dict(module.named_parameters())
    state: dict = {}
    for name, arr in tensors.items():
        if not name.startswith(prefix + "/"):
            continue
        pname, _, key = name[len(prefix) + 1:].rpartition("/")
        t = torch.from_numpy(np.array(arr, np.float32))
        state.setdefault(by_name[pname], {})[key] = t if key == "step" else t.to(device)
    opt.state.clear()
    for p, s in state.items():
        opt.state[p] = s


def save_checkpoint(path: Path, trainer: S2AGTrainer, meta: dict) -> None:
    t = {f"generator/{k}": v for k, v in canonical_tensors(trainer.gen).items()}
    t.update({f"discriminator/{k}": v for k, v in canonical_tensors(trainer.disc).items()})
    gen_names = {p: n for n, p in trainer.gen.named_parameters()}
    disc_names = {p: n for n, p in trainer.disc.named_parameters()}
    t.update(_adam_tensors("adam_g", trainer.opt_g, gen_names))
    t.update(_adam_tensors("adam_d", trainer.opt_d, disc_names))
    # RNG states are bytes; stored exactly as float32 values 0..255
    t["rng/torch_cpu"] = torch.get_rng_state().numpy().astype(np.float32)
    if torch.cuda.is_available() and trainer.device.startswith("cuda"):
        t["rng/torch_cuda"] = torch.cuda.get_rng_state().numpy().astype(np.float32)
    meta = dict(meta, format=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION,
                trainer_steps=trainer.steps)
    write_safetensors(path, t, meta, overwrite=True)


def load_checkpoint(path) -> tuple[dict, dict]:
    tensors, metadata = read_safetensors(path)
    try:
        meta = json.loads(metadata["s2ag"])
    except (KeyError, json.JSONDecodeError):
        raise S2AGInputError(f"{path}: not a training checkpoint of this trainer") from None
    if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
        raise S2AGInputError(f"{path}: unknown checkpoint format")
    return tensors, meta


def restore(trainer: S2AGTrainer, tensors: dict, meta: dict) -> None:
    part = lambda p: {k.split("/", 1)[1]: v for k, v in tensors.items()  # noqa: E731
                      if k.startswith(p + "/")}
    gen, disc = part("generator"), part("discriminator")   # counters come back int64
    load_tensors(trainer.gen, gen)
    load_tensors(trainer.disc, disc)
    _load_adam(trainer.opt_g, trainer.gen, tensors, "adam_g", trainer.device)
    _load_adam(trainer.opt_d, trainer.disc, tensors, "adam_d", trainer.device)
    torch.set_rng_state(torch.from_numpy(tensors["rng/torch_cpu"].astype(np.uint8)))
    if "rng/torch_cuda" in tensors and trainer.device.startswith("cuda"):
        torch.cuda.set_rng_state(torch.from_numpy(tensors["rng/torch_cuda"].astype(np.uint8)))
    trainer.steps = int(meta["trainer_steps"])


# --------------------------------------------------------------------------- progress


class Progress:
    """A plain-stderr progress line: a bar on a terminal, a line every few seconds in a log."""

    def __init__(self, total_steps: int, budget_s: float | None, every_s: float = 30.0):
        self.total, self.budget, self.every = total_steps, budget_s, every_s
        self.tty = sys.stderr.isatty()
        self.last = 0.0
        self.recent: list = []

    def update(self, step: int, epoch: float, elapsed: float, step_s: float,
               losses: dict) -> None:
        self.recent = (self.recent + [step_s])[-50:]
        now = time.time()
        if now - self.last < (0.5 if self.tty else self.every):
            return
        self.last = now
        per = sum(self.recent) / len(self.recent)
        left = (self.total - step) * per
        if self.budget is not None:
            left = min(left, max(self.budget - elapsed, 0.0))
        frac = min(1.0, step / max(self.total, 1))
        if self.budget is not None:
            frac = max(frac, min(1.0, elapsed / self.budget))
        bar = "#" * int(frac * 20) + "-" * (20 - int(frac * 20))
        parts = " ".join(f"{k} {losses[k]:.4g}" for k in LOSS_KEYS if k in losses)
        line = (f"[{bar}] {100 * frac:5.1f}% step {step}/{self.total} ep {epoch:.2f} "
                f"{per:.2f}s/step ETA {_hms(left)} | {parts}")
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def close(self):
        if self.tty:
            print(file=sys.stderr)


def _hms(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# --------------------------------------------------------------------------- validation


@torch.no_grad()
def validation_huber(gen: PoseGenerator, data: WindowData, device: str,
                     batch: int = 256) -> float:
    """The generator's Huber loss on data's windows past the seed (mean style, no noise)."""
    if data.n == 0:
        return float("nan")
    gen.eval()
    total = 0.0
    for a in range(0, data.n, batch):
        b = data.batch(np.arange(a, min(a + batch, data.n))).to(device)
        eps = torch.zeros(len(b.speakers), gen.cfg.z_size, device=device)
        out = gen(b.pre_seq, b.words, b.audio, b.speakers, eps=eps)[0]
        total += huber(out[:, 4:], b.target[:, 4:], 0.1).item() * len(b.speakers)
    gen.train()
    return total / data.n


# --------------------------------------------------------------------------- the run


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m model_runtime.training.train",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--preset", choices=("compact", "paper"), default="compact")
    ap.add_argument("--variant", choices=VARIANTS, default="s2ag")
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    ap.add_argument("--resume", default=None, help="a checkpoint.safetensors to continue")
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--max-minutes", type=float, default=None, help="wall-clock budget")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--word-vectors", choices=("auto", "glove", "none"), default="auto")
    ap.add_argument("--extra-vocab", type=int, default=20000,
                    help="frequent GloVe words added to the corpus vocabulary")
    ap.add_argument("--gan-warmup-steps", type=int, default=0,
                    help="steps of regression (Huber, KLD, diversity) before the adversarial "
                         "loss joins, so the discriminator cannot take over a generator that "
                         "has not yet learnt to follow the speech")
    ap.add_argument("--gan-weight", type=float, default=LossWeights.gan,
                    help="weight of the adversarial loss (the reference's 5, against 500 "
                         "for the Huber loss); more asks for motion the discriminator "
                         "takes for captured, less averaged by the regression")
    ap.add_argument("--seed-follow", type=float, default=0.0,
                    help="extra weight of the seed frames in the Huber loss (0: the "
                         "reference's equal weight); makes each window continue from the "
                         "last one's end, so 2 s joins do not pop")
    ap.add_argument("--self-seed", type=float, default=0.0,
                    help="fraction of the windows seeded, as at synthesis, with the "
                         "generator's own end of the window 2 s earlier (0: captured seeds "
                         "only, the reference)")
    ap.add_argument("--glide", type=int, default=0,
                    help="with --self-seed: frames over which a self-seeded window's target "
                         "moves from its seed onto the captured motion, the seed frames "
                         "holding the seed (0: the seed frames ramp onto it in 4 frames)")
    ap.add_argument("--speed-match", type=float, default=0.0,
                    help="weight of a term matching the wrists' speed to the captured "
                         "motion's, direction-free (0: the reference's losses); asks for "
                         "strokes where the speech has them and rest in its pauses")
    ap.add_argument("--speed-level", type=float, default=0.0,
                    help="weight of a term matching each window's mean wrist speed to the "
                         "captured window's (0: the reference's losses); asks for motion as "
                         "big as the captured motion, where --speed-match alone keeps it small")
    ap.add_argument("--spread-level", type=float, default=0.0,
                    help="weight of a term matching each window's wrist spread (distance "
                         "from the window's mean position) to the captured window's (0: the "
                         "reference's losses); asks for gestures as large as the captured ones")
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--final", default=None, help="bundle path (default OUT/model.safetensors)")
    ap.add_argument("--snapshot-steps", type=int, default=0,
                    help="also write OUT/model_stepN.safetensors every N steps (to compare "
                         "runs at equal steps)")
    ap.add_argument("--val-split", default="val")
    ap.add_argument("--select-best", action="store_true",
                    help="after training, write as --final the snapshot (or final model) with "
                         "the lowest validation Huber loss")
    ap.add_argument("--select-only", action="store_true",
                    help="no training: only --select-best over the bundles already in --out")
    ap.add_argument("--select-by", choices=("huber", "figures"), default="huber",
                    help="figures: the most gesture-figure targets met (does the motion follow "
                         "the speech, rest in pauses, stay in the gesture space; a quick set of "
                         "the shared speech, 4 styles, 4 takes), ties broken by validation "
                         "Huber; huber: the lowest validation Huber only")
    return ap.parse_args(argv)


def figure_targets_met(bundle, name: str, speeches: list, capture: dict | None = None) -> int:
    """How many gesture-figure targets a bundle meets on a quick set (`speeches`, 4 styles
    spread over the list, 4 takes; `capture`: the captured clips' reference figures, for
    the jerk and style targets)."""
    from .evaluation import gesture_figures as gf

    gen = gf.NetworkGenerator(bundle)
    styles = sorted({round(i * (len(gen.styles) - 1) / 3) for i in range(4)})
    lengths = np.asarray(bundle.skeleton.get("training_bone_lengths_m"), np.float32)
    met = gf.check_targets(gf.figures(gen, speeches, lengths, 4, styles, capture=capture))
    print(f"[select] {name}: {sum(met.values())} targets met "
          f"({', '.join(k for k, v in met.items() if v)})", file=sys.stderr)
    return sum(met.values())


def select_best(out: Path, corpus: Corpus, final: Path, split: str = "val",
                device: str = "cpu", by: str = "huber") -> dict:
    """Model selection: score every model*.safetensors of a run by its validation Huber
    loss (mean style, no noise) and, with by="figures", by the gesture-figure targets it
    meets on the shared speech (most targets first, then the lowest Huber); copy the best
    to `final`."""
    from ..weights import load_bundle

    candidates = sorted(out.glob("model*.safetensors"))
    if not candidates:
        raise S2AGInputError(f"{out}: no model*.safetensors to choose from")
    scores, met, data = {}, {}, None
    if by == "figures":
        from .evaluation import gesture_figures as gf
        speeches = gf.shared_speech(gf.DEFAULT_SPEECH)  # read and aligned once
        capture = gf.load_capture(gf.DEFAULT_MOTION,
                                  lambda m: print(f"[select] {m}", file=sys.stderr))[1]
    for path in candidates:
        bundle = load_bundle(path)
        if data is None:
            data = WindowData(corpus, split, bundle.config.variant)
        gen = load_tensors(PoseGenerator(bundle.config), bundle.generator).to(device)
        scores[path.name] = validation_huber(gen, data, device)
        print(f"[select] {path.name}: {split} huber {scores[path.name]:.5f}", file=sys.stderr)
        if by == "figures":
            met[path.name] = figure_targets_met(bundle, path.name, speeches, capture)
    rule = f"lowest {split} Huber of {len(scores)} bundles"
    rank = {name: (-met.get(name, 0), h) for name, h in scores.items()}
    if by == "figures":
        rule = f"most gesture-figure targets met, then {rule}"
        print(f"[select] targets met: {met}", file=sys.stderr)
    best = min(rank, key=rank.get)
    bundle = load_bundle(out / best)
    bundle.provenance = dict(bundle.provenance, selected_from=best, selection=rule,
                             selection_scores=scores, val_huber=scores[best])
    save_bundle(bundle, final, overwrite=True)
    (out / "selection.json").write_text(json.dumps({"best": best, "scores": scores,
                                                    "final": str(final)}, indent=1))
    return {"best": best, "scores": scores}


def _stop_on_sigterm() -> None:
    """SIGTERM (kill, a batch system's stop) ends a run as Ctrl-C does: checkpoint, bundle,
    summary. A background job started from a script ignores SIGINT, so this is its stop."""
    def stop(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, stop)


def run(args) -> dict:
    """Train as `args` say (`parse_args`), or with --select-only only choose among the
    bundles already in --out; returns the summary."""
    t0 = time.time()
    _stop_on_sigterm()
    torch.set_num_threads(max(1, args.threads))
    if args.select_only:
        return select_best(Path(args.out), Corpus(args.corpus), _final_path(args),
                           args.val_split, by=args.select_by)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise S2AGInputError("--device cuda asked for, but this torch has no CUDA device")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    tr = _set_up(args, t0)
    with TrainingLogs(tr.out, tr.resumed) as logs:
        stop_reason, recent = _train(tr, logs)
    return _finish(tr, stop_reason, recent)


@dataclass
class TrainingRun:
    """What a run's steps, checkpoints, snapshots and summary share."""

    args: argparse.Namespace
    corpus: Corpus
    trainer: S2AGTrainer
    train: WindowData
    val: WindowData
    vocab: list
    wv_info: dict
    per_epoch: int          # the last partial batch is dropped, as in the reference
    total: int              # the step to stop at
    t0: float               # when this process started
    step: int = 0
    prior_s: float = 0.0    # training seconds before a --resume
    resumed: bool = False

    @property
    def out(self) -> Path:
        return Path(self.args.out)

    def epochs(self) -> float:
        return self.step / self.per_epoch

    def seconds(self) -> float:
        """Training seconds so far, those before a --resume included."""
        return self.prior_s + time.time() - self.t0


def _set_up(args, t0: float) -> TrainingRun:
    """The corpus, vocabulary, trainer and windows of a run; a --resume's state restored."""
    corpus = Corpus(args.corpus)
    resume_tensors, resume_meta = _checked_resume(args)
    vocab, matrix, wv_info = _vocabulary(args, corpus, resume_meta)
    trainer = _new_trainer(args, corpus, vocab, matrix)
    train, val = _windows(args, corpus)
    per_epoch = train.n // args.batch
    total = per_epoch * args.epochs
    if args.max_steps is not None:
        total = min(total, args.max_steps)
    tr = TrainingRun(args, corpus, trainer, train, val, vocab, wv_info, per_epoch, total, t0)
    if resume_meta:
        restore(trainer, resume_tensors, resume_meta)
        tr.step, tr.prior_s = int(resume_meta["step"]), float(resume_meta["train_seconds"])
        tr.resumed = True
    return tr


def _checked_resume(args) -> tuple[dict | None, dict | None]:
    """--resume's checkpoint (tensors, metadata), refused where it ran with other
    FIXED_ON_RESUME arguments; (None, None) for a new run."""
    if not args.resume:
        return None, None
    tensors, meta = load_checkpoint(args.resume)
    # a checkpoint from before an option existed ran with its default
    defaults = vars(parse_args(["--corpus", "", "--out", ""]))
    for key in FIXED_ON_RESUME:
        was = meta["args"].get(key, defaults[key])
        if str(was) != str(getattr(args, key)):
            raise S2AGInputError(f"--resume: {key} was {was!r} in the checkpoint, now "
                                 f"{getattr(args, key)!r}; a resumed run keeps its setup")
    return tensors, meta


def _vocabulary(args, corpus: Corpus, resume_meta: dict | None) -> tuple:
    """(vocabulary, GloVe rows or None, word-vector notes): a resumed run keeps its own."""
    if resume_meta:
        return resume_meta["vocab"], None, resume_meta["word_vectors"]
    return initial_vocab_and_embedding(corpus, preset(args.preset).word_embed_dim,
                                       args.word_vectors, args.extra_vocab, args.seed)


def _new_trainer(args, corpus: Corpus, vocab: list, matrix) -> S2AGTrainer:
    """Both networks and their optimisers, initialised from --seed; the word embedding from
    the GloVe rows where there are some."""
    cfg = preset(args.preset, variant=args.variant, n_words=len(vocab),
                 n_speakers=len(corpus.speakers))
    torch.manual_seed(args.seed)
    trainer = S2AGTrainer(cfg, device=args.device, gan_warmup_steps=args.gan_warmup_steps,
                          glide=args.glide, weights=LossWeights(gan=args.gan_weight,
                                              seed_follow=args.seed_follow,
                                              speed_match=args.speed_match,
                                              speed_level=args.speed_level,
                                              spread_level=args.spread_level))
    if matrix is not None:
        with torch.no_grad():
            trainer.gen.text_encoder.embedding.weight.copy_(torch.from_numpy(matrix))
    return trainer


def _windows(args, corpus: Corpus) -> tuple[WindowData, WindowData]:
    """The training and validation windows; refused with less than one training batch."""
    train = WindowData(corpus, "train", args.variant)
    val = WindowData(corpus, args.val_split, args.variant)
    if train.n < args.batch:
        raise S2AGInputError(f"the corpus has {train.n} training windows, fewer than one "
                             f"batch of {args.batch}")
    return train, val


class TrainingLogs:
    """train_log.csv (a row a step) and val_log.csv (a row an epoch): new with their headers,
    or, on --resume, appended to in the loss columns the existing log has. A context
    manager, so both files are closed however the run ends."""

    def __init__(self, out: Path, resumed: bool):
        self.out, self.resumed = out, resumed
        self.keys = _log_columns(out / "train_log.csv") if resumed else LOSS_KEYS

    def __enter__(self) -> TrainingLogs:
        mode = "a" if self.resumed else "w"
        with contextlib.ExitStack() as files:   # the first is closed if the second fails
            self._train = files.enter_context(open(self.out / "train_log.csv", mode, newline=""))
            self._val = files.enter_context(open(self.out / "val_log.csv", mode, newline=""))
            self._files = files.pop_all()
        self._train_rows, self._val_rows = csv.writer(self._train), csv.writer(self._val)
        if not self.resumed:
            self._train_rows.writerow(["step", "epoch", "seconds", *self.keys])
            self._val_rows.writerow(["step", "epoch", "val_huber"])
        return self

    def __exit__(self, *exc) -> None:
        self._files.close()

    def step(self, step: int, epoch: float, seconds: float, losses: dict) -> None:
        self._train_rows.writerow([step, f"{epoch:.4f}", f"{seconds:.3f}",
                                   *(f"{losses[k]:.6g}" if k in losses else ""
                                     for k in self.keys)])

    def validation(self, step: int, epoch: float, val_huber: float) -> None:
        """A validation row; both logs flushed, so they can be read while the run goes on."""
        self._val_rows.writerow([step, f"{epoch:.4f}", f"{val_huber:.6g}"])
        self._val.flush()
        self._train.flush()


def _log_columns(path: Path) -> tuple:
    """The loss columns of an existing log, so a resumed run appends rows that fit it."""
    try:
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
    except OSError:
        return LOSS_KEYS
    return tuple(k for k in header[3:] if k in LOSS_KEYS) or LOSS_KEYS


def _train(tr: TrainingRun, logs: TrainingLogs) -> tuple[str, list]:
    """Steps until the last one, the --max-minutes budget, or Ctrl-C / SIGTERM; validation
    after each epoch, snapshots and timed checkpoints on the way. Returns why it stopped
    and the last 100 steps' losses."""
    args = tr.args
    budget = None if args.max_minutes is None else args.max_minutes * 60.0
    progress = Progress(tr.total, budget)
    last_ckpt, recent, stop_reason = time.time(), [], "steps"
    print(f"[train] {args.variant}/{args.preset} on {tr.train.n} windows ({tr.per_epoch} "
          f"steps an epoch), {tr.val.n} validation; "
          f"{sum(p.numel() for p in tr.trainer.gen.parameters())} generator parameters; "
          f"{tr.wv_info['word_vectors']}", file=sys.stderr, flush=True)
    try:
        while tr.step < tr.total:
            if budget is not None and tr.seconds() >= budget:
                stop_reason = "time budget"
                break
            losses, dt = _train_step(tr)
            recent = (recent + [losses])[-100:]
            logs.step(tr.step, tr.epochs(), dt, losses)
            progress.update(tr.step, tr.epochs(), tr.seconds(), dt, losses)
            if tr.step % tr.per_epoch == 0 or tr.step == tr.total:
                logs.validation(tr.step, tr.epochs(),
                                validation_huber(tr.trainer.gen, tr.val, tr.trainer.device))
            if args.snapshot_steps and tr.step % args.snapshot_steps == 0:
                _snapshot(tr)
            if time.time() - last_ckpt > args.ckpt_minutes * 60:
                _checkpoint(tr, tr.seconds())
                last_ckpt = time.time()
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    progress.close()
    return stop_reason, recent


def _train_step(tr: TrainingRun) -> tuple[dict, float]:
    """One step on the next batch of the (seed, epoch) order: (losses, seconds)."""
    args = tr.args
    epoch, k = divmod(tr.step, tr.per_epoch)
    idx = epoch_order(args.seed, epoch, tr.train.n)[k * args.batch:(k + 1) * args.batch]
    ts = time.time()
    prev = tr.train.self_seed_rows(idx, args.self_seed,
                                   np.random.default_rng([args.seed, 2000 + tr.step]))
    losses = tr.trainer.step(tr.train.batch(idx), prev)
    tr.step += 1
    return losses, time.time() - ts


def _finish(tr: TrainingRun, stop_reason: str, recent: list) -> dict:
    """The last checkpoint, the final validation, the bundle (and with --select-best the
    chosen one), summary.json."""
    args, wall = tr.args, tr.seconds()
    _checkpoint(tr, wall)
    final_val = validation_huber(tr.trainer.gen, tr.val, tr.trainer.device)
    bundle_path = _final_path(args)
    summary = _summary(tr, stop_reason, recent, wall, final_val, bundle_path)
    bundle = make_bundle(tr.trainer, tr.corpus, tr.vocab, summary)
    save_bundle(bundle, bundle_path, overwrite=True)
    if args.select_best:
        if bundle_path.resolve() != (tr.out / "model.safetensors").resolve():
            # the final model joins the candidates
            save_bundle(bundle, tr.out / "model.safetensors", overwrite=True)
        summary["selection"] = select_best(tr.out, tr.corpus, bundle_path, args.val_split,
                                           args.device, args.select_by)
    (tr.out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    print(f"[train] {stop_reason}: {tr.step} steps in {_hms(wall)}, val huber "
          f"{final_val:.5f}; wrote {bundle_path}", file=sys.stderr, flush=True)
    return summary


def _summary(tr: TrainingRun, stop_reason: str, recent: list, wall: float, final_val: float,
             bundle_path: Path) -> dict:
    args = tr.args
    return {
        "finished": _now(), "command": _command(),
        "stop_reason": stop_reason, "steps": tr.step, "epochs": round(tr.epochs(), 3),
        "train_seconds": round(wall, 1), "train_windows": tr.train.n,
        "val_windows": tr.val.n, "val_huber": final_val, "config": tr.trainer.cfg.to_dict(),
        "device": args.device, "threads": args.threads, "torch": torch.__version__,
        "seed": args.seed,
        "final_losses_mean_last_100": {k: float(np.mean([r[k] for r in recent if k in r]))
                                       for k in LOSS_KEYS if any(k in r for r in recent)},
        "corpus": str(Path(args.corpus).resolve()),
        "corpus_sha256": tr.corpus.manifest["corpus_sha256"], "word_vectors": tr.wv_info,
        "bundle": str(bundle_path),
    }


def _final_path(args) -> Path:
    return Path(args.final) if args.final else Path(args.out) / "model.safetensors"


def _command() -> str:
    return "python -m model_runtime.training.train " + " ".join(sys.argv[1:])


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _snapshot(tr: TrainingRun) -> None:
    args = tr.args
    info = {"command": _command(), "finished": _now(),
            "train_seconds": round(tr.seconds(), 1), "steps": tr.step,
            "epochs": round(tr.epochs(), 3), "device": args.device,
            "torch": torch.__version__, "seed": args.seed, "word_vectors": tr.wv_info,
            "val_huber": None}
    save_bundle(make_bundle(tr.trainer, tr.corpus, tr.vocab, info),
                tr.out / f"model_step{tr.step}.safetensors", overwrite=True)
    tr.trainer.gen.train()


def _checkpoint(tr: TrainingRun, seconds: float) -> None:
    meta = {"args": vars(tr.args), "vocab": tr.vocab, "word_vectors": tr.wv_info,
            "corpus_sha256": tr.corpus.manifest["corpus_sha256"], "step": tr.step,
            "train_seconds": seconds}
    save_checkpoint(tr.out / "checkpoint.safetensors", tr.trainer, meta)


def make_bundle(trainer: S2AGTrainer, corpus: Corpus, vocab: list, summary: dict):
    m = corpus.manifest
    trainer.gen.eval()
    skeleton = dict(m["skeleton"], training_bone_lengths_m=m["bone_lengths_m"],
                    training_motion="Bandai-Namco-Research-Motiondataset (TED 10-joint frame)")
    provenance = {
        "source": "trained with model_runtime.training.train", "command": summary["command"],
        "date": summary["finished"], "train_seconds": summary["train_seconds"],
        "steps": summary["steps"], "epochs": summary["epochs"], "device": summary["device"],
        "torch": summary["torch"], "seed": summary["seed"], "corpus_sha256": m["corpus_sha256"],
        "corpus_input_sha256": m["input_sha256"], "corpus_command": m["command"],
        "corpus_licence": m["licence"], "licence": LICENCE,
        "word_vectors": summary["word_vectors"], "val_huber": _finite(summary["val_huber"]),
    }
    return ModelBundle(
        config=trainer.cfg, generator=canonical_tensors(trainer.gen),
        discriminator=canonical_tensors(trainer.disc), vocab=list(vocab),
        speakers=list(corpus.speakers), mean_dir_vec=corpus.mean_dir_vec,
        mean_pose=np.asarray(m["mean_pose"], np.float32), skeleton=skeleton,
        provenance=provenance)


def _finite(v):
    return v if isinstance(v, float) and math.isfinite(v) else None


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        run(args)
    except S2AGInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
