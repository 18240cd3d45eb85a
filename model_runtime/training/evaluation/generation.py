# SPDX-License-Identifier: GPL-3.0-or-later
"""Model outputs for corpus data, through the runtime (weights.load_bundle +
backend.load_engine).

  window_outputs    every corpus window on its own, seeded with its 4 ground-truth frames
                    (constraint bit set), batched over windows - the reference's
                    evaluate_testset protocol. The style id is random per window and the
                    style noise is sampled, as the reference does at test time. MAJE, MAD and
                    FGD use these.
  style_samples     K samples per window with one style and the noise scaled by `variation`
                    (synthesis.Style semantics), for the style diversity.
  utterance_motion  a whole held-out utterance through synthesis.synthesize (the add-on's
                    long-speech path: 30-frame steps, previous-window seeding, cross-fades),
                    window 0 seeded with the utterance's first 4 ground-truth frames. Beat
                    consistency and the plot use these: BEAT scores clip-long motion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ... import synthesis
from ...backend import load_engine
from ...errors import S2AGInputError
from ...synthesis import Style
from ...timing import N_SEED
from ...text import Vocab
from ...weights import load_bundle
from .data import EvalData

BATCH = 256


class RuntimeModel:
    """A weights file, its engine, and the mapping from corpus inputs to its inputs."""

    def __init__(self, path, engine: str = "auto"):
        self.path = Path(path)
        self.bundle = load_bundle(path)
        self.cfg = self.bundle.config
        self.engine = load_engine(self.cfg, self.bundle.generator, engine)
        self.mean = np.asarray(self.bundle.mean_dir_vec, np.float32)
        self.vocab = Vocab.from_list(self.bundle.vocab)

    @property
    def variant(self) -> str:
        return self.cfg.variant

    def audio_input(self, data: EvalData, index) -> np.ndarray:
        return data.wave_windows(index) if self.variant == "no_mfcc" else data.mfcc[index]

    def word_ids(self, data: EvalData, index) -> np.ndarray:
        """Corpus word ids in this model's vocabulary (identity when the two agree)."""
        words = data.words[index]
        if data.vocab == list(self.bundle.vocab):
            return words
        table = np.array([i if i < 4 else self.vocab.index(w) for i, w in enumerate(data.vocab)])
        return table[words]

    def seed(self, data: EvalData, index) -> np.ndarray:
        """(B, 34, 28) inputs with the ground-truth first 4 frames, relative to our mean."""
        seq = np.zeros((len(index), data.target.shape[1], 28), np.float32)
        seq[:, :N_SEED, :27] = data.target[index, :N_SEED] + data.mean_dir_vec - self.mean
        seq[:, :N_SEED, 27] = 1.0
        return seq

    def style(self, speakers, eps, variation: float = 1.0) -> np.ndarray:
        mu, log_var = self.engine.style(np.asarray(speakers))
        return (mu + variation * eps * np.exp(0.5 * log_var)).astype(np.float32)

    def prepare(self, data: EvalData, index):
        return self.engine.prepare(self.word_ids(data, index), self.audio_input(data, index))


def _draws(n_speakers: int, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.integers(0, n_speakers, n), rng.standard_normal((n, 16)).astype(np.float32)


def window_outputs(model: RuntimeModel, data: EvalData, seed: int = 0,
                   batch: int = BATCH) -> np.ndarray:
    """(N, 34, 27) absolute direction vectors, one ground-truth-seeded window at a time."""
    speakers, eps = _draws(model.cfg.n_speakers, len(data), seed)
    out = np.empty_like(data.target)
    for i in range(0, len(data), batch):
        idx = np.arange(i, min(i + batch, len(data)))
        z = model.style(speakers[idx], eps[idx])
        out[idx] = model.engine.decode(model.seed(data, idx), model.prepare(data, idx), z)
    return out + model.mean


def style_samples(model: RuntimeModel, data: EvalData, index, k: int = 5,
                  variation: float = 1.0, seed: int = 0, batch: int = BATCH) -> np.ndarray:
    """(n, K, 34, 27) absolute direction vectors: K noise draws of one style per window."""
    index = np.asarray(index)
    speakers, _ = _draws(model.cfg.n_speakers, len(index), seed)
    eps = np.random.default_rng([seed, 1]).standard_normal((k, len(index), 16))
    eps = eps.astype(np.float32)
    out = np.empty((len(index), k) + data.target.shape[1:], np.float32)
    step = max(1, batch // k)
    for i in range(0, len(index), step):
        rows = np.arange(i, min(i + step, len(index)))
        prepared, seq = model.prepare(data, index[rows]), model.seed(data, index[rows])
        # one decode for all K samples: the speech encoding is computed once and tiled
        z = np.concatenate([model.style(speakers[rows], eps[j, rows], variation)
                            for j in range(k)])
        raw = model.engine.decode(np.tile(seq, (k, 1, 1)), _tile(prepared, k), z)
        out[rows] = raw.reshape(k, len(rows), *raw.shape[1:]).transpose(1, 0, 2, 3)
    return out + model.mean


def _tile(prepared, k: int):
    """Repeat an engine's prepared speech k times along the batch (numpy or torch)."""
    if isinstance(prepared, np.ndarray):
        return np.tile(prepared, (k, 1, 1))
    return prepared.repeat(k, 1, 1)


def utterance_motion(model: RuntimeModel, clip: dict, speaker: int, seed: int) -> np.ndarray:
    """(frames, 27) absolute directions for a whole utterance, as the add-on generates it."""
    if len(clip["dir_vec"]) < N_SEED:
        raise S2AGInputError(f"utterance {clip.get('id')} is shorter than the 4 seed frames")
    motion = synthesis.synthesize(
        model.engine, clip["wav16k"], clip["words"], model.vocab, model.mean, n_samples=1,
        style=Style(speaker=int(speaker), seed=int(seed)), seed_pose=clip["dir_vec"][:N_SEED])
    return motion.trimmed()[0]
