# SPDX-License-Identifier: GPL-3.0-or-later
"""The corpus windows and utterances of one split, read through `corpus.store.Corpus`.

Per window (see corpus/store.py): `target` (N, 34, 27) directions minus the corpus mean,
`words` (N, 34), `mfcc` (N, 37, 71), `wave_start` into the corpus wave, `speaker`,
`utterance`, `start_frame`. Per utterance (whole clips, for beat consistency and the plot):
its 16 kHz speech, timed words and ground-truth directions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..corpus.store import Corpus
from ...timing import WINDOW_SAMPLES
from ...errors import S2AGInputError

PER_WINDOW = ("target", "words", "mfcc", "wave_start", "speaker", "utterance", "start_frame")


@dataclass
class EvalData:
    """Windows of one split (arrays share the first axis) and its utterance ids."""

    target: np.ndarray                # (N, 34, 27) float32, minus `mean_dir_vec`
    words: np.ndarray                 # (N, 34) int64
    mfcc: np.ndarray                  # (N, 37, 71) float32
    mean_dir_vec: np.ndarray          # (27,) float32
    vocab: list                       # corpus word id -> word
    wave_start: np.ndarray | None = None
    speaker: np.ndarray | None = None
    utterance: np.ndarray | None = None
    start_frame: np.ndarray | None = None
    corpus: Corpus | None = field(default=None, repr=False)
    utterance_ids: list = field(default_factory=list)
    split: str = ""

    def __len__(self) -> int:
        return len(self.target)

    @property
    def dir_vec(self) -> np.ndarray:
        """Absolute direction vectors (N, 34, 27)."""
        return self.target + self.mean_dir_vec

    def wave_windows(self, index) -> np.ndarray:
        """(B, 36266) float32 raw-wave encoder inputs of the chosen windows."""
        if self.corpus is None or self.wave_start is None:
            raise S2AGInputError("these windows carry no raw wave (a raw-wave model needs it)")
        wave = self.corpus.wave()   # read once per corpus, cached there
        starts = self.wave_start[np.asarray(index)]
        return np.stack([wave[s:s + WINDOW_SAMPLES] for s in starts]).astype(np.float32) / 32768

    def utterance_clip(self, uid: int) -> dict:
        """wav16k (float32), words [(word, start, end)], dir_vec (F, 27) of one utterance."""
        if self.corpus is None:
            raise S2AGInputError("these windows come without their corpus' utterances")
        return self.corpus.utterance(uid)


def load_split(corpus_dir, split: str, corpus: Corpus | None = None) -> EvalData:
    """All windows of `split` and the ids of its utterances that have windows."""
    corpus = corpus or Corpus(corpus_dir)
    if split not in corpus.splits:
        raise S2AGInputError(f"the corpus at '{corpus.root}' has no split {split!r}; its "
                             f"splits are {corpus.splits}")
    w = corpus.windows(split, PER_WINDOW)
    if len(w["target"]) == 0:
        raise S2AGInputError(f"split {split!r} of '{corpus.root}' has no windows")
    with_windows = set(np.unique(w["utterance"]).tolist())
    utterances = [int(u["id"]) for u in corpus.utterances()
                  if u.get("split") == split and int(u["id"]) in with_windows]
    return EvalData(
        target=w["target"].astype(np.float32), words=w["words"].astype(np.int64),
        mfcc=w["mfcc"].astype(np.float32), mean_dir_vec=corpus.mean_dir_vec,
        vocab=list(corpus.vocab), wave_start=w["wave_start"].astype(np.int64),
        speaker=w["speaker"].astype(np.int64), utterance=w["utterance"].astype(np.int64),
        start_frame=w["start_frame"].astype(np.int64), corpus=corpus,
        utterance_ids=utterances, split=split)
