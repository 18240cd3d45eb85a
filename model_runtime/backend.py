# SPDX-License-Identifier: GPL-3.0-or-later
"""Pick the inference engine: torch when importable, numpy otherwise.

Both engines expose the same three steps that long synthesis needs:
  prepare(words, audio)    every window's speech encoding at once
  style(speaker_ids)       speaker embedding -> (mu, log_var)
  decode(seed, prepared, z) one window for a batch of style samples
and take and return numpy arrays.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from .config import ModelConfig
from .engine_numpy import NumpyGenerator
from .errors import S2AGInputError

ENGINES = ("auto", "torch", "numpy")


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


def engine_name(prefer: str = "auto") -> str:
    """The engine `load_engine(..., prefer)` would use."""
    if prefer not in ENGINES:
        raise S2AGInputError(f"unknown engine {prefer!r}; use one of {', '.join(ENGINES)}")
    if prefer == "auto":
        return "torch" if torch_available() else "numpy"
    if prefer == "torch" and not torch_available():
        raise S2AGInputError("the torch engine was asked for but torch is not installed; "
                             "use the numpy engine or install torch")
    return prefer


class NumpyEngine:
    name = "numpy"

    def __init__(self, cfg: ModelConfig, tensors: dict):
        self.cfg = cfg
        self.net = NumpyGenerator(cfg, tensors)

    def prepare(self, words: np.ndarray, audio: np.ndarray) -> np.ndarray:
        return self.net.project_speech(self.net.encode_speech(words, audio))

    def style(self, speaker_ids) -> tuple[np.ndarray, np.ndarray]:
        return self.net.speaker_style(speaker_ids)

    def decode(self, seed: np.ndarray, prepared: np.ndarray, z: np.ndarray) -> np.ndarray:
        return self.net.decode(seed, prepared, z)


class TorchEngine:
    name = "torch"

    def __init__(self, cfg: ModelConfig, tensors: dict, device: str = "cpu"):
        import torch

        from .model_torch import PoseGenerator, load_tensors
        self.torch = torch
        self.cfg = cfg
        self.device = device
        self.net = load_tensors(PoseGenerator(cfg), tensors).to(device).eval()

    def _t(self, a, dtype=None):
        return self.torch.as_tensor(np.asarray(a), device=self.device, dtype=dtype)

    def prepare(self, words: np.ndarray, audio: np.ndarray):
        with self.torch.inference_mode():
            return self.net.encode_speech(self._t(words, self.torch.long),
                                          self._t(audio, self.torch.float32))

    def style(self, speaker_ids):
        with self.torch.inference_mode():
            mu, log_var = self.net.speaker_style(self._t(speaker_ids, self.torch.long))
        return mu.cpu().numpy(), log_var.cpu().numpy()

    def decode(self, seed, prepared, z):
        with self.torch.inference_mode():
            seed_t = self._t(seed, self.torch.float32)
            speech = prepared.expand(seed_t.shape[0], -1, -1)
            out = self.net.decode(seed_t, speech, self._t(z, self.torch.float32))
        return out.cpu().numpy()


def load_engine(cfg: ModelConfig, tensors: dict, prefer: str = "auto"):
    """An engine for these generator weights: torch when importable (or asked for), else numpy."""
    return TorchEngine(cfg, tensors) if engine_name(prefer) == "torch" else \
        NumpyEngine(cfg, tensors)
