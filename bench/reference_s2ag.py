# SPDX-License-Identifier: GPL-3.0-or-later
"""The authors' S2AG generator as a timing reference for `bench_runtime.py --reference DIR`.

DIR is a checkout of UttaranB127/speech2affective_gestures (not part of this project; bring
your own). Their `net.multimodal_context_net_v2.PoseGenerator` is built at the paper's sizes
with random weights and run as their `Processor.render_clip` runs it: window by window under
`torch.no_grad`, each window's MFCC made by their `utils.common.get_mfcc_features`, its words
placed on the window's frames, the last 4 output frames seeding the next window. The K
samples share one batch, as ours do.

Shims, for imports and devices only: an empty `fasttext` module (their Vocab imports it; the
networks never use it), `Tensor.cuda` a no-op while their code runs (their affective
encoder moves tensors to the GPU unconditionally), and `get_mfcc_features` is read out of `utils/common.py` on its own, since
that file imports matplotlib, joblib and pymo at the top; librosa's `mfcc` is handed `y=`
as a keyword (librosa 0.10 and later refuse it positionally).
"""

from __future__ import annotations

import ast
import math
import sys
import types
from contextlib import contextmanager
from pathlib import Path

import numpy as np

SR = 16000
N_POSES, N_PRE, FPS = 34, 4, 15
PAPER_ARGS = dict(n_pre_poses=N_PRE, n_poses=N_POSES, input_context="both", hidden_size=300,
                  hidden_size_s2eg=300, n_layers=4, dropout_prob=0.3, freeze_wordembed=False,
                  wordembed_dim=300)


class ReferenceMissing(Exception):
    pass


def _mfcc_function(repo: Path):
    """Their get_mfcc_features, compiled alone from utils/common.py."""
    import librosa

    tree = ast.parse((repo / "utils" / "common.py").read_text())
    fn = next((n for n in tree.body if isinstance(n, ast.FunctionDef)
               and n.name == "get_mfcc_features"), None)
    if fn is None:
        raise ReferenceMissing(f"{repo}/utils/common.py has no get_mfcc_features")
    scope = {"np": np, "mfcc": lambda audio, sr, n_mfcc: librosa.feature.mfcc(
        y=audio, sr=sr, n_mfcc=n_mfcc)}
    exec(compile(ast.Module([fn], []), str(repo / "utils" / "common.py"), "exec"), scope)
    return scope["get_mfcc_features"]


@contextmanager
def _no_cuda():
    import torch

    cuda = torch.Tensor.cuda
    torch.Tensor.cuda = lambda self, *a, **kw: self
    try:
        yield
    finally:
        torch.Tensor.cuda = cuda


def load(repo, n_words: int, n_speakers: int = 8):
    """-> a callable run(wav16k, words, k) giving (k, frames, 27), or ReferenceMissing."""
    repo = Path(repo).resolve()
    if not (repo / "net" / "multimodal_context_net_v2.py").is_file():
        raise ReferenceMissing(f"{repo} is not a checkout of speech2affective_gestures "
                               "(no net/multimodal_context_net_v2.py)")
    import torch

    sys.modules.setdefault("fasttext", types.ModuleType("fasttext"))
    sys.path.insert(0, str(repo))
    try:
        from net.multimodal_context_net_v2 import PoseGenerator
        from utils.vocab import Vocab
    finally:
        sys.path.remove(str(repo))
    get_mfcc = _mfcc_function(repo)

    speakers = Vocab("vid", insert_default_tokens=False)
    for i in range(n_speakers):
        speakers.index_word(f"speaker{i}")
    torch.manual_seed(0)
    with _no_cuda():
        gen = PoseGenerator(types.SimpleNamespace(**PAPER_ARGS), pose_dim=27, n_words=n_words,
                            word_embed_size=300, word_embeddings=None,
                            mfcc_length=math.ceil(36267 / 512), num_mfcc=37,
                            time_steps=N_POSES, z_obj=speakers).eval()

    def run(wav, words, vocab, k: int = 1) -> np.ndarray:
        unit = N_POSES / FPS
        stride = (N_POSES - N_PRE) / FPS
        length = len(wav) / SR
        count = 1 if length < unit else math.ceil((length - unit) / stride) + 1
        n_audio = int(unit * SR)
        pre = torch.zeros(k, N_POSES, 28)
        speaker = torch.zeros(k, dtype=torch.long)
        pieces = []
        with torch.no_grad(), _no_cuda():
            for i in range(count):
                start = min(i * stride, length)
                end = min(start + unit, length)
                if start >= end:
                    continue
                a = math.floor(start / length * len(wav))
                chunk = wav[a:a + n_audio]
                chunk = np.pad(chunk, (0, n_audio - len(chunk)))
                mfcc = torch.from_numpy(get_mfcc(chunk, sr=SR, num_mfcc=14)).float()
                text = np.zeros(N_POSES)
                frame = (end - start) / N_POSES
                for w in words:
                    if start <= w.start < end:
                        text[max(0, int(np.floor((w.start - start) / frame)))] = \
                            vocab.index(w.word)
                text = torch.from_numpy(text).long()[None].expand(k, -1)
                out = gen(pre, text, mfcc[None].expand(k, -1, -1), speaker)[0]
                pre = torch.zeros_like(pre)
                pre[:, :N_PRE, :-1] = out[:, -N_PRE:]
                pre[:, :N_PRE, -1] = 1
                pieces.append(out.numpy())
        return np.concatenate(pieces, axis=1)

    return run
