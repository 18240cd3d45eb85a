# SPDX-License-Identifier: GPL-3.0-or-later
"""The numpy engine on numpy 2.x without torch equals the torch model (Blender 5.1+ ships numpy 2)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from model_runtime import backend
from model_runtime.config import tcn_aliases
from model_runtime.generate import ASSETS_DIR, Request, generate
from model_runtime.subtitles import read_text_file
from model_runtime.synthesis import Style
from model_runtime.untrained import untrained_bundle
from model_runtime.weights import ModelBundle, save_bundle

REPO = Path(__file__).resolve().parents[1]
NP2_PYTHON = REPO / ".venv-numpy2" / "bin" / "python"


def _run_numpy2(bundle_path, inputs, tmp_path):
    if not NP2_PYTHON.exists():
        pytest.fail(f"{NP2_PYTHON} is missing: run `make venv` (it builds the numpy 2 venv)")
    np.savez(tmp_path / "inputs.npz", **inputs)
    out = tmp_path / "out.npz"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    subprocess.run([str(NP2_PYTHON), str(REPO / "tests" / "numpy2_check.py"), str(bundle_path),
                    str(tmp_path / "inputs.npz"), str(out)], check=True, env=env, cwd=tmp_path,
                   timeout=300)
    return np.load(out)


def _torch_forward(bundle, inputs):
    from model_runtime.model_torch import PoseGenerator, load_tensors
    gen = load_tensors(PoseGenerator(bundle.config), bundle.generator).eval()
    with torch.no_grad():
        return gen(*(torch.from_numpy(inputs[k]) for k in ("pre_seq", "text", "audio", "vid")),
                   eps=torch.from_numpy(inputs["eps"]))[0].numpy()


@pytest.mark.slow
def test_reference_fixture_on_numpy2(reference_dir, tmp_path):
    fx = np.load(reference_dir / "s2ag_parity.npz")
    base = untrained_bundle(preset_name="paper")
    aliases = tcn_aliases(base.config)
    gen = {k[6:]: fx[k] for k in fx.files if k.startswith("param/") and k[6:] not in aliases}
    cfg = base.config.replace(n_words=20, n_speakers=5)
    bundle = ModelBundle(cfg, gen, None, ["<PAD>", "<SOS>", "<EOS>", "<UNK>"]
                         + [f"w{i}" for i in range(16)], [f"s{i}" for i in range(5)],
                         base.mean_dir_vec, base.mean_pose, base.skeleton, {"source": "fixture"})
    path = save_bundle(bundle, tmp_path / "fixture.safetensors")
    inputs = {"pre_seq": fx["in/pre_seq"], "text": fx["in/text"], "audio": fx["in/mfcc"],
              "vid": fx["in/vid_indices"], "eps": fx["in/eps"]}
    got = _run_numpy2(path, inputs, tmp_path)
    assert str(got["numpy"]).startswith("2.")
    assert np.abs(got["dir_vec"] - fx["out/dir_vec"]).max() <= 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "compact"])
def test_random_inputs_and_long_speech_on_numpy2(name, tmp_path):
    text = (ASSETS_DIR / "speech" / "austen_0870.txt").read_text()
    bundle = untrained_bundle(text, seed=3, preset_name=name)
    path = save_bundle(bundle, tmp_path / "b.safetensors")
    rng = np.random.default_rng(0)
    pre = np.zeros((3, 34, 28), np.float32)
    pre[:, :4, :27] = rng.normal(0, 0.3, (3, 4, 27))
    pre[:, :4, 27] = 1
    inputs = {"pre_seq": pre, "text": rng.integers(0, bundle.config.n_words, (3, 34)),
              "audio": rng.normal(0, 0.05, (3, 37, 71)).astype(np.float32),
              "vid": rng.integers(0, 5, 3), "eps": rng.normal(size=(3, 16)).astype(np.float32)}
    got = _run_numpy2(path, inputs, tmp_path)
    assert np.abs(got["dir_vec"] - _torch_forward(bundle, inputs)).max() <= 1e-5
    engine = backend.TorchEngine(bundle.config, bundle.generator)
    # Both sides get the speech's timed words (as numpy2_check.py does), so no aligner runs:
    # the numpy 2 venv stands for the engine alone and has no pocketsphinx (Blender 5.1+ gets
    # it from the full build's bundled wheel, tests/test_builds.py), so untimed text would be
    # aligned by the energy aligner there and by pocketsphinx here.
    speech = ASSETS_DIR / "speech" / "austen_0870.wav"
    want = generate(bundle, Request(speech, read_text_file(speech.with_suffix(".words.json")),
                                    n_samples=2, style=Style(seed=4)), engine=engine)
    assert np.abs(got["long"] - want.dir_vec).max() <= 1e-5
    assert sys.modules.get("torch") is not None  # this side did use torch
