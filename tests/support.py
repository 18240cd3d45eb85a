# SPDX-License-Identifier: GPL-3.0-or-later
"""What the tests compare the runtime against and the runtime itself has no use for."""

import numpy as np

from model_runtime import audio, checkpoint_import
from model_runtime import engine_numpy as E
from model_runtime.bvh import ROOT_HEIGHT_CM, TED_TO_BVH
from model_runtime.skeleton import BONES, TED_BONE_LENGTHS


def resampling_filter(up: int, down: int) -> np.ndarray:
    """The full low-pass FIR (odd length, centred, gain `up`) `audio.to_16k` resamples by
    up / down with."""
    half = audio.RESAMPLE_HALF_TAPS * max(up, down)
    return audio._kernel(np.arange(-half, half + 1), up, down)


def ten_joint_positions(dir_vec: np.ndarray, lengths=TED_BONE_LENGTHS) -> np.ndarray:
    """(F, 10, 3) joint positions in the BVH file's frame and units (cm), root included,
    as a BVH reader should find them in `bvh.ten_joint_bvh_text`'s output."""
    d = np.asarray(dir_vec, np.float64).reshape(-1, 9, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True) @ TED_TO_BVH.T
    pos = np.zeros((len(d), 10, 3))
    pos[:, 0] = [0.0, ROOT_HEIGHT_CM, 0.0]
    for k, (a, b) in enumerate(BONES):
        pos[:, b] = pos[:, a] + d[:, k] * 100.0 * float(lengths[k])
    return pos


def allowed_globals() -> list:
    """The checkpoint unpickler's whitelist, as 'module.name' strings."""
    ci = checkpoint_import
    names = [*ci._ALLOWED_CALLABLES, *ci._ALLOWED_TYPES, *ci._ALLOWED_OBJECTS]
    return sorted(f"{m}.{n}" for m, n in names)


class NumpyDiscriminator:
    """Eval-mode AffDiscriminator or ConvDiscriminator, by config variant."""

    def __init__(self, cfg, tensors: dict):
        t = {k: np.asarray(v) for k, v in tensors.items()}
        self.cfg = cfg
        if not cfg.has_affective_encoder:
            self.pre = [E.conv1d_from(t, f"pre_conv.{i}") for i in (0, 3, 6)]
            self.pre_bn = [E.BatchNorm(t, f"pre_conv.{i}") for i in (1, 4)]
            self.aff_encoder = None
        else:
            self.aff_encoder = E.AffectiveEncoder(t)
        self.gru = E.GRU(t, "gru", cfg.disc_gru_layers, cfg.disc_gru_hidden)
        self.out = E.Linear(t, "out")
        self.out2 = E.Linear(t, "out2")

    def __call__(self, poses: np.ndarray) -> np.ndarray:  # (B, 34, 27) -> (B, 1)
        poses = E._f(poses)
        if self.aff_encoder is None:
            x = poses.transpose(0, 2, 1)
            for conv, bn in zip(self.pre[:2], self.pre_bn):
                x = bn(conv(x))  # GTC's LeakyReLU(True) has slope 1: an identity
            feat = self.pre[2](x).transpose(0, 2, 1)
        else:
            feat = self.aff_encoder(poses)
        h = self.gru(feat)
        hid = self.cfg.disc_gru_hidden
        logits = self.out2(self.out(h[..., :hid] + h[..., hid:])[..., 0])
        return E.F32(0.5) * np.tanh(E.F32(0.5) * logits) + E.F32(0.5)
