# SPDX-License-Identifier: GPL-3.0-or-later
"""The trainer: the loss falls on a tiny corpus, resuming reproduces the run, the bundle loads."""

import csv

import numpy as np
import pytest

from model_runtime.training import step, train
from model_runtime.training.corpus import build
from model_runtime.weights import load_bundle


@pytest.fixture(scope="module")
def corpus_dir(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus")
    build.build(out, minutes=1.0, seed=1, data=data_dir, workers=2)
    return out


def _run(corpus_dir, out, steps, *extra, batch=8):
    args = train.parse_args(["--corpus", str(corpus_dir), "--out", str(out), "--batch", str(batch),
                             "--max-steps", str(steps), "--threads", "1",
                             "--word-vectors", "none", "--extra-vocab", "0", *extra])
    return train.run(args)


def _losses(out):
    with open(out / "train_log.csv") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


@pytest.mark.slow
def test_loss_falls_and_bundle_loads(corpus_dir, tmp_path):
    summary = _run(corpus_dir, tmp_path, 20, batch=16)
    rows = _losses(tmp_path)
    assert len(rows) == 20
    first = np.mean([r["huber"] for r in rows[:4]])
    last = np.mean([r["huber"] for r in rows[-4:]])
    assert last < 0.9 * first, (first, last)
    assert summary["steps"] == 20 and np.isfinite(summary["val_huber"])
    bundle = load_bundle(tmp_path / "model.safetensors")
    assert bundle.config.n_words == len(bundle.vocab)
    assert bundle.provenance["licence"].startswith("CC BY-NC 4.0")
    assert bundle.provenance["corpus_sha256"] == summary["corpus_sha256"]
    man = train.Corpus(corpus_dir).manifest
    np.testing.assert_allclose(bundle.mean_dir_vec, man["mean_dir_vec"], atol=1e-6)
    assert bundle.speakers == man["speakers"]


@pytest.mark.slow
def test_resume_gives_the_same_next_losses(corpus_dir, tmp_path):
    whole, part = tmp_path / "whole", tmp_path / "part"
    _run(corpus_dir, whole, 4)
    _run(corpus_dir, part, 2)
    _run(corpus_dir, part, 4, "--resume", str(part / "checkpoint.safetensors"))
    a, b = _losses(whole), _losses(part)
    assert [r["step"] for r in b] == [1, 2, 3, 4]
    for ra, rb in zip(a, b):
        for key in ("total", "huber", "gan", "disc", "kld", "diversity"):
            assert ra[key] == rb[key], (ra["step"], key)


@pytest.mark.slow
def test_resume_refuses_a_changed_setup(corpus_dir, tmp_path):
    _run(corpus_dir, tmp_path, 1)
    with pytest.raises(train.S2AGInputError, match="variant"):
        _run(corpus_dir, tmp_path, 2, "--variant", "no_mfcc",
             "--resume", str(tmp_path / "checkpoint.safetensors"))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["no_mfcc", "no_affective"])
def test_ablations_train(corpus_dir, tmp_path, variant):
    summary = _run(corpus_dir, tmp_path, 1, "--variant", variant, batch=4)
    assert summary["config"]["variant"] == variant
    assert load_bundle(tmp_path / "model.safetensors").config.variant == variant


@pytest.mark.slow
def test_select_best_snapshot_by_validation(corpus_dir, tmp_path):
    final = tmp_path / "chosen.safetensors"
    summary = _run(corpus_dir, tmp_path, 2, "--snapshot-steps", "1", "--select-best",
                   "--final", str(final), batch=4)
    scores = summary["selection"]["scores"]
    assert set(scores) == {"model.safetensors", "model_step1.safetensors",
                           "model_step2.safetensors"}
    chosen = load_bundle(final).provenance
    assert chosen["selected_from"] == min(scores, key=scores.get)


def test_wrist_speeds_are_the_joints_speeds():
    """The speed term's wrist speeds equal those of the joints forward kinematics gives."""
    torch = pytest.importorskip("torch")
    from model_runtime.skeleton import dir_vec_to_pose
    from model_runtime.training.step import wrist_speeds
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2, 6, 9, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    mean = d.mean(axis=(0, 1))
    got = wrist_speeds(torch.from_numpy((d - mean).reshape(2, 6, 27))).numpy()
    joints = dir_vec_to_pose(d.reshape(2, 6, 27).astype(np.float32))
    want = np.linalg.norm(np.diff(joints[..., (6, 9), :], axis=1), axis=-1)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_wrist_spreads_are_the_wrists_distance_from_their_window_mean():
    torch = pytest.importorskip("torch")
    from model_runtime.skeleton import dir_vec_to_pose
    from model_runtime.training.step import wrist_spreads
    rng = np.random.default_rng(1)
    d = rng.normal(size=(2, 6, 9, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    got = wrist_spreads(torch.from_numpy((d - 0.3).reshape(2, 6, 27))).numpy()
    joints = dir_vec_to_pose(d.reshape(2, 6, 27).astype(np.float32))[..., (6, 9), :]
    want = np.linalg.norm(joints - joints.mean(axis=1, keepdims=True), axis=-1).mean(axis=1)
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.parametrize("flag, weight, loss, arg", [
    ("--seed-follow", "4", "seed_huber", "seed_follow"),   # the seed frames' Huber
    ("--speed-match", "4", "speed", "speed_match"),        # the wrists' speed per frame
    ("--speed-level", "8", "speed_level", "speed_level"),  # each window's mean wrist speed
    ("--spread-level", "8", "spread_level", "spread_level"),  # each window's wrist spread
])
@pytest.mark.slow
def test_an_extra_loss_term_is_in_the_loss_and_falls(corpus_dir, tmp_path, flag, weight,
                                                      loss, arg):
    """Each of our extra terms: its loss starts equal with and without it (same start), the
    total is larger with it, the term falls further with it, and a resumed run may not
    change its weight."""
    plain, weighted = tmp_path / "plain", tmp_path / "weighted"
    _run(corpus_dir, plain, 12, batch=16)
    _run(corpus_dir, weighted, 12, flag, weight, batch=16)
    a, b = _losses(plain), _losses(weighted)
    assert a[0][loss] == pytest.approx(b[0][loss], rel=1e-6)
    assert a[0]["speed_level"] <= a[0]["speed"]  # a mean's difference is at most the frames'
    assert b[0]["total"] > a[0]["total"]          # the extra term is in the loss
    assert np.mean([r[loss] for r in b[-4:]]) < np.mean([r[loss] for r in a[-4:]])
    with pytest.raises(train.S2AGInputError, match=arg):
        _run(corpus_dir, plain, 13, "--resume", str(plain / "checkpoint.safetensors"),
             flag, weight, batch=16)


@pytest.mark.slow
def test_resume_appends_rows_that_fit_an_older_log(corpus_dir, tmp_path):
    _run(corpus_dir, tmp_path, 1)
    log = tmp_path / "train_log.csv"
    rows = list(csv.reader(open(log)))
    old = [r[:-4] for r in rows]   # as written before seed_huber, speed, speed_level, spread_level
    with open(log, "w", newline="") as f:
        csv.writer(f).writerows(old)
    _run(corpus_dir, tmp_path, 2, "--resume", str(tmp_path / "checkpoint.safetensors"))
    rows = list(csv.reader(open(log)))
    assert rows[0] == old[0] and "seed_huber" not in rows[0]
    assert {len(r) for r in rows} == {len(old[0])}


def test_previous_windows_finds_the_window_two_seconds_earlier():
    utt = np.array([0, 0, 0, 0, 1, 1, 1])
    start = np.array([0, 10, 30, 40, 0, 30, 60])
    assert train.previous_windows(utt, start, 30).tolist() == [-1, -1, 0, 1, -1, 4, 5]


@pytest.mark.slow
def test_self_seed_feeds_the_generators_own_end(corpus_dir, tmp_path):
    """Self-seeded rows get the generator's own last 4 frames of the earlier window as seed and
    a target ramping from that seed to the captured motion; other rows keep captured seeds."""
    from model_runtime.training.corpus.store import Corpus
    from model_runtime.synthesis import WindowGeometry
    data = train.WindowData(Corpus(corpus_dir), "train", "s2ag")
    idx = np.flatnonzero(data.previous >= 0)[:6]
    assert len(idx) == 6
    rows, prev = data.self_seed_rows(idx, 1.0, np.random.default_rng(0))
    assert rows.tolist() == list(range(6))
    assert data.self_seed_rows(idx, 0.0, np.random.default_rng(0)) is None
    cfg = _run(corpus_dir, tmp_path / "plain", 1)["config"]
    trainer = train.S2AGTrainer(train.preset("compact", n_words=cfg["n_words"],
                                             n_speakers=cfg["n_speakers"]))
    batch = data.batch(idx)
    prev3 = data.batch(data.previous[idx[:3]])
    train.torch.manual_seed(5)   # the generator draws its style noise
    seeded, target = trainer.self_seeded(batch, rows[:3], prev3)
    trainer.gen.eval()
    train.torch.manual_seed(5)
    with train.torch.no_grad():
        tail = trainer.gen(prev.pre_seq[:3], prev.words[:3], prev.audio[:3],
                           prev.speakers[:3])[0][:, -4:]
    assert train.torch.allclose(seeded.pre_seq[:3, :4, :-1], tail, atol=1e-6)
    assert train.torch.equal(seeded.pre_seq[3:], batch.pre_seq[3:])
    ramp = train.torch.tensor([0.2, 0.4, 0.6, 0.8]).view(1, -1, 1)   # synthesis' cross-fade
    assert WindowGeometry().blend[1][:, 0].tolist() == ramp.view(-1).tolist()
    assert train.torch.allclose(target[:3, :4], tail * (1 - ramp) + batch.target[:3, :4] * ramp,
                                atol=1e-6)
    assert train.torch.equal(target[:3, 4:], batch.target[:3, 4:])
    assert train.torch.equal(target[3:], batch.target[3:])
    trainer.glide = 8
    train.torch.manual_seed(5)
    seeded, glided = trainer.self_seeded(batch, rows[:3], prev3)
    assert train.torch.allclose(glided[:3], step.glided_target(tail, batch.target[:3], 8),
                                atol=1e-6)
    assert train.torch.equal(glided[3:], batch.target[3:])
    _run(corpus_dir, tmp_path / "self", 3, "--self-seed", "0.5", "--glide", "8")  # it trains


def test_glided_target_holds_the_seed_then_fades_onto_the_captured_motion():
    torch = train.torch
    gen = torch.Generator().manual_seed(0)
    captured = torch.cumsum(torch.randn(2, 34, 27, generator=gen) * 0.01, dim=1)
    seed = captured[:, :4] + 0.5                       # the generator stands 0.5 away
    t = step.glided_target(seed, captured, 10)
    assert t.shape == captured.shape
    assert torch.equal(t[:, :4], seed)                 # the seed frames hold the seed
    assert torch.allclose(t[:, 15:], captured[:, 15:])  # on the captured motion after 10
    offset = (t - captured)[0, 3:16, 0]
    assert torch.all(offset[1:] <= offset[:-1] + 1e-6)  # fades out without overshoot
    assert offset[1] > 0.45 and abs(float(offset[-1])) < 1e-6
    # no jump at the seed's end: the first glided step is about the captured step
    assert torch.allclose(t[:, 4] - t[:, 3], captured[:, 4] - captured[:, 3], atol=0.02)
