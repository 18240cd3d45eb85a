# SPDX-License-Identifier: GPL-3.0-or-later
"""The TED Gesture lmdb reader on small lmdbs written in Yoon et al.'s layout.

The real dataset's values are pyarrow 0.14 serialisations, which no installable pyarrow here
can read; these lmdbs hold the same structure with msgpack values (the repacked form) and
with a JSON stand-in passed as the injectable deserializer.
"""

import json

import lmdb
import msgpack  # noqa: F401  (the repacked layout's values; test dependency from `make venv`)
import numpy as np
import pytest

from model_runtime.training import ted_lmdb
from model_runtime.training.corpus.store import Corpus
from model_runtime.skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE


def _clip(rng, seconds=6.0, fps=25, start=10.0, moving=True, bent=False):
    n = int(seconds * fps)
    base = np.broadcast_to(TED_MEAN_POSE.reshape(10, 3), (n, 10, 3)).copy()
    t = np.arange(n) / fps
    if moving:
        for j, phase in ((6, 0.0), (9, 1.3)):
            base[:, j, 0] += 0.15 * np.sin(2 * np.pi * 1.1 * t + phase)
            base[:, j, 1] += 0.10 * np.cos(2 * np.pi * 0.7 * t + phase)
        base[:, 3:] += 0.05
    if bent:
        base[:, 1:, 2] += 0.5  # lean the whole upper body far forward
    words = [[w, start + 0.4 * k, start + 0.4 * k + 0.3]
             for k, w in enumerate(("so", "this", "is", "how", "it", "works") * 3)
             if 0.4 * k + 0.3 < seconds]
    return {"skeletons_3d": base.astype(np.float32),
            "audio_raw": (0.1 * rng.standard_normal(int(seconds * 16000))).astype(np.float32),
            "audio_feat": np.zeros((64, 10), np.float16), "words": words,
            "start_time": start, "end_time": start + seconds,
            "start_frame_no": int(start * fps), "end_frame_no": int((start + seconds) * fps)}


def _write(path, videos, pack=ted_lmdb.pack_value):
    with lmdb.open(str(path), map_size=1 << 28) as env, env.begin(write=True) as txn:
        for i, v in enumerate(videos):
            txn.put(f"{i:010}".encode("ascii"), pack(v))


@pytest.fixture()
def ted_dirs(tmp_path):
    rng = np.random.default_rng(0)
    train = [{"vid": "vidA", "clips": [_clip(rng), _clip(rng, moving=False)]},
             {"vid": "vidB", "clips": [_clip(rng, seconds=4.0), _clip(rng, bent=True)]}]
    val = [{"vid": "vidC", "clips": [_clip(rng, seconds=5.0)]}]
    _write(tmp_path / "lmdb_train", train)
    _write(tmp_path / "lmdb_val", val)
    return tmp_path


def test_reader_iterates_videos(ted_dirs):
    db = ted_lmdb.TedLmdb(ted_dirs / "lmdb_train")
    videos = list(db)
    assert len(db) == 2 and [v["vid"] for v in videos] == ["vidA", "vidB"]
    clip = videos[0]["clips"][0]
    assert clip["skeletons_3d"].shape == (150, 10, 3) and clip["words"][0][0] == "so"


def test_injectable_deserializer(tmp_path):
    video = {"vid": "v", "clips": [{"words": [["hi", 0.0, 0.2]]}]}
    _write(tmp_path / "db", [video], pack=lambda v: json.dumps(v).encode())
    got = list(ted_lmdb.TedLmdb(tmp_path / "db", deserialize=lambda b: json.loads(b)))
    assert got == [video]


def test_original_pyarrow_values_need_old_pyarrow(tmp_path):
    _write(tmp_path / "db", [None], pack=lambda v: b"\xc1not msgpack")
    with pytest.raises(ValueError, match="0.14.1"):
        list(ted_lmdb.TedLmdb(tmp_path / "db"))


def test_resampling_matches_the_reference_formula():
    from scipy.interpolate import interp1d

    poses = np.random.default_rng(1).standard_normal((53, 10, 3)).astype(np.float32)
    duration = 53 / 25
    ref = interp1d(np.arange(53), poses, axis=0, kind="linear", fill_value="extrapolate")(
        np.arange(0, 53, 53 / (duration * 15)))
    np.testing.assert_allclose(ted_lmdb.resample_poses(poses, duration), ref, atol=1e-5)


def test_windows_and_filters(ted_dirs):
    rng = np.random.default_rng(2)
    cut, dropped = ted_lmdb.clip_windows(_clip(rng), TED_MEAN_POSE)
    assert len(cut["dir_vec"]) == 90 and cut["starts"] == [0, 10, 20, 30, 40, 50]
    _, dropped = ted_lmdb.clip_windows(_clip(rng, moving=False), TED_MEAN_POSE)
    assert dropped == {"pose": 6}
    _, dropped = ted_lmdb.clip_windows(_clip(rng, bent=True), TED_MEAN_POSE)
    assert dropped == {"spine angle": 6}


def test_convert_to_a_training_corpus(ted_dirs, tmp_path):
    m = ted_lmdb.convert({"train": ted_dirs / "lmdb_train", "val": ted_dirs / "lmdb_val"},
                         tmp_path / "corpus")
    assert m["stats"]["per_split"] == {"train": 6 + 3, "val": 5, "test": 0}
    assert m["speakers"] == ["vidA", "vidB"] and m["stats"]["filtered"]["spine angle"] == 6
    c = Corpus(tmp_path / "corpus")
    w = c.windows("train")
    assert w["target"].shape == (9, 34, 27) and w["mfcc"].shape == (9, 37, 71)
    unit = (w["target"] + TED_MEAN_DIR_VEC).reshape(9, 34, 9, 3)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=-1), 1.0, atol=1e-5)
    assert ((w["words"] > 0).sum(1) >= 2).all()
    assert set(w["speaker"]) == {0, 1}
    assert (c.windows("val")["speaker"] == -1).all()  # an unseen video
