# SPDX-License-Identifier: GPL-3.0-or-later
"""The corpus on disk: manifest.json + utterances.json + plain .npz shards (no pickles).

Each shard `shard_NNN.npz` holds, per window i (34 frames, 15 fps, stride 10):
  target      (N, 34, 27) f32  bone directions minus the corpus mean_dir_vec (the training
                               target; frames 0-3 are the seed)
  seed        (N, 4, 27)  f32  = target[:, :4]
  words       (N, 34)     i32  word id at each word's onset frame, PAD 0 elsewhere (vocab in
                               the manifest)
  mfcc        (N, 37, 71) f32  the S2AG MFCC feature of the window's 36,266 samples
  wave_start  (N,)        i64  the window's first sample in `wave` (raw-wave encoder input:
                               wave[wave_start : wave_start + 36266] / 32768)
  speaker     (N,)        i32  model speaker id (the (actor, style) label), -1 for styles
                               held out with their actor
  style, voice, utterance, start_frame (N,) i32;  split (N,) u8 (manifest "splits" order)
and per utterance u of the shard, for whole-clip evaluation:
  wave (S,) i16 (each utterance's 16 kHz audio followed by 36,266 zeros), utt_id,
  utt_wave_start, utt_samples, utt_frame_start, utt_frames, and utt_dir_vec (F, 27) f32
  (unit directions, mean not removed). Timed words are in utterances.json.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ...atomic_file import write_atomically
from ...errors import S2AGInputError

FORMAT = "s2ag-corpus"
VERSION = 1
WINDOW_KEYS = ("target", "seed", "words", "mfcc", "wave_start", "speaker", "style", "voice",
               "utterance", "start_frame", "split")


def write_npz(path: Path, arrays: dict) -> str:
    """Write atomically; return the file's sha256."""
    write_atomically(path, lambda f: np.savez(f, **arrays))
    return sha256(path)


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_json(path: Path, data) -> None:
    write_atomically(path, lambda f: json.dump(data, f, indent=1, allow_nan=False), text=True)


class Corpus:
    """Read access to a built corpus; arrays are loaded per shard on first use."""

    def __init__(self, root):
        self.root = Path(root)
        path = self.root / "manifest.json"
        try:
            self.manifest = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise S2AGInputError(f"{path}: not a corpus manifest ({exc})") from None
        if self.manifest.get("format") != FORMAT or self.manifest.get("version") != VERSION:
            raise S2AGInputError(f"{path}: not a {FORMAT} v{VERSION} manifest")
        self._shards: dict = {}
        self._utterances = None
        self._wave = None

    @property
    def splits(self) -> list[str]:
        return self.manifest["splits"]

    @property
    def vocab(self) -> list[str]:
        return self.manifest["vocab"]

    @property
    def speakers(self) -> list[str]:
        return self.manifest["speakers"]

    @property
    def mean_dir_vec(self) -> np.ndarray:
        return np.asarray(self.manifest["mean_dir_vec"], np.float32)

    def shard(self, k: int, keys=None) -> dict:
        """Arrays of shard k (the named keys, or all), loaded once and cached."""
        cache = self._shards.setdefault(k, {})
        info = self.manifest["shards"][k]
        with np.load(self.root / info["file"], allow_pickle=False) as d:
            for name in (d.files if keys is None else keys):
                if name not in cache:
                    cache[name] = d[name]
        return cache if keys is None else {name: cache[name] for name in keys}

    def windows(self, split, keys=WINDOW_KEYS) -> dict:
        """All windows of one split (or a list of splits), concatenated over the shards.

        `wave_start` indexes the concatenation of all shards' `wave` (see `wave()`)."""
        names = [split] if isinstance(split, str) else list(split)
        unknown = [s for s in names if s not in self.splits]
        if unknown:
            raise S2AGInputError(f"unknown split(s) {unknown}; the corpus has {self.splits}")
        codes = [self.splits.index(s) for s in names]
        parts: dict = {k: [] for k in keys}
        offset = 0
        for k, info in enumerate(self.manifest["shards"]):
            d = self.shard(k, sorted(set(keys) | {"split"}))
            sel = np.isin(d["split"], codes)
            for key in keys:
                v = d[key][sel]
                parts[key].append(v + offset if key == "wave_start" else v)
            offset += info["wave_samples"]
        return {k: np.concatenate(v) for k, v in parts.items()}

    def wave(self) -> np.ndarray:
        """Every shard's int16 `wave`, concatenated (what `wave_start` indexes); cached."""
        if self._wave is None:
            self._wave = np.concatenate([self.shard(k, ["wave"])["wave"]
                                         for k in range(len(self.manifest["shards"]))])
        return self._wave

    def utterances(self) -> list[dict]:
        if self._utterances is None:
            path = self.root / "utterances.json"
            self._utterances = json.loads(path.read_text(encoding="utf-8"))
        return self._utterances

    def utterance(self, uid: int) -> dict:
        """One whole utterance: wav16k (float32), words, dir_vec (F, 27), and its record."""
        rec = self.utterances()[uid]
        d = self.shard(rec["shard"])
        j = int(np.flatnonzero(d["utt_id"] == uid)[0])
        w0, n = int(d["utt_wave_start"][j]), int(d["utt_samples"][j])
        f0, nf = int(d["utt_frame_start"][j]), int(d["utt_frames"][j])
        return {"wav16k": d["wave"][w0:w0 + n].astype(np.float32) / 32768.0,
                "words": [tuple(w) for w in rec["words"]],
                "dir_vec": d["utt_dir_vec"][f0:f0 + nf], **rec}
