# SPDX-License-Identifier: GPL-3.0-or-later
"""Run by tests/test_numpy2_engine.py under a torch-free numpy 2.x interpreter.

    numpy2_check.py BUNDLE INPUTS.npz OUT.npz
Loads the bundle, proves torch is absent and the runtime picks numpy, and runs the
generator on the given inputs plus a long synthesis of the bundled speech (its timed words).
"""

import importlib.util
import sys

import numpy as np

from model_runtime import backend
from model_runtime.engine_numpy import NumpyGenerator
from model_runtime.generate import ASSETS_DIR, Request, generate
from model_runtime.subtitles import read_text_file
from model_runtime.synthesis import Style
from model_runtime.weights import load_bundle


def main(bundle_path, inputs_path, out_path):
    assert importlib.util.find_spec("torch") is None, "torch must not be importable here"
    assert int(np.__version__.split(".")[0]) >= 2, np.__version__
    assert backend.engine_name() == "numpy"
    bundle = load_bundle(bundle_path)
    x = np.load(inputs_path)
    net = NumpyGenerator(bundle.config, bundle.generator)
    dir_vec = net.forward(x["pre_seq"], x["text"], x["audio"], x["vid"], x["eps"])[0]
    speech = ASSETS_DIR / "speech" / "austen_0870.wav"
    words = read_text_file(speech.with_suffix(".words.json"))   # timed: no aligner runs
    motion = generate(bundle, Request(speech, words, n_samples=2, style=Style(seed=4)))
    np.savez(out_path, dir_vec=dir_vec, long=motion.dir_vec, numpy=np.__version__)


if __name__ == "__main__":
    main(*sys.argv[1:4])
