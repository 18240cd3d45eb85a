# SPDX-License-Identifier: GPL-3.0-or-later
"""The corpus builder: BVH reader vs the reference FK, TTS timings, pairing, bad inputs."""

import json
import shutil

import numpy as np
import pytest

from model_runtime import mfcc
from model_runtime.corpus import bandai, build, pairing, prosody, speech_sources, tts
from model_runtime.corpus.store import WINDOW_SAMPLES, Corpus
from model_runtime.errors import S2AGInputError
from model_runtime.text import tokenize

BVH_DIR = "motion/bvh_samples"


# --------------------------------------------------------------------------- BVH


@pytest.fixture(scope="module")
def expected(data_dir):
    with np.load(data_dir / "motion" / "bvh_samples_expected.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.mark.parametrize("i", [0, 1, 2])
def test_bvh_reader_matches_reference_fk(data_dir, expected, i):
    bvh = bandai.read_bvh(data_dir / BVH_DIR / str(expected[f"file_{i}"]))
    world, _ = bandai.bvh_forward_kinematics(bvh)
    order = [bvh.names.index(n) for n in expected[f"world_all_names_{i}"]]
    np.testing.assert_allclose(world[:, order], expected[f"world_all_cm_{i}"], atol=1e-3)
    ted = bandai.bvh_to_ted10(bvh)
    np.testing.assert_allclose(ted["world10_cm"], expected[f"world10_cm_{i}"], atol=1e-3)
    np.testing.assert_allclose(ted["yaw_rad"], expected[f"yaw_rad_{i}"], atol=1e-5)
    np.testing.assert_allclose(ted["positions"], expected[f"positions_{i}"], atol=1e-5)


def test_bvh_clip_equals_the_converted_dataset(data_dir):
    name = "dataset-2_raise-up-left-hand_normal_001"
    clip = bandai.load_bvh_clip(data_dir / BVH_DIR / f"{name}.bvh")
    with np.load(data_dir / "motion" / "bandai_upper10_15fps.npz") as d:
        k = list(d["clip_name"]).index(name)
        ref = d["positions"][d["clip_start"][k]:d["clip_start"][k + 1]]
    np.testing.assert_allclose(clip.positions, ref, atol=1e-5)
    assert clip.style_label == "extra-bvh/normal"


def _bvh_without(data_dir, tmp_path, joint):
    src = data_dir / BVH_DIR / "dataset-2_wave-right-hand_feminine_001.bvh"
    text = src.read_text().replace(f"JOINT {joint}\n", "JOINT Renamed\n")
    bad = tmp_path / "dataset-2_wave-right-hand_feminine_099.bvh"
    bad.write_text(text)
    return bad


def test_bvh_missing_joint_is_named(data_dir, tmp_path):
    bad = _bvh_without(data_dir, tmp_path, "Hand_R")
    with pytest.raises(S2AGInputError, match="lacks joint.*Hand_R"):
        bandai.load_bvh_clip(bad)


# --------------------------------------------------------------------------- speech


def test_tts_word_timings_come_from_espeak():
    text = "Look over there, the whole sky is full of fireworks! Isn't it lovely?"
    u = tts.synthesize(text, tts.Voice("en-gb-scotland", "f2", rate=170))
    assert u.timing == "espeak-events"
    assert [w.word for w in u.words] == tokenize(text)
    starts = [w.start for w in u.words]
    assert starts == sorted(starts) and starts[0] < 0.3
    assert all(w.end > w.start for w in u.words)
    assert u.words[-1].end <= len(u.wav16k) / 16000 + 1e-6
    # a slower rate stretches the same words
    slow = tts.synthesize(text, tts.Voice("en-gb-scotland", "f2", rate=120))
    assert slow.words[-1].start > u.words[-1].start * 1.2


def test_transcript_that_cannot_fit_is_rejected(data_dir):
    wav_path = data_dir / "speech" / "ljspeech" / "LJ001-0001.wav"
    clip = speech_sources.load_clip(wav_path)
    with pytest.raises(S2AGInputError, match="syllables/s"):
        speech_sources.check_fits(tokenize("and the word " * 120), clip.wav16k, "x.wav")


# --------------------------------------------------------------------------- pairing


def test_warp_speeds_stay_in_bounds_and_strokes_meet_peaks():
    peaks = np.array([10, 22, 31, 47, 60, 75])
    strokes = np.array([8, 20, 35, 41, 58, 70, 85, 99])
    at = pairing.warp_map(peaks, strokes, 90, 130, 1.0)
    speed = np.diff(at)
    assert speed.min() >= pairing.MIN_SPEED - 1e-9 and speed.max() <= pairing.MAX_SPEED + 1e-9
    hit = [p for p in peaks if np.min(np.abs(at[p] - strokes)) < 1e-6]
    assert len(hit) >= 4


def test_pairing_follows_arousal(data_dir):
    clips = bandai.load_npz_clips(data_dir / "motion" / "bandai_upper10_15fps.npz")[:600]
    pool = pairing.MotionPool.of(clips)
    rng = np.random.default_rng(0)
    u = tts.synthesize("We did it, the bridge is finally open! Everyone, raise your hands!",
                       tts.Voice("en-us", "m2", rate=200))
    sp = prosody.speech_prosody(u.wav16k, u.words)
    energy = {}
    for a in (0.05, 0.95):
        speeds = [prosody.wrist_speed(pairing.pair(sp, a, pool, rng).positions).mean()
                  for _ in range(12)]
        energy[a] = np.mean(speeds)
    assert energy[0.95] > energy[0.05]


# --------------------------------------------------------------------------- the builder


@pytest.fixture(scope="module")
def tiny_data(data_dir, tmp_path_factory):
    """A data folder with a few good inputs and one of each kind of bad input."""
    root = tmp_path_factory.mktemp("data")
    (root / "motion").mkdir()
    with np.load(data_dir / "motion" / "bandai_upper10_15fps.npz") as d:
        pick = [i for i, a in enumerate(d["actor"]) if a == "d2-hdrA"][:12] + \
               [i for i, a in enumerate(d["actor"]) if a == "d2-hdrB"][:8] + \
               [i for i, a in enumerate(d["actor"]) if a == "d1-hdrB"][:4]
        cs = d["clip_start"]
        parts = [d["positions"][cs[i]:cs[i + 1]] for i in pick]
        starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
        np.savez(root / "motion" / "bandai_upper10_15fps.npz",
                 positions=np.concatenate(parts), clip_start=starts,
                 **{k: d[k][pick] for k in ("clip_name", "content", "style", "actor")})
    speech = root / "speech"
    for corpus, stem in (("librivox", "sense_and_sensibility_01_austen_64kb-0870"),
                         ("ljspeech", "LJ001-0001")):
        (speech / corpus).mkdir(parents=True)
        for ext in (".wav", ".txt", ".json"):
            src = data_dir / "speech" / corpus / f"{stem}{ext}"
            if src.exists():
                shutil.copy(src, speech / corpus / src.name)
    bad = speech / "bad"
    bad.mkdir()
    (bad / "corrupt.wav").write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk" + bytes(40))
    (bad / "corrupt.txt").write_text("hello there")
    shutil.copy(data_dir / "speech" / "ljspeech" / "LJ001-0003.wav", bad / "mismatch.wav")
    (bad / "mismatch.txt").write_text(" ".join(["extraordinarily"] * 200))
    bvh = root / "bvh"
    bvh.mkdir()
    shutil.copy(data_dir / BVH_DIR / "dataset-2_raise-up-left-hand_normal_001.bvh", bvh)
    _bvh_without(data_dir, bvh, "LowerArm_L")
    return root


@pytest.fixture(scope="module")
def tiny_corpus(tiny_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus")
    build.build(out, minutes=1.5, seed=3, data=tiny_data, bvh_dir=tiny_data / "bvh",
                workers=2, shard_windows=64)
    return Corpus(out)


def test_builder_reports_and_skips_bad_inputs(tiny_corpus):
    skipped = {s["file"].split("/")[-1]: s["reason"] for s in tiny_corpus.manifest["skipped"]}
    assert "corrupt.wav" in skipped and "corrupt" in skipped["corrupt.wav"].lower()
    assert "mismatch.wav" in skipped and "syllables/s" in skipped["mismatch.wav"]
    bad_bvh = "dataset-2_wave-right-hand_feminine_099.bvh"
    assert bad_bvh in skipped and "LowerArm_L" in skipped[bad_bvh]
    assert len(skipped) == 3  # and nothing else was lost
    assert tiny_corpus.manifest["stats"]["windows"] > 50


def test_corpus_windows_are_ready_for_training(tiny_corpus):
    m = tiny_corpus.manifest
    assert set(m["splits"]) == set(build.SPLITS)
    per = m["stats"]["per_split"]
    assert per["train"]["windows"] > 0 and per["test_actor"]["windows"] > 0
    assert m["speakers"] and all(not s.startswith("d2-hdrB") for s in m["speakers"])
    w = tiny_corpus.windows("train")
    n = len(w["target"])
    assert w["target"].shape == (n, 34, 27) and w["mfcc"].shape == (n, 37, 71)
    np.testing.assert_array_equal(w["seed"], w["target"][:, :4])
    mean = tiny_corpus.mean_dir_vec
    norms = np.linalg.norm((w["target"] + mean).reshape(n, 34, 9, 3), axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-4)
    assert (w["speaker"] >= 0).all() and w["speaker"].max() < len(m["speakers"])
    assert w["words"].max() < len(m["vocab"]) and ((w["words"] > 0).sum(1) >= 2).all()
    wave = tiny_corpus.wave()
    k = n // 2
    clip = wave[w["wave_start"][k]:w["wave_start"][k] + WINDOW_SAMPLES] / 32768.0
    np.testing.assert_allclose(mfcc.window_features(clip, [0])[0], w["mfcc"][k], atol=1e-4)
    held = tiny_corpus.windows("test_actor")
    assert (held["speaker"] == -1).all()
    voices = {v["name"]: v["heldout"] for v in m["voices"]}
    assert voices.get("real:librivox") is True and voices.get("real:ljspeech") is False


def test_utterances_round_trip(tiny_corpus):
    rec = tiny_corpus.utterances()[0]
    u = tiny_corpus.utterance(rec["id"])
    assert abs(len(u["wav16k"]) / 16000 - rec["seconds"]) < 1e-3
    assert len(u["dir_vec"]) == int(len(u["wav16k"]) / 16000 * 15)
    json.dumps(tiny_corpus.manifest)  # plain JSON all through
