# SPDX-License-Identifier: GPL-3.0-or-later
"""An untrained compact model from a fixed seed, for demos and tests before weights exist.

Needs torch (for PyTorch's default initialisation); the result is plain data.
"""

from __future__ import annotations

from .config import preset
from .skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE, convention
from .text import Vocab, tokenize
from .weights import ModelBundle


def untrained_bundle(text: str = "", seed: int = 0, n_speakers: int = 5,
                     preset_name: str = "compact", **config) -> ModelBundle:
    """`config`: changes to the preset (a frame rate, a window, a variant)."""
    import torch

    from .model_torch import PoseGenerator, build_discriminator, canonical_tensors
    vocab = Vocab.from_words(tokenize(text))
    cfg = preset(preset_name, n_words=len(vocab), n_speakers=n_speakers, **config)
    torch.manual_seed(seed)
    gen, disc = PoseGenerator(cfg).eval(), build_discriminator(cfg).eval()
    return ModelBundle(
        config=cfg, generator=canonical_tensors(gen), discriminator=canonical_tensors(disc),
        vocab=vocab.to_list(), speakers=[f"untrained style {i}" for i in range(n_speakers)],
        mean_dir_vec=TED_MEAN_DIR_VEC.copy(), mean_pose=TED_MEAN_POSE.copy(),
        skeleton=convention(), provenance={"source": f"untrained, torch seed {seed}"})
