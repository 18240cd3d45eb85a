# SPDX-License-Identifier: GPL-3.0-or-later
"""Evaluation: metrics against hand-computed values, FGD, baselines, and the CLI end to end."""

import json
import math

import numpy as np
import pytest
import scipy.linalg

from model_runtime import mfcc, timing
from model_runtime.config import preset
from model_runtime.errors import S2AGInputError
from model_runtime.training.evaluation import baselines, fgd, generation, metrics, speech_onsets
from model_runtime.training.evaluation.data import load_split
from model_runtime.training.evaluation.evaluate import main as evaluate_main
from model_runtime.skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE, convention
from model_runtime.text import Vocab, words_to_frames
from model_runtime.weights import ModelBundle, save_bundle

FPS = 15


# --------------------------------------------------------------------------- MAJE, MAD

def test_maje_of_a_known_offset_ignores_the_seed_frames():
    target = np.zeros((3, 34, 10, 3))
    out = target.copy()
    out[:, 4:, :, 0] += 0.02      # 2 cm along x on every generated frame
    out[:, :4] += 5.0             # seed frames never count
    assert metrics.maje(out, target) == pytest.approx(0.02 / 3)  # 1 of 3 coordinates moved


def test_mad_of_a_parabola():
    t = np.arange(34, dtype=np.float64)
    target = np.zeros((2, 34, 10, 3))
    out = np.zeros_like(target)
    out[..., 1] = (0.5 * 0.004 * t ** 2)[None, :, None]  # second difference 0.004 everywhere
    assert metrics.mad(out, target) == pytest.approx(0.004 / 3)
    shifted = target + 0.3 * t[None, :, None, None]      # linear motion has no acceleration
    assert metrics.mad(shifted, target) == pytest.approx(0.0, abs=1e-12)


def test_joint_positions_do_not_renormalise_like_the_reference():
    doubled = np.tile(TED_MEAN_DIR_VEC, (1, 34, 1)) * 2.0
    single = np.tile(TED_MEAN_DIR_VEC, (1, 34, 1))
    np.testing.assert_allclose(metrics.joint_positions(doubled),
                               2 * metrics.joint_positions(single), rtol=1e-6)


# --------------------------------------------------------------------------- beats

def test_beat_consistency_is_one_on_coincidence_and_falls_with_a_shift():
    onsets = np.array([0.5, 1.2, 2.0, 3.1])
    assert metrics.beat_consistency(onsets, onsets) == pytest.approx(1.0)
    shifted = metrics.beat_consistency(onsets, onsets + 0.2)
    assert shifted == pytest.approx(math.exp(-0.2 ** 2 / (2 * 0.3 ** 2)))
    assert metrics.beat_consistency(onsets, onsets + 0.5) < shifted < 1.0
    assert metrics.beat_consistency(onsets, []) == 0.0
    assert math.isnan(metrics.beat_consistency([], onsets))


def test_kinematic_beats_are_speed_minima_of_the_arms():
    t = np.arange(90) / FPS
    joints = np.zeros((90, 10, 3))
    # wrists and elbows swing with a 1 s period: speed minima at the turning points
    joints[:, list(metrics.ARM_JOINTS), 0] = 0.2 * np.sin(2 * np.pi * t)[:, None]
    beats = metrics.kinematic_beats(joints)
    turning = np.array([0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.75, 4.25, 4.75, 5.25, 5.75])
    turning = turning[turning < 90 / FPS - 0.1]
    assert len(beats) == len(turning)
    np.testing.assert_allclose(beats, turning, atol=0.5 / FPS + 1e-9)
    assert metrics.beat_consistency(turning, beats) > 0.95
    assert len(metrics.kinematic_beats(np.zeros((60, 10, 3)))) == 0  # frozen: no beats


def test_strict_local_minima_follow_argrelextrema():
    from scipy.signal import argrelextrema
    x = np.random.default_rng(1).random(200).round(1)  # ties included
    for order in (1, 2, 3):
        np.testing.assert_array_equal(metrics.strict_local_minima(x, order),
                                      argrelextrema(x, np.less, order=order)[0])


def test_speech_onsets_find_bursts():
    rate = 16000
    wave = np.zeros(3 * rate)
    noise = np.random.default_rng(0).standard_normal(3 * rate) * 0.3
    for start in (0.5, 1.3, 2.2):
        a = int(start * rate)
        wave[a:a + 3200] = noise[a:a + 3200]
    onsets = speech_onsets.onset_times(wave)
    assert len(onsets) == 3
    # backtracking to the RMS minimum moves an onset to where the burst first enters the
    # centred 2048-sample frame: up to about 1024 samples + a hop early
    np.testing.assert_array_less(onsets, [0.5, 1.3, 2.2])
    np.testing.assert_array_less([0.4, 1.2, 2.1], onsets)


# --------------------------------------------------------------------------- diversity

def test_style_diversity_zero_for_identical_samples_and_distance_otherwise():
    one = np.random.default_rng(0).random((34, 10, 3))
    same = np.stack([one] * 4)[None]
    assert metrics.style_diversity(same) == 0.0
    moved = np.stack([one, one + [0.03, 0.04, 0.0]])[None]  # 5 cm apart on every joint
    assert metrics.style_diversity(moved) == pytest.approx(0.05)


# --------------------------------------------------------------------------- Frechet distance

def _random_cov(rng, d):
    a = rng.standard_normal((d, d))
    return a @ a.T / d + 0.1 * np.eye(d)


def test_sqrtm_psd_accuracy():
    rng = np.random.default_rng(0)
    a = _random_cov(rng, 32)
    root = fgd.sqrtm_psd(a)
    np.testing.assert_allclose(root @ root, a, atol=1e-10)
    np.testing.assert_allclose(root, scipy.linalg.sqrtm(a).real, atol=1e-9)
    b = _random_cov(rng, 32)
    want = np.trace(scipy.linalg.sqrtm(a @ b).real)
    got = 0.5 * (np.trace(a) + np.trace(b) - fgd.frechet_from_moments(0, a, 0, b))
    assert got == pytest.approx(want, rel=1e-9)


def test_frechet_distance_identical_and_shifted_gaussians():
    rng = np.random.default_rng(0)
    s = _random_cov(rng, 8)
    mu = rng.standard_normal(8)
    assert fgd.frechet_from_moments(mu, s, mu, s) == pytest.approx(0.0, abs=1e-9)
    shift = rng.standard_normal(8)
    assert fgd.frechet_from_moments(mu, s, mu + shift, s) == pytest.approx(shift @ shift)
    samples = rng.standard_normal((500, 8))
    assert fgd.frechet_distance(samples, samples + shift) == pytest.approx(shift @ shift)
    assert fgd.frechet_distance(samples, samples) == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------------------- FGD network

def _motion(n_frames, rng, amplitude=0.3):
    """Unit direction vectors swinging around the TED mean, (n_frames, 27)."""
    t = np.arange(n_frames)[:, None] / FPS
    phase = rng.uniform(0, 2 * np.pi, 27)
    freq = rng.uniform(0.3, 1.5, 27)
    d = (TED_MEAN_DIR_VEC + amplitude * np.sin(2 * np.pi * freq * t + phase)).reshape(-1, 9, 3)
    return (d / np.linalg.norm(d, axis=-1, keepdims=True)).reshape(-1, 27).astype(np.float32)


@pytest.mark.slow
def test_fgd_net_trains_saves_and_loads(tmp_path):
    rng = np.random.default_rng(0)
    windows = np.stack([_motion(34, rng) for _ in range(64)])
    with fgd.torch_threads(1):
        net = fgd.train(windows, TED_MEAN_DIR_VEC, epochs=5, seed=0, batch_size=32,
                        log=lambda *_: None)
    losses = [h["train_loss"] for h in net.info["history"]]
    assert losses[-1] < losses[0]
    path = net.save(tmp_path / "fgd.safetensors")
    again = fgd.load(path)
    np.testing.assert_allclose(again.features(windows[:8]), net.features(windows[:8]), atol=1e-6)
    assert again.features(windows).shape == (64, 32)
    with fgd.torch_threads(1):
        same, other = (fgd.train(windows, TED_MEAN_DIR_VEC, epochs=1, seed=3, batch_size=32,
                                 max_steps=1, log=lambda *_: None) for _ in range(2))
    np.testing.assert_array_equal(same.features(windows), other.features(windows))


# --------------------------------------------------------------------------- tiny corpus
# Written in the layout corpus/store.py documents and reads (manifest.json, utterances.json,
# shard npz files), so the evaluation is tested against the real reader.

VOCAB = ["<PAD>", "<SOS>", "<EOS>", "<UNK>"] + [f"w{i}" for i in range(8)]
SPLITS = ["train", "val", "test_actor"]
RATE = 16000


def _utterance(rng, uid, n_windows, split):
    n_frames = 10 * (n_windows - 1) + 34 + 3
    motion = _motion(n_frames, rng)
    wav = np.zeros(int(n_frames / FPS * RATE), np.float32)
    words = []
    for k, start in enumerate(np.arange(0.2, n_frames / FPS - 0.3, 0.45)):  # syllable bursts
        a = int(start * RATE)
        seg = wav[a:a + 2400]
        seg += (rng.standard_normal(2400) * np.hanning(2400) * 0.3)[:len(seg)]
        words.append([VOCAB[4 + k % 8], round(float(start), 3), round(float(start) + 0.3, 3)])
    starts = np.arange(n_windows) * 10
    vocab = Vocab.from_list(VOCAB)
    return {
        "record": {"id": uid, "split": split, "voice": "test", "style": f"actor/{uid}",
                   "shard": 0,
                   "words": words, "n_windows": n_windows},
        "wav": wav, "dir_vec": motion, "starts": starts,
        "target": np.stack([motion[s:s + 34] for s in starts]) - TED_MEAN_DIR_VEC,
        "words": np.stack([words_to_frames([tuple(w) for w in words], s / FPS, (s + 34) / FPS,
                                           vocab, 34) for s in starts]),
        "mfcc": mfcc.window_features(wav, [round(s * RATE / FPS) for s in starts],
                                     timing.WINDOW_SAMPLES),
    }


def write_store_corpus(root, utterances):
    win = {k: [] for k in ("target", "seed", "words", "mfcc", "wave_start", "speaker", "style",
                           "voice", "utterance", "start_frame", "split")}
    utt = {k: [] for k in ("utt_id", "utt_wave_start", "utt_samples", "utt_frame_start",
                           "utt_frames")}
    waves, dirs, n_wave, n_frames = [], [], 0, 0
    for u in utterances:
        n, uid = len(u["starts"]), u["record"]["id"]
        win["target"].append(u["target"])
        win["seed"].append(u["target"][:, :4])
        win["words"].append(u["words"].astype(np.int32))
        win["mfcc"].append(u["mfcc"])
        win["wave_start"].append(n_wave + np.round(u["starts"] * RATE / FPS).astype(np.int64))
        win["start_frame"].append(u["starts"].astype(np.int32))
        win["utterance"].append(np.full(n, uid, np.int32))
        for key in ("speaker", "style", "voice"):
            win[key].append(np.zeros(n, np.int32))
        win["split"].append(np.full(n, SPLITS.index(u["record"]["split"]), np.uint8))
        for key, v in (("utt_id", uid), ("utt_wave_start", n_wave),
                       ("utt_samples", len(u["wav"])), ("utt_frame_start", n_frames),
                       ("utt_frames", len(u["dir_vec"]))):
            utt[key].append(v)
        pcm = np.round(u["wav"] * 32767).astype(np.int16)
        waves += [pcm, np.zeros(timing.WINDOW_SAMPLES, np.int16)]
        n_wave += len(pcm) + timing.WINDOW_SAMPLES
        dirs.append(u["dir_vec"])
        n_frames += len(u["dir_vec"])
    arrays = {k: np.concatenate(v) for k, v in win.items()}
    arrays.update({k: np.asarray(v, np.int64) for k, v in utt.items()})
    arrays["wave"] = np.concatenate(waves)
    arrays["utt_dir_vec"] = np.concatenate(dirs).astype(np.float32)
    np.savez(root / "shard_000.npz", **arrays)
    manifest = {"format": "s2ag-corpus", "version": 1, "fps": FPS, "n_poses": 34,
                "n_pre_poses": 4, "stride": 10, "sample_rate": RATE,
                "window_samples": timing.WINDOW_SAMPLES, "splits": SPLITS, "vocab": VOCAB,
                "speakers": ["actor/a", "actor/b", "actor/c"],
                "mean_dir_vec": [float(v) for v in TED_MEAN_DIR_VEC],
                "shards": [{"file": "shard_000.npz", "windows": len(arrays["split"]),
                            "wave_samples": len(arrays["wave"]),
                            "utterances": len(utterances)}]}
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "utterances.json").write_text(json.dumps([u["record"] for u in utterances]))
    return root


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    rng = np.random.default_rng(0)
    plan = [(9, "train"), (9, "train"), (4, "val"), (7, "test_actor"), (4, "test_actor")]
    utterances = [_utterance(rng, uid, n, split) for uid, (n, split) in enumerate(plan)]
    return write_store_corpus(tmp_path_factory.mktemp("corpus"), utterances)


def _bundle(path, variant, seed=0):
    import torch

    from model_runtime.model_torch import PoseGenerator, build_discriminator, canonical_tensors
    cfg = preset("compact", n_words=len(VOCAB), n_speakers=3, variant=variant)
    torch.manual_seed(seed)
    bundle = ModelBundle(
        config=cfg, generator=canonical_tensors(PoseGenerator(cfg).eval()),
        discriminator=canonical_tensors(build_discriminator(cfg).eval()), vocab=VOCAB,
        speakers=[f"style {i}" for i in range(3)], mean_dir_vec=TED_MEAN_DIR_VEC.copy(),
        mean_pose=TED_MEAN_POSE.copy(), skeleton=convention(), provenance={"source": "test"})
    return save_bundle(bundle, path)


def test_loader_reads_windows_waves_and_utterances(tiny_corpus):
    test = load_split(tiny_corpus, "test_actor")
    assert len(test) == 11 and test.mfcc.shape == (11, 37, 71)
    assert test.utterance_ids == [3, 4]
    waves = test.wave_windows([0, 7])
    assert waves.shape == (2, timing.WINDOW_SAMPLES)
    clip = test.utterance_clip(3)
    np.testing.assert_allclose(waves[0], clip["wav16k"][:timing.WINDOW_SAMPLES], atol=1e-4)
    np.testing.assert_allclose(clip["dir_vec"][10:44], test.dir_vec[1], atol=1e-6)
    with pytest.raises(S2AGInputError, match="no split 'nope'"):
        load_split(tiny_corpus, "nope")


def test_nearest_neighbour_finds_the_same_speech(tiny_corpus):
    train = load_split(tiny_corpus, "train")
    nn = baselines.NearestNeighbour(train.mfcc, train.dir_vec)
    np.testing.assert_array_equal(nn.nearest(train.mfcc[[3, 7, 12]]), [3, 7, 12])
    np.testing.assert_array_equal(nn.predict(train.mfcc[[5]]), train.dir_vec[[5]])
    clip = train.utterance_clip(0)
    long = nn.long_speech(clip["wav16k"])
    assert long.shape == (len(clip["dir_vec"]), 27)


def test_join_windows_cross_fades_like_synthesis():
    a, b = np.zeros((34, 27), np.float32), np.ones((34, 27), np.float32)
    joined = baselines.join_windows(np.stack([a, b]))
    assert joined.shape == (64, 27)
    np.testing.assert_allclose(joined[30:34, 0], [0.2, 0.4, 0.6, 0.8])
    assert (joined[:30] == 0).all() and (joined[34:] == 1).all()


def test_generation_batches_agree_and_variation_zero_has_no_diversity(tiny_corpus, tmp_path):
    test = load_split(tiny_corpus, "test_actor")
    model = generation.RuntimeModel(_bundle(tmp_path / "m.safetensors", "s2ag"), "numpy")
    full = generation.window_outputs(model, test, seed=1)
    np.testing.assert_allclose(full, generation.window_outputs(model, test, seed=1, batch=2),
                               atol=1e-5)
    zero = generation.style_samples(model, test, [0, 1], k=3, variation=0.0)
    assert metrics.style_diversity(metrics.joint_positions(zero)) < 1e-6  # float round-off
    some = generation.style_samples(model, test, [0, 1], k=3, variation=1.0)
    assert metrics.style_diversity(metrics.joint_positions(some)) > 0
    clip = test.utterance_clip(3)
    long = generation.utterance_motion(model, clip, speaker=1, seed=0)
    assert long.shape == (len(clip["dir_vec"]), 27)


@pytest.mark.slow
def test_evaluation_cli_end_to_end(tiny_corpus, tmp_path, capsys):
    out = tmp_path / "eval"
    argv = ["--corpus", str(tiny_corpus), "--out", str(out), "--engine", "numpy",
            "--model", str(_bundle(tmp_path / "s2ag.safetensors", "s2ag")),
            "--model-no-mfcc", str(_bundle(tmp_path / "wav.safetensors", "no_mfcc", 1)),
            "--model-no-affective", str(_bundle(tmp_path / "aff.safetensors", "no_affective", 2)),
            "--k", "2", "--diversity-windows", "4", "--variations", "0,1", "--fgd-epochs", "2",
            "--threads", "1"]
    assert evaluate_main(argv) == 0
    printed = capsys.readouterr().out
    for name in ("S2AG (model)", "mean pose", "nearest neighbour", "w/o MFCC encoder",
                 "w/o affective encoder", "ground truth (held out)"):
        assert name in printed
    result = json.loads((out / "metrics.json").read_text())
    rows = {r["name"]: r for r in result["rows"]}
    assert list(rows)[0] == "S2AG (model)" and list(rows)[-1] == "ground truth (held out)"
    assert rows["mean pose"]["beat_consistency"] == 0.0  # a frozen pose has no beats
    assert 0 < rows["ground truth (held out)"]["beat_consistency"] <= 1
    for name in ("S2AG (model)", "S2AG w/o MFCC encoder", "mean pose", "nearest neighbour"):
        assert rows[name]["maje_mm"] > 0 and rows[name]["fgd"] >= 0
        assert rows[name]["beat_consistency"] >= 0
    curve = result["diversity_vs_variation"]["models"]["S2AG (model)"]
    assert curve[0] == pytest.approx(0, abs=1e-5) and curve[1] > 0   # mm: float round-off
    assert (out / "metrics.md").read_text().startswith("# Held-out evaluation")
    assert (out / "beat_plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "fgd_net.safetensors").is_file()
