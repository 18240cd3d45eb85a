# SPDX-License-Identifier: GPL-3.0-or-later
"""A model describes its own clock: a 30 fps model synthesises, keys at any scene rate and
writes its BVH at 30 fps; files written before the config held a clock load with 15 fps."""

import numpy as np
import pytest
from test_retarget import MAPPING, humanoid

from model_runtime import backend, bvh, retarget, synthesis, take_keys
from model_runtime.config import ModelConfig, preset
from model_runtime.generate import ASSETS_DIR, Request, generate
from model_runtime.text import read_transcript

SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"


def test_a_config_written_without_a_clock_loads_with_the_reference_clock():
    old = preset("compact").to_dict()
    for key in ("fps", "n_poses", "n_pre_poses"):
        del old[key]
    cfg = ModelConfig.from_dict(old)
    assert (cfg.fps, cfg.n_poses, cfg.n_pre_poses) == (15, 34, 4)
    g = synthesis.WindowGeometry.of(cfg)
    assert (g.unit_s, g.stride_s, g.samples) == (34 / 15, 2.0, 36266)


def test_variants_are_described_by_what_they_have():
    assert not preset("compact").hears_waveform and preset("compact").has_affective_encoder
    raw = preset("compact", variant="no_mfcc")
    assert raw.hears_waveform and raw.audio_input == "waveform" and raw.has_affective_encoder
    assert not preset("compact", variant="no_affective").has_affective_encoder


@pytest.fixture(scope="module")
def motion_30fps():
    pytest.importorskip("torch")
    from model_runtime.untrained import untrained_bundle
    text = read_transcript(ASSETS_DIR / "speech" / "austen_0870.txt")
    # the same 2.27 s window (71 MFCC frames) as 68 frames at 30 fps, 8 of them seeded
    bundle = untrained_bundle(text, seed=0, fps=30, n_poses=68, n_pre_poses=8)
    engine = backend.load_engine(bundle.config, bundle.generator, "numpy")
    return bundle, generate(bundle, Request(SPEECH, text, n_samples=2), engine=engine)


def test_a_30_fps_model_synthesises_at_30_fps(motion_30fps):
    bundle, motion = motion_30fps
    seconds = 7.1
    assert motion.fps == 30
    assert motion.audio_frames == int(np.ceil(seconds * 30))
    assert motion.dir_vec.shape[1] == 60 * motion.n_windows + 8   # stride 60, 8 seed frames


@pytest.mark.parametrize("rate", [24.0, 60.0])
def test_a_30_fps_take_is_keyed_at_the_scene_rate(motion_30fps, rate):
    bundle, motion = motion_30fps
    rig = humanoid("A")
    frame = retarget.character_frame(rig, MAPPING)
    base = {b: retarget.IDENTITY for b in MAPPING.values()}
    takes = dict(take_keys.solve_takes(rig, MAPPING, frame, base, motion.trimmed(),
                                       bundle.mean_dir_vec, take_keys.Shaping(), rate,
                                       motion.fps))
    n = take_keys.key_count(motion.audio_frames, rate, 30)
    assert set(takes) == {0, 1}
    assert all(len(q) == n for q in takes[0].values())
    assert (n - 1) / rate >= (motion.audio_frames - 1) / 30 - 1e-9 > (n - 2) / rate


def test_a_30_fps_take_writes_a_30_fps_bvh(motion_30fps, tmp_path):
    bundle, motion = motion_30fps
    text = take_keys.take_bvh_text(motion, bundle.mean_dir_vec, take_keys.Shaping(), 1)
    read = bvh.read_bvh(bvh.write_text(tmp_path / "take.bvh", text))
    assert read.frame_time == pytest.approx(1 / 30)
    assert len(read.frames) == motion.audio_frames
