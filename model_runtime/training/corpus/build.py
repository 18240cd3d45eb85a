# SPDX-License-Identifier: GPL-3.0-or-later
"""Build the co-speech training corpus from ../shared/data.

    python -m model_runtime.training.corpus.build --out DIR [--minutes N] [--seed S] [--data DIR]
                                         [--bvh-dir DIR] [--workers N]

Method (the model card repeats it):
- Speech. Real: the LJSpeech clips (train, as 9 tempo/pitch variants each made with sox) and
  the LibriVox clips (a held-out real speaker). Synthetic: espeak-ng speaking this project's
  own sentences and the real transcripts, 8 accents x 27 voice variants, rate 110-230 wpm,
  base pitch 20-90, pitch range 5-100, amplitude 50-180, drawn around an arousal level that
  fits the sentence (excited, calm, sad, ...). Word timings come from espeak's own word
  events (`tts`), the LibriVox forced alignments, or the energy aligner for LJSpeech.
  Some pauses between words are lengthened by 0.6-2.2 s of silence (`pauses`), so that
  the corpus holds the long pauses of conversation. Half of the train / val utterances then
  get a microphone's noise floor (`recording`: white, pink or brown noise 15-45 dB under the
  speech), so that silence in a real recording reads as silence; the motion is composed
  from the clean speech.
- Motion. The Bandai Namco clips in the TED 10-joint frame, without walking and bows, plus
  any extra BVH files (`--bvh-dir`), placed on each utterance's timeline by `compose`: one
  captured gesture unit per phrase (preparation before its first word, retraction after its
  last), strokes time-warped onto the stressed syllables, holds in short pauses, rest in
  long ones, the arms brought into the gesture space (`gesture_space`), gesture size from
  the style's energy, the speech's arousal and loudness.
- Styles. The speaker ids are the (actor, style) labels of the training motion.
- Splits, by motion actor and by voice: train / val (random 4 % of the training cell) use
  training actors and voices; val_voice has held-out voices (espeak variants f4, m6, grandma,
  paul, the whole en-029 accent, and the real LibriVox speaker) on training actors;
  test_actor has training voices on the held-out actor d2-hdrB (feminine, youthful);
  test_both has both held out.
- Windows: 34 frames, stride 10, kept when the spine leans less than the reference's
  limits (30 degrees max, 20 mean). Windows without words are kept (the reference drops
  them): they teach the pauses.

Bad inputs (a corrupt wav, a transcript that cannot be the audio's, a BVH lacking a joint)
are reported with the file and the reason, skipped, and listed in the manifest.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import multiprocessing
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ... import mfcc
from ...errors import S2AGInputError
from ...skeleton import convention, spine_lean_ok
from ...text import Vocab, tokenize, words_to_frames
from ...timing import FPS, N_POSES, WINDOW_SAMPLES
from ...timing import SAMPLE_RATE as SR
from . import bandai, compose, pauses, prosody, recording, speech_sources, store, texts, tts

DEFAULT_DATA = Path(__file__).resolve().parents[4] / "shared" / "data"   # beside the repo
DEFAULT_MINUTES = 600.0  # planned; espeak runs faster than planned: 420 gave 309 min
SPLITS = ("train", "val", "val_voice", "test_actor", "test_both")
TRAINING_SPLITS = ("train", "val")
# split -> (held-out voices?, held-out actor?)
CELLS = {"train": (False, False), "val": (False, False), "val_voice": (True, False),
         "test_actor": (False, True), "test_both": (True, True)}
CELL_SHARE = {"train": 0.72, "val": 0.03, "val_voice": 0.08, "test_actor": 0.12,
              "test_both": 0.05}
HELDOUT_ACTORS = ("d2-hdrB",)
HELDOUT_VARIANTS = ("f4", "m6", "grandma", "paul")
HELDOUT_ACCENTS = ("en-029",)
HELDOUT_REAL_SPEAKERS = ("librivox",)
STRIDE = 10   # frames between training windows (the reference's)
LICENCE = ("CC BY-NC 4.0: the motion is Bandai-Namco-Research-Motiondataset (c) 2022 Bandai "
           "Namco Research Inc., non-commercial; speech: public-domain LibriVox/LJSpeech "
           "recordings and espeak-ng output of public-domain (CC0) text")


def log(msg: str) -> None:
    print(f"[corpus] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- planning


def voice_is_heldout(accent: str, variant: str) -> bool:
    return variant in HELDOUT_VARIANTS or accent in HELDOUT_ACCENTS


def voice_pool(heldout: bool) -> list[tuple[str, str]]:
    return [(a, v) for a in tts.ACCENTS for v in tts.VARIANTS
            if voice_is_heldout(a, v) == heldout]


def _sentences(real_texts: list[str]) -> dict:
    kinds = dict(texts.ALL_STYLES)
    if real_texts:
        kinds["read"] = tuple(real_texts)
    return kinds


def plan_tts(minutes: float, seed: int, real_texts: list[str]) -> list[dict]:
    """TTS jobs per split until each split's share of `minutes` (estimated) is reached."""
    kinds = _sentences(real_texts)
    arousal_of = dict(texts.STYLE_AROUSAL, read=0.4)
    names = sorted(kinds)
    jobs = []
    for split in SPLITS:
        rng = np.random.default_rng([seed, SPLITS.index(split)])
        voices = voice_pool(CELLS[split][0])
        budget, used = CELL_SHARE[split] * minutes * 60, 0.0
        while used < budget:
            kind = names[rng.integers(len(names))]
            n = int(rng.integers(3, 6)) if kind != "read" else int(rng.integers(1, 3))
            pick = [kinds[kind][i] for i in rng.choice(len(kinds[kind]), n)]
            a = float(np.clip(arousal_of[kind] + rng.normal(0, 0.2), 0, 1))
            accent, variant = voices[rng.integers(len(voices))]
            voice = tts.Voice(
                accent, variant,
                rate=int(np.clip(125 + 90 * a + rng.normal(0, 15), 110, 230)),
                pitch=int(np.clip(rng.uniform(20, 80) + 10 * a, 0, 99)),
                range=int(np.clip(20 + 70 * a + rng.normal(0, 12), 5, 100)),
                volume=int(np.clip(70 + 90 * a + rng.normal(0, 12), 50, 180)))
            text = " ".join(pick)
            n_words = len(tokenize(text))
            used += n_words * 60.0 / voice.rate * 1.1 + 0.3 * n
            jobs.append({"kind": "tts", "split": split, "text": text, "voice": voice,
                         "sentence_kind": kind})
    return jobs


def plan_real(clips: list, minutes: float) -> list[dict]:
    """Real clips: training speakers as tempo/pitch variants; held-out speakers twice."""
    variants = [(t, s) for t in (0.9, 1.0, 1.1) for s in (-2.0, 0.0, 2.0)]
    if minutes < 60:  # tiny corpora (tests): one plain copy each
        variants = [(1.0, 0.0)]
    jobs = []
    for clip in clips:
        if clip.speaker in HELDOUT_REAL_SPEAKERS:
            for split in ("val_voice", "test_both"):
                jobs.append({"kind": "real", "split": split, "clip": clip, "tempo": 1.0,
                             "semitones": 0.0})
        else:
            for tempo, semis in variants:
                jobs.append({"kind": "real", "split": "train", "clip": clip, "tempo": tempo,
                             "semitones": semis})
    return jobs


# --------------------------------------------------------------------------- phase 1: speech


def analyse(job: dict) -> dict:
    """Speech of one job with its prosody (runs in a worker)."""
    try:
        if job["kind"] == "tts":
            u = tts.synthesize(job["text"], job["voice"])
            wav, words, text, timing = u.wav16k, u.words, u.text, u.timing
            voice, source = job["voice"].name, f"espeak-ng {job['voice']}"
        else:
            c = speech_sources.tempo_variant(job["clip"], job["tempo"], job["semitones"])
            wav, words, text, timing = c.wav16k, c.words, c.text, c.timing
            voice = f"real:{c.speaker}"
            source = f"{c.path.name} tempo {job['tempo']:g} pitch {job['semitones']:+g}"
        wav, words = pauses.lengthen_pauses(wav, words, np.random.default_rng(job["seed"]))
        if prosody.n_frames(len(wav)) < N_POSES + 1:
            raise S2AGInputError(f"{source}: shorter than one 34-frame window")
        pro = prosody.speech_prosody(wav, words)
        if job["split"] in TRAINING_SPLITS:   # the held-out splits stay as spoken
            wav, floor = recording.as_recorded(wav, np.random.default_rng([*job["seed"], 3]))
            source = f"{source}, {floor}"
    except S2AGInputError as exc:
        where = job["clip"].path.name if job["kind"] == "real" else f"tts {job['text'][:40]!r}"
        return {"error": str(exc), "source": where}
    pcm = np.clip(np.round(wav * 32767.0), -32768, 32767).astype(np.int16)
    return {"split": job["split"], "wav": pcm, "words": [(w.word, w.start, w.end)
                                                         for w in words],
            "text": text, "timing": timing, "voice": voice, "source": source,
            "prosody": pro, "sentence_kind": job.get("sentence_kind", "real")}


# --------------------------------------------------------------------------- phase 3: windows

_VOCAB: Vocab | None = None
_MEAN: np.ndarray | None = None


def _init_worker(vocab_list, mean):
    global _VOCAB, _MEAN
    _VOCAB, _MEAN = Vocab.from_list(vocab_list), np.asarray(mean, np.float32)


def windows_of(item: dict) -> dict:
    """The training windows of one paired utterance (runs in a worker)."""
    wav = item["wav"].astype(np.float32) / 32768.0
    dir_vec, positions = item["dir_vec"], item["positions"]
    n = len(dir_vec)
    starts = [s for s in range(0, n - N_POSES + 1, STRIDE)]
    keep, word_rows = [], []
    for s in starts:  # windows without words are kept: they teach the pauses
        if spine_lean_ok(positions[s:s + N_POSES]):
            keep.append(s)
            word_rows.append(words_to_frames(item["words"], s / FPS, (s + N_POSES) / FPS,
                                             _VOCAB, N_POSES))
    if not keep:
        return {"n": 0}
    wave_starts = np.array([min(round(s * SR / FPS), len(wav)) for s in keep])
    target = np.stack([dir_vec[s:s + N_POSES] for s in keep]) - _MEAN
    return {"n": len(keep), "target": target.astype(np.float32),
            "words": np.stack(word_rows).astype(np.int32),
            "mfcc": mfcc.window_features(wav, wave_starts, WINDOW_SAMPLES),
            "wave_start": wave_starts, "start_frame": np.array(keep)}


# --------------------------------------------------------------------------- the build


class Report:
    def __init__(self):
        self.skipped: list = []

    def skip(self, source, reason: str) -> None:
        self.skipped.append({"file": str(source), "reason": reason})
        log(f"skipped {source}: {reason}")


def load_motion(data: Path, bvh_dir, report: Report) -> list:
    clips = bandai.load_npz_clips(data / "motion" / "bandai_upper10_15fps.npz")
    if bvh_dir:
        for path in sorted(Path(bvh_dir).glob("*.bvh")):
            try:
                clips.append(bandai.load_bvh_clip(path))
            except S2AGInputError as exc:
                report.skip(path, str(exc).replace(f"{path}: ", ""))
    return clips


def load_real_speech(speech_dir: Path, report: Report) -> list:
    clips = []
    for path in speech_sources.find_clips(speech_dir):
        try:
            clips.append(speech_sources.load_clip(path))
        except S2AGInputError as exc:
            report.skip(path, str(exc).replace(f"{path}: ", ""))
    return clips


def input_hash(data: Path, bvh_dir, minutes: float, seed: int) -> str:
    h = hashlib.sha256(json.dumps({"minutes": minutes, "seed": seed}).encode())
    files = sorted((data / "motion").glob("*.npz")) + sorted((data / "speech").rglob("*"))
    if bvh_dir:
        files += sorted(Path(bvh_dir).glob("*.bvh"))
    files += sorted(Path(__file__).parent.glob("*.py"))  # the method is part of the data
    for f in files:
        if f.is_file():
            h.update(f.name.encode())
            h.update(store.sha256(f).encode())
    return h.hexdigest()


def _pool(workers: int, **kw):
    ctx = multiprocessing.get_context("fork")
    return ctx.Pool(workers, **kw)


def build(out, minutes: float = DEFAULT_MINUTES, seed: int = 0, data=DEFAULT_DATA,
          bvh_dir=None, workers: int = 2, shard_windows: int = 4096,
          command: str = "") -> dict:
    t_start = time.time()
    out, data = Path(out), Path(data)
    out.mkdir(parents=True, exist_ok=True)
    report = Report()
    clips = load_motion(data, bvh_dir, report)
    train_clips = [c for c in clips if c.actor not in HELDOUT_ACTORS]
    test_clips = [c for c in clips if c.actor in HELDOUT_ACTORS]
    if not train_clips or not test_clips:
        raise S2AGInputError("the motion has no clips for the training or held-out actors")
    pools = {False: compose.UnitPool.of(train_clips), True: compose.UnitPool.of(test_clips)}
    speech_dir = data / "speech"
    real = load_real_speech(speech_dir, report) if speech_dir.is_dir() else []
    jobs = plan_real(real, minutes) + plan_tts(minutes, seed, texts.real_transcripts(speech_dir))
    for i, job in enumerate(jobs):
        job["seed"] = [seed, 11, i]
    log(f"{len(clips)} motion clips, {len(real)} real speech clips, {len(jobs)} utterances "
        f"to make ({minutes:g} min planned)")

    with _pool(workers) as pool:
        results = []
        for i, r in enumerate(pool.imap(analyse, jobs, chunksize=4)):
            results.append(r)
            if (i + 1) % 200 == 0:
                log(f"speech {i + 1}/{len(jobs)}")
    utts = []
    for r in results:
        if "error" in r:
            report.skip(r["source"], r["error"])
        else:
            utts.append(r)
    if not utts:
        raise S2AGInputError("no usable speech: every utterance was skipped")

    # phase 2: arousal over all utterances, then the motion (fast, in this process)
    arousal = prosody.arousal_scores(np.stack([u["prosody"].arousal_features for u in utts]))
    for uid, (u, a) in enumerate(zip(utts, arousal)):
        held_actor = CELLS[u["split"]][1]
        rng = np.random.default_rng([seed, 7, uid])
        p = compose.compose(u["prosody"], float(a), pools[held_actor], rng)
        u.update(uid=uid, arousal=float(a), style=p.style, dir_vec=p.dir_vec,
                 positions=p.positions, source_clips=p.source_clips,
                 peaks_on_strokes=p.peaks_on_strokes, rest_share=p.rest_share)
    train_utts = [u for u in utts if u["split"] == "train"]
    mean_dir_vec = np.concatenate([u["dir_vec"] for u in train_utts]).mean(0)
    mean_pose = np.concatenate([u["positions"] for u in train_utts]).mean(0).reshape(-1)
    vocab = Vocab.from_words(w for u in train_utts for w, _, _ in u["words"])
    speakers = sorted(pools[False].by_style)
    styles = speakers + sorted(pools[True].by_style)
    voices = sorted({u["voice"] for u in utts})

    # phase 3: windows and MFCC (workers), shards (here)
    shards, records = [], []
    writer = _ShardWriter(out, shard_windows, shards)
    with _pool(workers, initializer=_init_worker,
               initargs=(vocab.to_list(), mean_dir_vec)) as pool:
        slim = ({"wav": u["wav"], "words": u["words"], "dir_vec": u["dir_vec"],
                 "positions": u["positions"]} for u in utts)
        for u, w in zip(utts, pool.imap(windows_of, slim, chunksize=2)):
            u["n_windows"] = w["n"]
            meta = {"speaker": speakers.index(u["style"]) if u["style"] in speakers else -1,
                    "style": styles.index(u["style"]), "voice": voices.index(u["voice"]),
                    "split": SPLITS.index(u["split"])}
            shard_id = writer.add(u, w, meta)
            records.append(_record(u, shard_id))
    writer.flush()
    store.write_json(out / "utterances.json", records)
    manifest = _manifest(locals(), t_start)
    store.write_json(out / "manifest.json", manifest)
    log(f"done in {time.time() - t_start:.0f} s: {manifest['stats']['windows']} windows, "
        f"{len(report.skipped)} inputs skipped")
    return manifest


class _ShardWriter:
    def __init__(self, out: Path, limit: int, shards: list):
        self.out, self.limit, self.shards = out, limit, shards
        self._reset()

    def _reset(self):
        self.win: dict = {k: [] for k in store.WINDOW_KEYS}
        self.utt: dict = {k: [] for k in ("utt_id", "utt_wave_start", "utt_samples",
                                          "utt_frame_start", "utt_frames")}
        self.wave, self.dirs, self.n_wave, self.n_frames, self.count = [], [], 0, 0, 0

    def add(self, u: dict, w: dict, meta: dict) -> int:
        n = w["n"]
        if n:
            self.win["target"].append(w["target"])
            self.win["seed"].append(w["target"][:, :4])
            self.win["words"].append(w["words"])
            self.win["mfcc"].append(w["mfcc"])
            self.win["wave_start"].append(w["wave_start"] + self.n_wave)
            self.win["start_frame"].append(w["start_frame"].astype(np.int32))
            self.win["utterance"].append(np.full(n, u["uid"], np.int32))
            for key in ("speaker", "style", "voice"):
                self.win[key].append(np.full(n, meta[key], np.int32))
            self.win["split"].append(np.full(n, meta["split"], np.uint8))
        for key, v in (("utt_id", u["uid"]), ("utt_wave_start", self.n_wave),
                       ("utt_samples", len(u["wav"])), ("utt_frame_start", self.n_frames),
                       ("utt_frames", len(u["dir_vec"]))):
            self.utt[key].append(v)
        self.wave += [u["wav"], np.zeros(WINDOW_SAMPLES, np.int16)]
        self.n_wave += len(u["wav"]) + WINDOW_SAMPLES
        self.dirs.append(u["dir_vec"])
        self.n_frames += len(u["dir_vec"])
        self.count += n
        shard_id = len(self.shards)
        if self.count >= self.limit:
            self.flush()
        return shard_id

    def flush(self):
        if not self.utt["utt_id"]:
            return
        arrays = {k: (np.concatenate(v) if v else _empty(k)) for k, v in self.win.items()}
        arrays.update({k: np.asarray(v, np.int64) for k, v in self.utt.items()})
        arrays["wave"] = np.concatenate(self.wave)
        arrays["utt_dir_vec"] = np.concatenate(self.dirs).astype(np.float32)
        name = f"shard_{len(self.shards):03d}.npz"
        digest = store.write_npz(self.out / name, arrays)
        self.shards.append({"file": name, "windows": int(len(arrays["split"])),
                            "wave_samples": int(len(arrays["wave"])),
                            "utterances": len(self.utt["utt_id"]), "sha256": digest})
        self._reset()


def _empty(key: str) -> np.ndarray:
    shapes = {"target": (0, N_POSES, 27), "seed": (0, 4, 27), "words": (0, N_POSES),
              "mfcc": (0, 37, 71)}
    dtype = np.uint8 if key == "split" else np.float32 if key in shapes else np.int32
    return np.zeros(shapes.get(key, (0,)), dtype)


def _record(u: dict, shard_id: int) -> dict:
    return {"id": u["uid"], "split": u["split"], "voice": u["voice"], "style": u["style"],
            "text": u["text"], "timing": u["timing"], "source": u["source"],
            "sentence_kind": u["sentence_kind"], "seconds": round(len(u["wav"]) / SR, 3),
            "arousal": round(u["arousal"], 4), "peaks_on_strokes": _num(u["peaks_on_strokes"]),
            "rest_share": round(u["rest_share"], 4),
            "source_clips": u["source_clips"], "n_windows": u["n_windows"], "shard": shard_id,
            "words": [[w, round(a, 4), round(b, 4)] for w, a, b in u["words"]]}


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), 4)


def _manifest(ctx: dict, t_start: float) -> dict:
    utts, shards = ctx["utts"], ctx["shards"]
    per_split = {}
    for s in SPLITS:
        us = [u for u in utts if u["split"] == s]
        per_split[s] = {
            "utterances": len(us), "windows": int(sum(u["n_windows"] for u in us)),
            "minutes": round(sum(len(u["wav"]) for u in us) / SR / 60, 2),
            "voices": len({u["voice"] for u in us}), "styles": len({u["style"] for u in us}),
            "real_minutes": round(sum(len(u["wav"]) for u in us
                                      if u["voice"].startswith("real:")) / SR / 60, 2)}
    hits = [u["peaks_on_strokes"] for u in utts if math.isfinite(u["peaks_on_strokes"])]
    h = hashlib.sha256()
    for s in shards:
        h.update(s["sha256"].encode())
    h.update(store.sha256(ctx["out"] / "utterances.json").encode())
    voices = ctx["voices"]
    return {
        "format": store.FORMAT, "version": store.VERSION,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": ctx["command"], "build_seconds": round(time.time() - t_start, 1),
        "params": {"minutes": ctx["minutes"], "seed": ctx["seed"], "data": str(ctx["data"]),
                   "bvh_dir": str(ctx["bvh_dir"]) if ctx["bvh_dir"] else None},
        "input_sha256": input_hash(ctx["data"], ctx["bvh_dir"], ctx["minutes"], ctx["seed"]),
        "corpus_sha256": h.hexdigest(), "licence": LICENCE,
        "fps": FPS, "n_poses": N_POSES, "n_pre_poses": 4, "stride": STRIDE,
        "sample_rate": SR, "window_samples": WINDOW_SAMPLES,
        "splits": list(SPLITS),
        "split_rules": {"heldout_actors": list(HELDOUT_ACTORS),
                        "heldout_voice_variants": list(HELDOUT_VARIANTS),
                        "heldout_accents": list(HELDOUT_ACCENTS),
                        "heldout_real_speakers": list(HELDOUT_REAL_SPEAKERS),
                        "cells": {k: {"heldout_voice": v[0], "heldout_actor": v[1]}
                                  for k, v in CELLS.items()}},
        "vocab": ctx["vocab"].to_list(), "speakers": ctx["speakers"], "styles": ctx["styles"],
        "voices": [{"name": v, "kind": "real" if v.startswith("real:") else "tts",
                    "heldout": _voice_heldout_name(v)} for v in voices],
        "mean_dir_vec": [float(x) for x in ctx["mean_dir_vec"]],
        "mean_pose": [float(x) for x in ctx["mean_pose"]],
        "bone_lengths_m": [float(x) for x in bandai.bone_lengths(ctx["train_clips"])],
        "skeleton": convention(),
        "shards": shards,
        "stats": {"windows": int(sum(s["windows"] for s in shards)),
                  "minutes": round(sum(len(u["wav"]) for u in utts) / SR / 60, 2),
                  "utterances": len(utts), "voices": len(voices),
                  "tts_voices": sum(not v.startswith("real:") for v in voices),
                  "styles": len(ctx["styles"]), "speakers": len(ctx["speakers"]),
                  "per_split": per_split,
                  "timing_sources": _count(u["timing"] for u in utts),
                  "peaks_on_strokes_within_1_frame":
                      round(float(np.mean(hits)), 4) if hits else None,
                  "rest_share": round(float(np.mean([u["rest_share"] for u in utts])), 4)},
        "skipped": ctx["report"].skipped,
    }


def _voice_heldout_name(name: str) -> bool:
    if name.startswith("real:"):
        return name[5:] in HELDOUT_REAL_SPEAKERS
    accent, _, variant = name.partition("+")
    return voice_is_heldout(accent, variant)


def _count(items) -> dict:
    out: dict = {}
    for i in items:
        out[i] = out.get(i, 0) + 1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m model_runtime.training.corpus.build",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--minutes", type=float, default=DEFAULT_MINUTES,
                    help=f"planned speech minutes (default {DEFAULT_MINUTES:g}; the made "
                         "speech is about 0.74 of it)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="the shared/data folder")
    ap.add_argument("--bvh-dir", default=None, help="extra dataset BVH files to include")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shard-windows", type=int, default=4096)
    args = ap.parse_args(argv)
    try:
        m = build(args.out, args.minutes, args.seed, args.data, args.bvh_dir, args.workers,
                  args.shard_windows,
                  command="python -m model_runtime.training.corpus.build " + " ".join(sys.argv[1:]))
    except S2AGInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(m["stats"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
