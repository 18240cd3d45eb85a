# SPDX-License-Identifier: GPL-3.0-or-later
"""Long-speech windowing, seeding and blending against the reference's render_clip run."""

import json

import numpy as np
import pytest
import torch

from model_runtime import backend, synthesis, timing
from model_runtime.config import preset
from model_runtime.errors import S2AGInputError
from model_runtime.model_torch import PoseGenerator, canonical_tensors
from model_runtime.skeleton import TED_MEAN_DIR_VEC, dir_vec_to_pose
from model_runtime.synthesis import Style, plan_windows, synthesize
from model_runtime.text import Vocab


class RecordingEngine:
    """Stands in for the generator like the fixture's stub: returns the recorded outputs."""

    def __init__(self, outputs, variant="s2ag"):
        self.cfg = preset("paper", variant=variant)
        self.outputs = outputs
        self.seeds, self.audio, self.text = [], [], []

    def prepare(self, words, audio):
        self.text.extend(words)
        self.audio.extend(audio)
        return np.arange(len(words))

    def style(self, ids):
        return np.zeros((len(ids), 16), np.float32), np.zeros((len(ids), 16), np.float32)

    def decode(self, seed, prepared, z):
        self.seeds.append(seed[0].copy())
        return self.outputs[len(self.seeds) - 1][None].repeat(len(seed), 0)


@pytest.fixture(scope="module")
def long_ref(reference_dir):
    d = np.load(reference_dir / "long_synthesis_reference.npz")
    meta = json.loads((reference_dir / "long_synthesis_reference.json").read_text())
    return {k: d[k] for k in d.files}, meta


def test_window_plan_matches_reference(long_ref):
    ref, meta = long_ref
    windows = plan_windows(len(ref["clip_audio"]))
    assert len(windows) == meta["example"]["n_windows"]
    for w, want in zip(windows, meta["example"]["per_window"]):
        assert w.start_s == pytest.approx(want["start_time"], abs=1e-12)
        assert w.end_s == pytest.approx(want["end_time"], abs=1e-12)
        assert w.audio_start == want["audio_start"]
    assert timing.WINDOW_SAMPLES == meta["constants"]["audio_sample_length"]


@pytest.mark.parametrize("variant,outputs,blended,audio_key", [
    ("s2ag", "fake_window_outputs", "blended_dir_vec", "window_mfcc"),
    ("no_mfcc", "trimodal_fake_window_outputs", "trimodal_blended_dir_vec", "trimodal_window_audio"),
])
def test_seeding_blending_and_audio_match_reference(long_ref, variant, outputs, blended, audio_key):
    ref, meta = long_ref
    engine = RecordingEngine(ref[outputs], variant)
    seed_pose = ref["target_dir_vec"][:4] + TED_MEAN_DIR_VEC
    motion = synthesize(engine, ref["clip_audio"], [], Vocab(), TED_MEAN_DIR_VEC,
                        n_samples=2, seed_pose=seed_pose)
    n = meta["example"]["n_output_frames"]
    assert motion.dir_vec.shape == (2, n, 27)
    np.testing.assert_allclose(motion.dir_vec[0] - TED_MEAN_DIR_VEC, ref[blended], atol=2e-7)
    np.testing.assert_array_equal(motion.dir_vec[0], motion.dir_vec[1])
    for k in (1, 2):  # window k is seeded with window k - 1's raw last frames, bit set
        np.testing.assert_array_equal(engine.seeds[k][:4, :27], ref[outputs][k - 1][-4:])
        assert (engine.seeds[k][:4, 27] == 1).all() and not engine.seeds[k][4:].any()
    got_audio = np.stack(engine.audio)
    scale = np.abs(ref[audio_key]).max()
    assert np.abs(got_audio - ref[audio_key]).max() <= 1e-5 * scale
    if variant == "s2ag":
        np.testing.assert_allclose(np.stack(engine.seeds), ref["window_pre_seq"], atol=1e-6)
        np.testing.assert_allclose(motion.dir_vec[0], ref["blended_dir_vec_plus_mean"], atol=1e-6)
        poses = dir_vec_to_pose(motion.dir_vec[0], normalize=False)
        np.testing.assert_allclose(poses, ref["out_poses"], atol=1e-6)


def test_mean_pose_seed_when_no_pose_given(long_ref):
    ref, _ = long_ref
    engine = RecordingEngine(ref["fake_window_outputs"])
    synthesize(engine, ref["clip_audio"], [], Vocab(), TED_MEAN_DIR_VEC)
    assert not engine.seeds[0].any()  # zero offsets and bit 0


@pytest.fixture(scope="module")
def engines():
    torch.manual_seed(0)
    cfg = preset("compact", n_words=30, n_speakers=4)
    tensors = canonical_tensors(PoseGenerator(cfg).eval())
    return backend.NumpyEngine(cfg, tensors), backend.TorchEngine(cfg, tensors)


def _speech(seconds, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 16000)) / 16000
    return (0.3 * np.sin(2 * np.pi * 180 * t) * (1 + np.sin(2 * np.pi * 3 * t))
            + 0.02 * rng.standard_normal(t.size)).astype(np.float32)


def _words(vocab_size=30, seconds=9.0):
    return [(f"w{i % 20}", 0.3 * i, 0.3 * i + 0.25) for i in range(int(seconds / 0.3))]


@pytest.mark.slow
def test_engines_agree_on_long_speech(engines):
    np_engine, torch_engine = engines
    vocab = Vocab.from_words(f"w{i}" for i in range(20))
    wav, words = _speech(9.0), _words()
    args = dict(n_samples=3, style=Style(speaker=2, seed=5))
    a = synthesize(np_engine, wav, words, vocab, TED_MEAN_DIR_VEC, **args)
    b = synthesize(torch_engine, wav, words, vocab, TED_MEAN_DIR_VEC, **args)
    assert a.n_windows == 5 and a.dir_vec.shape == (3, 154, 27)
    assert a.audio_frames == 135
    assert np.abs(a.dir_vec - b.dir_vec).max() <= 1e-5


def test_same_seed_same_motion_and_samples_independent_of_k(engines):
    engine = engines[0]
    vocab = Vocab.from_words(f"w{i}" for i in range(20))
    wav, words = _speech(5.0), _words(seconds=5.0)
    run = lambda k, **kw: synthesize(engine, wav, words, vocab, TED_MEAN_DIR_VEC,  # noqa: E731
                                     n_samples=k, style=Style(speaker=1, **kw)).dir_vec
    eight = run(8, seed=3)
    np.testing.assert_array_equal(eight, run(8, seed=3))
    np.testing.assert_allclose(eight[:2], run(2, seed=3), atol=1e-6)
    assert np.abs(eight - run(8, seed=4)).max() > 1e-3
    assert np.abs(eight[0] - eight[1]).max() > 1e-3  # samples differ
    still = run(4, seed=3, variation=0.0)
    np.testing.assert_allclose(still, still[:1].repeat(4, 0), atol=1e-6)  # variation 0: the mean


def test_style_point_and_seed_pose(engines):
    engine = engines[0]
    vocab = Vocab()
    wav = _speech(3.0)
    z = np.linspace(-1, 1, 16)
    point = Style(z=z, variation=0.0)
    a = synthesize(engine, wav, [], vocab, TED_MEAN_DIR_VEC, n_samples=2, style=point)
    np.testing.assert_allclose(a.dir_vec[0], a.dir_vec[1], atol=1e-6)  # exactly the point
    around = synthesize(engine, wav, [], vocab, TED_MEAN_DIR_VEC, n_samples=2, style=Style(z=z))
    assert np.abs(around.dir_vec[0] - around.dir_vec[1]).max() > 1e-4  # samples around it
    pose = TED_MEAN_DIR_VEC + 0.2
    b = synthesize(engine, wav, [], vocab, TED_MEAN_DIR_VEC, style=point, seed_pose=pose)
    assert np.abs(a.dir_vec[0] - b.dir_vec[0]).max() > 1e-4


def test_bad_requests_are_refused(engines):
    engine = engines[0]
    with pytest.raises(S2AGInputError, match="empty"):
        synthesize(engine, np.zeros(0, np.float32), [], Vocab(), TED_MEAN_DIR_VEC)
    with pytest.raises(S2AGInputError, match="speaker style 9"):
        synthesize(engine, _speech(1.0), [], Vocab(), TED_MEAN_DIR_VEC, style=Style(speaker=9))
    with pytest.raises(S2AGInputError, match="at least 1"):
        synthesize(engine, _speech(1.0), [], Vocab(), TED_MEAN_DIR_VEC, n_samples=0)
    with pytest.raises(S2AGInputError, match="seed pose"):
        synthesize(engine, _speech(1.0), [], Vocab(), TED_MEAN_DIR_VEC, seed_pose=np.ones(5))


def test_backend_choice():
    assert backend.engine_name() == "torch"  # torch is installed in the test environment
    assert backend.engine_name("numpy") == "numpy"
    with pytest.raises(S2AGInputError, match="unknown engine"):
        backend.engine_name("jax")


def test_the_window_length_comes_from_the_model():
    """Weights with 40-frame windows and 6 seed frames synthesise windows of their own size;
    weights whose MFCC encoder does not fit their window are refused with a clear message."""
    from model_runtime import mfcc
    torch.manual_seed(1)
    frames = mfcc.frame_count(timing.window_samples(40))
    cfg = preset("compact", n_words=30, n_speakers=2, n_poses=40, n_pre_poses=6,
                 mfcc_frames=frames)
    engine = backend.NumpyEngine(cfg, canonical_tensors(PoseGenerator(cfg).eval()))
    vocab = Vocab.from_words([f"w{i}" for i in range(20)])
    motion = synthesize(engine, _speech(7.0), _words(seconds=7.0), vocab, TED_MEAN_DIR_VEC)
    windows = synthesis.plan_windows(7 * 16000, geometry=synthesis.WindowGeometry(40, 6))
    assert motion.n_windows == len(windows) == 3           # every 34 frames (2.27 s)
    assert motion.dir_vec.shape == (1, 34 * 3 + 6, 27)
    assert np.isfinite(motion.dir_vec).all()
    with pytest.raises(S2AGInputError, match="MFCC frames a window"):
        synthesis.WindowGeometry.of(cfg.replace(mfcc_frames=71))
    with pytest.raises(S2AGInputError, match="seed must be shorter"):
        synthesis.WindowGeometry.of(cfg.replace(n_pre_poses=40))
