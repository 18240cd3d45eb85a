# SPDX-License-Identifier: GPL-3.0-or-later
"""The one-call API and `make demo`'s module, on the bundled speech."""

import json

import numpy as np
import pytest

from model_runtime import demo
from model_runtime.errors import S2AGInputError
from model_runtime.generate import Request, generate, timed_words
from model_runtime.motion_io import load_motion, save_motion
from model_runtime.skeleton import TED_TO_BLENDER
from model_runtime.untrained import untrained_bundle


@pytest.fixture(scope="module")
def bundle():
    return untrained_bundle(demo.DEMO_TEXT.read_text(), seed=0)


def test_demo_writes_a_motion_file(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path), "--samples", "3", "--engine", "numpy"]) == 0
    printed = capsys.readouterr().out
    assert "demo_motion.npz" in printed and "3 style samples" in printed
    m = load_motion(tmp_path / "demo_motion.npz")
    assert m["dir_vec"].shape == (3, 107, 27)  # 7.1 s at 15 fps
    assert m["joints_ted"].shape == (3, 107, 10, 3)
    np.testing.assert_allclose(m["joints_blender"], m["joints_ted"] @ TED_TO_BLENDER.T, atol=1e-6)
    assert json.loads(str(m["info"]))["engine"] == "numpy"
    assert np.isfinite(m["dir_vec"]).all()


@pytest.mark.slow
def test_generate_from_plain_text_and_from_timed_words(bundle):
    words = json.loads((demo.DEMO_SPEECH.with_suffix(".words.json")).read_text())["words"]
    a = generate(bundle, Request(demo.DEMO_SPEECH, words, n_samples=2))
    b = generate(bundle, Request(demo.DEMO_SPEECH, demo.DEMO_TEXT.read_text(), n_samples=2))
    assert a.dir_vec.shape == b.dir_vec.shape == (2, 124, 27)
    assert not np.allclose(a.dir_vec, b.dir_vec)  # different word timings, different motion


def test_generate_rejects_missing_or_mismatched_text(bundle, tmp_path):
    with pytest.raises(S2AGInputError, match="no text"):
        generate(bundle, Request(demo.DEMO_SPEECH, "  ... "))
    with pytest.raises(S2AGInputError, match="after the speech ends"):
        timed_words([("late", 30.0, 30.5)], np.zeros(16000 * 7, np.float32))
    with pytest.raises(S2AGInputError):
        generate(bundle, Request(tmp_path / "missing.wav", "hello"))


@pytest.mark.slow
def test_motion_file_is_never_overwritten_silently(bundle, tmp_path):
    m = generate(bundle, Request(demo.DEMO_SPEECH, demo.DEMO_TEXT.read_text(), n_samples=1))
    path = save_motion(tmp_path / "take.npz", m)
    before = path.read_bytes()
    with pytest.raises(S2AGInputError, match="already exists"):
        save_motion(path, m)
    assert path.read_bytes() == before
    with pytest.raises(S2AGInputError, match="does not exist"):
        save_motion(tmp_path / "nope" / "take.npz", m)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.npz"]
