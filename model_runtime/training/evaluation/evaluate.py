# SPDX-License-Identifier: GPL-3.0-or-later
"""Evaluate models on a held-out split and print the table.

    python -m model_runtime.training.evaluation.evaluate --corpus DIR --model W.safetensors \
        [--model-no-mfcc W] [--model-no-affective W] [--fgd-net F] [--split test_actor] \
        --out DIR

Rows: the model, the mean-pose baseline, nearest-neighbour retrieval, the two ablations
(when given) and the held-out ground truth. Columns (definitions in metrics.py):
    MAJE, MAD   per window, seeded with its 4 ground-truth frames (the reference's protocol);
    FGD         those windows' features against the held-out ground truth's;
    beat cons.  whole held-out utterances generated as the add-on does
                (synthesis.synthesize), against the speech's onsets;
    style div.  K samples of one style per window (variation 1).
Writes OUT/metrics.json, OUT/metrics.md, OUT/beat_plot.png and, when it had to train one,
OUT/fgd_net.safetensors.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ...errors import S2AGInputError
from ...skeleton import TED_BONE_LENGTHS
from . import baselines, fgd, generation, metrics, report, speech_onsets
from .data import EvalData, load_split

MODEL_ROWS = (  # option attribute, row name, required variant
    ("model", "S2AG (model)", None),
    ("model_no_mfcc", "S2AG w/o MFCC encoder", "no_mfcc"),
    ("model_no_affective", "S2AG w/o affective encoder", "no_affective"),
)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m model_runtime.training.evaluation.evaluate",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--corpus", required=True, help="corpus folder (manifest.json + shards)")
    p.add_argument("--model", required=True, help="the model's .safetensors weights")
    p.add_argument("--model-no-mfcc", help="ablation weights: raw-wave encoder")
    p.add_argument("--model-no-affective", help="ablation weights: raw seed poses")
    p.add_argument("--fgd-net", help="FGD network; trained on --train-split when left out")
    p.add_argument("--split", default="test_actor", help="held-out split (default test_actor)")
    p.add_argument("--train-split", default="train",
                   help="windows for retrieval and FGD training (default train)")
    p.add_argument("--out", required=True, help="folder for the table, JSON and plot")
    p.add_argument("--engine", default="auto", choices=("auto", "torch", "numpy"))
    p.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    p.add_argument("--seed", type=int, default=0, help="style draws (same for every model)")
    p.add_argument("--k", type=int, default=5, help="style samples per window for diversity")
    p.add_argument("--diversity-windows", type=int, default=256)
    p.add_argument("--variations", default="0,0.5,1,2",
                   help="variation values for the diversity curve")
    p.add_argument("--fgd-epochs", type=int, default=30)
    p.add_argument("--plot-clip", type=int,
                   help="utterance id to plot (default: the longest held-out utterance)")
    args = p.parse_args(argv)
    if args.k < 2:
        p.error("--k must be at least 2: diversity compares pairs of samples")
    return args


# --------------------------------------------------------------------------- pieces

def _joints(dir_vec: np.ndarray) -> np.ndarray:
    return metrics.joint_positions(dir_vec, TED_BONE_LENGTHS)


def window_scores(out: np.ndarray, test: EvalData, target_joints: np.ndarray,
                  fgd_net: fgd.FGDNet, real_features: np.ndarray) -> dict:
    joints = _joints(out)
    return {"maje_mm": metrics.maje(joints, target_joints) * metrics.M_TO_MM,
            "mad_mm": metrics.mad(joints, target_joints) * metrics.M_TO_MM,
            "fgd": fgd.frechet_distance(fgd_net.features(out), real_features)}


class HeldOutClips:
    """The split's whole utterances: speech onsets (BEAT's detector) and ground truth."""

    def __init__(self, test: EvalData):
        self.ids = list(test.utterance_ids)
        self.clips = [test.utterance_clip(u) for u in self.ids]
        self.onsets = [speech_onsets.onset_times(c["wav16k"]) for c in self.clips]

    def ground_truth(self) -> list:
        return [c["dir_vec"] for c in self.clips]

    def consistency(self, motions: list, sigma: float = metrics.BEAT_SIGMA_S,
                    speech_shift: int = 0) -> float:
        """Mean over clips with onsets of BEAT's score; each clip scored over the frames that
        both its ground truth and `motions` cover. `speech_shift` k scores motion i against
        the onsets of clip i + k: a chance level of the metric."""
        scores = []
        n = len(self.clips)
        for i, motion in enumerate(motions):
            clip, onsets = self.clips[(i + speech_shift) % n], self.onsets[(i + speech_shift) % n]
            frames = min(len(motion), len(clip["dir_vec"]))
            onsets = onsets[onsets < frames / metrics.FPS]
            if len(onsets) and frames > 2:
                beats = metrics.kinematic_beats(_joints(motion[:frames]))
                scores.append(metrics.beat_consistency(onsets, beats, sigma))
        return float(np.mean(scores)) if scores else float("nan")

    def consistencies(self, motions: list) -> dict:
        """The table's score, plus for the JSON a stricter sigma (0.1 s) and the motion beats
        per second (denser beats raise the score whatever the speech)."""
        beats = sum(len(metrics.kinematic_beats(_joints(m))) for m in motions if len(m) > 2)
        seconds = sum(len(m) for m in motions) / metrics.FPS
        return {"beat_consistency": self.consistency(motions),
                "beat_consistency_sigma_0.1": self.consistency(motions, 0.1),
                "motion_beats_per_s": beats / seconds if seconds else float("nan"),
                "speech_onsets_per_s": sum(map(len, self.onsets)) / max(
                    1e-9, sum(len(c["wav16k"]) for c in self.clips) / speech_onsets.SAMPLE_RATE)}


def load_or_train_fgd(args, train: EvalData, out_dir: Path, log) -> tuple[fgd.FGDNet, str]:
    if args.fgd_net:
        return fgd.load(args.fgd_net), str(args.fgd_net)
    log(f"no --fgd-net: training one on split {args.train_split!r} "
        f"({len(train)} windows, {args.fgd_epochs} epochs, seed {args.seed})")
    corpus = train.corpus
    val = load_split(args.corpus, "val", corpus).dir_vec if "val" in corpus.splits else None
    net = fgd.train(train.dir_vec, train.mean_dir_vec, epochs=args.fgd_epochs, seed=args.seed,
                    val_dir_vec=val, log=log)
    net.info.update(corpus=str(args.corpus), split=args.train_split,
                    val_split="val" if val is not None else None,
                    corpus_sha256=corpus.manifest.get("corpus_sha256"))
    path = net.save(out_dir / "fgd_net.safetensors", overwrite=True)
    return net, str(path)


def _plot_clip(args, clips: HeldOutClips) -> int:
    if args.plot_clip is not None:
        if int(args.plot_clip) not in clips.ids:
            raise S2AGInputError(f"utterance {args.plot_clip} is not in split {args.split!r}")
        return clips.ids.index(int(args.plot_clip))
    return int(np.argmax([len(c["dir_vec"]) for c in clips.clips]))


def _plot(out_dir: Path, clips: HeldOutClips, c: int, model_motion: np.ndarray,
          name: str) -> Path:
    clip = clips.clips[c]
    frames = min(len(model_motion), len(clip["dir_vec"]))
    speed = lambda m: metrics.speed_envelope(  # noqa: E731
        _joints(m[:frames]), which=metrics.WRIST_JOINTS)
    env = speech_onsets.onset_envelope(clip["wav16k"])
    title = (f"held-out utterance {clips.ids[c]} ({clip.get('voice', '?')}, "
             f"{clip.get('style', '?')}): wrist speed and speech onset strength")
    return report.beat_plot(out_dir / "beat_plot.png", metrics.FPS, speed(clip["dir_vec"]),
                            speed(model_motion), env, speech_onsets.envelope_times(len(env)),
                            clips.onsets[c], title, name)


# --------------------------------------------------------------------------- main

def _model_row(args, attr: str, name: str, variant, ctx: dict, log) -> tuple[dict, list]:
    path = getattr(args, attr)
    model = generation.RuntimeModel(path, args.engine)
    if variant and model.variant != variant:
        raise S2AGInputError(f"--{attr.replace('_', '-')} expects a {variant!r} model; "
                             f"{path} is {model.variant!r}")
    if attr == "model" and model.variant != "s2ag":
        log(f"note: --model is a {model.variant!r} model, not the full S2AG")
    log(f"{name}: {Path(path).name} ({model.variant}, {model.engine.name} engine)")
    test, clips = ctx["test"], ctx["clips"]
    out = generation.window_outputs(model, test, args.seed)
    row = {"name": name, "weights": str(path), **ctx["score"](out)}
    speakers = np.random.default_rng(args.seed).integers(0, model.cfg.n_speakers, len(clips.ids))
    long_motion = [generation.utterance_motion(model, c, s, args.seed + i)
                   for i, (c, s) in enumerate(zip(clips.clips, speakers))]
    row.update(clips.consistencies(long_motion))
    curve = [metrics.style_diversity(_joints(generation.style_samples(
        model, test, ctx["div_index"], args.k, v, args.seed))) * metrics.M_TO_MM
        for v in ctx["variations"]]
    row["style_diversity_mm"] = curve[ctx["variations"].index(1.0)]
    ctx["curves"][name] = curve
    return row, long_motion


def evaluate(args, log=print) -> dict:
    start = time.time()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    test = load_split(args.corpus, args.split)
    train = load_split(args.corpus, args.train_split, test.corpus)
    log(f"split {args.split!r}: {len(test)} windows, {len(test.utterance_ids)} utterances; "
        f"{args.train_split!r}: {len(train)} windows")
    fgd_net, fgd_source = load_or_train_fgd(args, train, out_dir, log)
    target_joints = _joints(test.dir_vec)
    real_features = fgd_net.features(test.dir_vec)
    clips = HeldOutClips(test)
    variations = sorted({float(v) for v in args.variations.split(",") if v.strip()} | {1.0})
    ctx = {"test": test, "clips": clips, "variations": variations, "curves": {},
           "score": lambda out: window_scores(out, test, target_joints, fgd_net, real_features),
           "div_index": np.unique(np.linspace(0, len(test) - 1, min(args.diversity_windows,
                                                                   len(test))).round().astype(int))}

    model_rows, plot_motion = [], None
    for attr, name, variant in MODEL_ROWS:
        if getattr(args, attr):
            row, long_motion = _model_row(args, attr, name, variant, ctx, log)
            model_rows.append(row)
            plot_motion = long_motion if attr == "model" else plot_motion

    mean_out = baselines.mean_pose(len(test), train.mean_dir_vec, test.target.shape[1])
    mean_row = {"name": "mean pose", **ctx["score"](mean_out), **clips.consistencies(
        [mean_out[0, :1].repeat(len(c["dir_vec"]), 0) for c in clips.clips])}
    log("nearest-neighbour retrieval")
    nn = baselines.NearestNeighbour(train.mfcc, train.dir_vec)
    nn_row = {"name": "nearest neighbour", **ctx["score"](nn.predict(test.mfcc)),
              **clips.consistencies([nn.long_speech(c["wav16k"]) for c in clips.clips])}
    gt_row = {"name": "ground truth (held out)", "fgd": 0.0,
              **clips.consistencies(clips.ground_truth())}
    rows = model_rows[:1] + [mean_row, nn_row] + model_rows[1:] + [gt_row]

    plot_path = None
    if plot_motion is not None and clips.ids:
        c = _plot_clip(args, clips)
        plot_path = _plot(out_dir, clips, c, plot_motion[c], "model")
    train_sample = train.dir_vec[np.unique(np.linspace(0, len(train) - 1, min(
        len(train), 4 * len(test))).round().astype(int))]
    details = {
        "split": args.split, "train_split": args.train_split, "corpus": str(args.corpus),
        "windows": len(test), "utterances": len(clips.ids), "seed": args.seed, "k": args.k,
        "diversity_windows": len(ctx["div_index"]), "fgd_net": fgd_source,
        "fgd_train_vs_heldout": fgd.frechet_distance(fgd_net.features(train_sample),
                                                     real_features),
        # ground truth against another utterance's speech: the score's chance level
        "beat_consistency_chance": clips.consistency(clips.ground_truth(), speech_shift=1)
        if len(clips.ids) > 1 else None,
        "beat_consistency_chance_sigma_0.1": clips.consistency(
            clips.ground_truth(), 0.1, speech_shift=1) if len(clips.ids) > 1 else None,
        "diversity_vs_variation": {"variation": variations, "models": ctx["curves"]},
        "plot": None if plot_path is None else str(plot_path),
        "wall_s": round(time.time() - start, 1),
    }
    paths = report.write_reports(out_dir, rows, details, _notes(args, details))
    log("")
    log(report.text_table(rows))
    log("")
    log(f"wrote {paths['json']}, {paths['markdown']}"
        + (f", {plot_path}" if plot_path else "") + f" ({details['wall_s']} s)")
    return {"rows": rows, **details}


def _fmt(value) -> str:
    return "-" if value is None or value != value else f"{value:.3f}"


def _notes(args, d: dict) -> list[str]:
    return [
        f"Split {args.split!r}: {d['windows']} windows, {d['utterances']} utterances; the "
        f"retrieval database and the mean pose come from split {args.train_split!r}.",
        "MAJE / MAD: per window, seeded with its 4 ground-truth frames, a random style id per "
        "window (the reference's protocol); joints from the TED bone lengths (metres) x 1000.",
        f"FGD: GTC's pose autoencoder ({d['fgd_net']}) features against the held-out ground "
        f"truth; training-split motion against held-out motion: "
        f"{d['fgd_train_vs_heldout']:.4g}.",
        "Beat consistency: BEAT's score (sigma 0.3 s; minima, order 2, of the mean elbow and "
        "wrist speed) over whole held-out utterances, generated as the add-on does "
        "(synthesis.synthesize, first window seeded with ground truth). Chance level (ground "
        f"truth scored against another utterance's speech): {_fmt(d['beat_consistency_chance'])}.",
        f"Style diversity: {args.k} samples of one style per window (variation 1) on "
        f"{d['diversity_windows']} windows; mean pairwise joint distance, frames 4-33 (mm).",
    ]


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        with fgd.torch_threads(args.threads):
            evaluate(args)
    except S2AGInputError as exc:
        raise SystemExit(f"evaluation failed: {exc}") from None
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
