# SPDX-License-Identifier: GPL-3.0-or-later
"""Read the TED Gesture Dataset lmdb as Yoon et al. released it, and convert it to a corpus.

Layout (GTC `scripts/data_loader/data_preprocessor.py`): one lmdb environment per split
(lmdb_train, lmdb_val, lmdb_test); each entry is one video, its value a pyarrow-serialised
dict {"vid": str, "clips": [clip, ...]}, a clip holding
  skeletons_3d (N, 10, 3) joint positions (TED frame, the video's own frame rate),
  audio_raw (S,) 16 kHz float, audio_feat (spectrogram, unused here),
  words [[word, start_s, end_s], ...] in the video's time base,
  start_time, end_time (s), start_frame_no, end_frame_no.

Which pyarrow: the values were written by `pyarrow.serialize` of pyarrow 0.14.1 (the
version GTC's requirements pin). That API was deprecated in pyarrow 2.0 and removed in 12.0,
and pyarrow 0.14.1 has wheels only for Python <= 3.7, so it cannot be installed next to this
project's Python 3.11. Two ways out:
  1. in a Python 3.7 environment with `pip install pyarrow==0.14.1 lmdb msgpack numpy`, run
     `python ted_lmdb.py repack SRC DST` (this file runs there as a plain script: the repack
     path uses only lmdb, msgpack and numpy) to rewrite every value as msgpack;
  2. or pass any `deserialize(bytes) -> dict` to `TedLmdb`.
`TedLmdb` reads msgpack values (the repacked form) by default and tries pyarrow.deserialize
when a value is not msgpack. Tested here on small lmdbs written in this layout with msgpack
values; not tested on the real TED files or with pyarrow 0.14.1 (neither exists here).

`convert` turns the lmdb(s) into this project's corpus format (shards + manifest), cutting
windows as the reference does: poses resampled to 15 fps, 34-frame windows every 10 frames,
kept with at least 2 words, and dropped by the reference's motion filters (pose too close to
the mean pose, spine bent more than 30 degrees (mean 20), static wrists). One difference: a
window running past the clip's audio is zero-padded (the reference pads symmetrically).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..timing import FPS, N_POSES, WINDOW_SAMPLES

STRIDE = 10
MSGPACK_ARRAY = "__ndarray__"


# --------------------------------------------------------------------------- values


def _msgpack_default(obj):
    if isinstance(obj, np.ndarray):
        return {MSGPACK_ARRAY: True, "dtype": obj.dtype.str, "shape": list(obj.shape),
                "data": obj.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot pack {type(obj).__name__}")


def _msgpack_hook(d):
    if d.get(MSGPACK_ARRAY):
        return np.frombuffer(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"])
    return d


def pack_value(value) -> bytes:
    """msgpack with numpy arrays as {dtype, shape, bytes}: the repacked value format."""
    import msgpack

    return msgpack.packb(value, default=_msgpack_default, use_bin_type=True)


def unpack_value(raw: bytes):
    import msgpack

    return msgpack.unpackb(raw, object_hook=_msgpack_hook, raw=False, strict_map_key=False)


def default_deserialize(raw: bytes):
    """msgpack (repacked) values; pyarrow.deserialize for original ones if pyarrow has it."""
    try:
        return unpack_value(raw)
    except Exception:  # noqa: BLE001 - not msgpack: maybe an original pyarrow value
        pass
    try:
        import pyarrow
        deserialize = pyarrow.deserialize
    except (ImportError, AttributeError):
        raise ValueError(
            "this value is pyarrow-serialised (the original TED release) and this pyarrow "
            "cannot read it: pyarrow.deserialize was removed in pyarrow 12 and the data needs "
            "pyarrow 0.14.1 (Python <= 3.7). Repack the lmdb there with `python ted_lmdb.py "
            "repack SRC DST`, or pass deserialize=") from None
    return deserialize(raw)


# --------------------------------------------------------------------------- reading


class TedLmdb:
    """Iterate the videos of one lmdb environment: {"vid", "clips"} dicts."""

    def __init__(self, path, deserialize=None):
        import lmdb

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such lmdb")
        self.env = lmdb.open(str(self.path), readonly=True, lock=False, readahead=False)
        self.deserialize = deserialize or default_deserialize

    def __len__(self) -> int:
        with self.env.begin() as txn:
            return txn.stat()["entries"]

    def __iter__(self):
        with self.env.begin(write=False) as txn:
            for key, value in txn.cursor():
                video = self.deserialize(bytes(value))
                if not isinstance(video, dict) or "clips" not in video:
                    raise ValueError(f"{self.path}: entry {key!r} is not a {{vid, clips}} dict")
                yield video

    def close(self):
        self.env.close()


def resample_poses(poses: np.ndarray, duration_s: float, fps: int = FPS) -> np.ndarray:
    """The reference's resampling: linear interpolation at n / (duration * fps) steps."""
    n = len(poses)
    expected = duration_s * fps
    x_new = np.arange(0, n, n / expected)
    flat = poses.reshape(n, -1)
    lo = np.clip(np.floor(x_new).astype(int), 0, n - 2)
    f = (x_new - lo)[:, None]
    out = flat[lo] * (1 - f) + flat[lo + 1] * f  # linear, extrapolating past the last frame
    return out.reshape((len(x_new),) + poses.shape[1:]).astype(np.float32)


def _dir_vec(poses: np.ndarray) -> np.ndarray:
    from ..skeleton import BONES

    parents, children = np.array(BONES).T
    v = poses[:, children] - poses[:, parents]
    return (v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-8)).reshape(-1, 27)


def motion_filter(poses: np.ndarray, mean_pose: np.ndarray) -> str:
    """The reference's MotionPreprocessor checks: '' to keep, else the reason."""
    from ..skeleton import spine_lean_ok
    if np.mean(np.abs(poses - mean_pose.reshape(-1, 3))) < 0.02:
        return "pose"
    if not spine_lean_ok(poses):
        return "spine angle"
    if np.var(poses[:, 6], axis=0).sum() < 0.0014 and np.var(poses[:, 9], axis=0).sum() < 0.0014:
        return "motion"
    return ""


def clip_windows(clip: dict, mean_pose: np.ndarray) -> tuple[dict, dict]:
    """One clip cut as the reference cuts it.

    Returns ({"dir_vec" (F, 27) of the whole resampled clip, "audio", "start_s", "starts"
    (kept window start frames), "audio_starts", "words"}, {filter reason: count})."""
    from ..text import words_in_window
    skel = np.asarray(clip["skeletons_3d"], np.float32)
    s_t, e_t = float(clip["start_time"]), float(clip["end_time"])
    audio = np.asarray(clip["audio_raw"], np.float32).reshape(-1)
    words = [(str(w[0]), float(w[1]), float(w[2])) for w in clip["words"]]
    dropped: dict = {}
    if skel.ndim != 3 or skel.shape[1:] not in ((10, 3), (9, 3)) or len(skel) < 2 \
            or e_t <= s_t or audio.size == 0:
        return None, {"bad clip": 1}
    skel = resample_poses(skel, e_t - s_t)
    dirs = _dir_vec(skel) if skel.shape[1] == 10 else skel.reshape(len(skel), 27)
    starts, audio_starts = [], []
    for i in range(max(math.floor((len(skel) - N_POSES) / STRIDE) + 1, 0)):
        a = i * STRIDE
        t0, t1 = s_t + a / FPS, s_t + (a + N_POSES) / FPS
        if len(words_in_window(words, t0, t1)) < 2:
            dropped["words"] = dropped.get("words", 0) + 1
            continue
        if skel.shape[1] == 10:
            reason = motion_filter(skel[a:a + N_POSES], mean_pose)
            if reason:
                dropped[reason] = dropped.get(reason, 0) + 1
                continue
        starts.append(a)
        audio_starts.append(min(math.floor(a / len(skel) * len(audio)), len(audio)))
    return {"dir_vec": dirs, "audio": audio, "start_s": s_t, "starts": starts,
            "audio_starts": audio_starts, "words": words}, dropped


def _clips(lmdb_dir, deserialize, max_videos):
    db = TedLmdb(lmdb_dir, deserialize)
    try:
        for n, video in enumerate(db):
            if max_videos is not None and n >= max_videos:
                break
            vid = str(video.get("vid", f"video{n}"))
            for clip in video["clips"]:
                yield vid, clip
    finally:
        db.close()


def convert(lmdb_dirs: dict, out, deserialize=None, max_videos=None, use_reference_mean=True,
            shard_windows: int = 4096) -> dict:
    """{'train': dir, 'val': dir, 'test': dir} -> a corpus usable by model_runtime.training.train.

    Pass 1 reads the training lmdb for the vocabulary, the speakers (video ids, as GTC's
    speaker model) and, with use_reference_mean=False, the mean direction vector; pass 2
    streams every clip into shards (a clip is one "utterance" of the corpus format)."""
    from model_runtime import mfcc
    from .corpus import store
    from .corpus.build import _ShardWriter
    from ..skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE, convention
    from ..text import Vocab, tokenize, words_to_frames

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = ("train", "val", "test")
    if not lmdb_dirs.get("train"):
        raise ValueError("convert needs at least the training lmdb")
    vocab, speakers, total, count = Vocab(), [], np.zeros(27), 0
    for vid, clip in _clips(lmdb_dirs["train"], deserialize, max_videos):
        if vid not in speakers:
            speakers.append(vid)
        for w in clip["words"]:
            for t in tokenize(str(w[0])):
                vocab.add(t)   # repeats are ignored
        if not use_reference_mean:
            cut, _ = clip_windows(clip, TED_MEAN_POSE)
            if cut is not None:
                total, count = total + cut["dir_vec"].sum(0), count + len(cut["dir_vec"])
    mean = TED_MEAN_DIR_VEC if use_reference_mean else (total / max(count, 1)).astype(np.float32)
    shards, records, dropped, counts = [], [], {}, dict.fromkeys(names, 0)
    writer = _ShardWriter(out, shard_windows, shards)
    for split in names:
        if not lmdb_dirs.get(split):
            continue
        for vid, clip in _clips(lmdb_dirs[split], deserialize, max_videos):
            cut, why = clip_windows(clip, TED_MEAN_POSE)
            for k, v in why.items():
                dropped[k] = dropped.get(k, 0) + v
            if cut is None or not cut["starts"]:
                continue
            uid, st = len(records), np.array(cut["starts"])
            words = [(t, a, b) for w, a, b in cut["words"] for t in tokenize(w)]
            rows = [words_to_frames(words, cut["start_s"] + a / FPS,
                                    cut["start_s"] + (a + N_POSES) / FPS, vocab, N_POSES)
                    for a in st]
            target = np.stack([cut["dir_vec"][a:a + N_POSES] for a in st]) - mean
            w = {"n": len(st), "target": target.astype(np.float32),
                 "words": np.stack(rows).astype(np.int32),
                 "mfcc": mfcc.window_features(cut["audio"], cut["audio_starts"], WINDOW_SAMPLES),
                 "wave_start": np.array(cut["audio_starts"]), "start_frame": st}
            pcm = np.clip(np.round(cut["audio"] * 32767), -32768, 32767).astype(np.int16)
            spk = speakers.index(vid) if vid in speakers else -1
            shard = writer.add({"uid": uid, "wav": pcm, "dir_vec": cut["dir_vec"]}, w,
                               {"speaker": spk, "style": spk, "voice": 0,
                                "split": names.index(split)})
            records.append({"id": uid, "split": split, "vid": vid, "shard": shard,
                            "start_s": cut["start_s"], "n_windows": len(st),
                            "words": [list(x) for x in words]})
            counts[split] += len(st)
    writer.flush()
    if not records:
        raise ValueError("no windows survived the filters")
    store.write_json(out / "utterances.json", records)
    manifest = {
        "format": store.FORMAT, "version": store.VERSION, "source": "TED Gesture Dataset lmdb",
        "splits": list(names), "vocab": vocab.to_list(), "speakers": speakers,
        "styles": speakers, "voices": [{"name": "ted", "kind": "real", "heldout": False}],
        "mean_dir_vec": [float(x) for x in mean], "mean_pose": [float(x) for x in TED_MEAN_POSE],
        "bone_lengths_m": [0.26, 0.18, 0.14, 0.22, 0.36, 0.33, 0.22, 0.36, 0.33],
        "skeleton": convention(), "shards": shards, "input_sha256": None,
        "corpus_sha256": _shards_hash(shards), "command": " ".join(sys.argv),
        "licence": "TED Gesture Dataset terms (see its release); check before sharing weights",
        "stats": {"windows": sum(counts.values()), "per_split": counts, "filtered": dropped},
        "skipped": [],
    }
    store.write_json(out / "manifest.json", manifest)
    return manifest


def _shards_hash(shards) -> str:
    import hashlib

    h = hashlib.sha256()
    for s in shards:
        h.update(s["sha256"].encode())
    return h.hexdigest()


def repack(src, dst, deserialize=None) -> int:
    """Copy an lmdb, rewriting every value as msgpack (run where pyarrow 0.14.1 works)."""
    import lmdb

    if deserialize is None:
        import pyarrow
        deserialize = pyarrow.deserialize
    n = 0
    with lmdb.open(str(src), readonly=True, lock=False) as s, \
            lmdb.open(str(dst), map_size=1 << 40) as d:
        with s.begin() as rt, d.begin(write=True) as wt:
            for key, value in rt.cursor():
                wt.put(key, pack_value(deserialize(bytes(value))))
                n += 1
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m model_runtime.training.ted_lmdb")
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert", help="TED lmdb(s) -> a corpus for model_runtime.training.train")
    c.add_argument("--train", required=True)
    c.add_argument("--val")
    c.add_argument("--test")
    c.add_argument("--out", required=True)
    c.add_argument("--max-videos", type=int)
    c.add_argument("--mean", choices=("reference", "data"), default="reference")
    r = sub.add_parser("repack", help="pyarrow values -> msgpack (needs pyarrow 0.14.1)")
    r.add_argument("src")
    r.add_argument("dst")
    i = sub.add_parser("inspect", help="print the first video's structure")
    i.add_argument("lmdb")
    args = ap.parse_args(argv)
    if args.cmd == "repack":
        print(f"repacked {repack(args.src, args.dst)} entries")
    elif args.cmd == "inspect":
        video = next(iter(TedLmdb(args.lmdb)))
        clip = video["clips"][0]
        print(json.dumps({"vid": video.get("vid"), "clips": len(video["clips"]),
                          "clip_keys": sorted(clip),
                          "skeletons_3d": list(np.shape(clip["skeletons_3d"]))}, indent=1))
    else:
        m = convert({"train": args.train, "val": args.val, "test": args.test}, args.out,
                    max_videos=args.max_videos, use_reference_mean=args.mean == "reference")
        print(json.dumps(m["stats"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
