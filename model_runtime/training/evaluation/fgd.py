# SPDX-License-Identifier: GPL-3.0-or-later
"""Frechet Gesture Distance with GTC's pose autoencoder, trained on our corpus motion.

The network is GTC's `EmbeddingNet` in 'pose' mode (scripts/model/embedding_net.py at commit
f81004c): `PoseEncoderConv` (lines 42-82) and `PoseDecoderConv` (lines 165-217) for 34-frame
windows of 27 direction values minus the mean direction vector. Parameter names match the
reference's state dict, so its layout can be compared key for key.

    encoder  Conv1d 27->32 (k3), 32->64 (k3), 64->64 (k4, stride 2), each + BatchNorm +
             LeakyReLU(0.2); Conv1d 64->32 (k3): 32 x 12 = 384 values;
             Linear 384->256, BN, LeakyReLU(True), 256->128, BN, LeakyReLU(True), 128->32;
             fc_mu and fc_logvar 32->32. The FGD feature is fc_mu's output (the evaluator
             encodes with variational_encoding=False).
    decoder  Linear 32->64, BN, LeakyReLU(True), 64->136 -> (4, 34); ConvTranspose1d 4->32
             (k3), BN, LeakyReLU(0.2), ConvTranspose1d 32->32 (k3), BN, LeakyReLU(0.2),
             Conv1d 32->32 (k3), Conv1d 32->27 (k3) -> (34, 27).

LeakyReLU(True) in the reference means negative_slope = 1.0 (an identity); kept as written.

Training as scripts/train_feature_extractor.py (lines 54-96, 131): a plain autoencoder
(no KLD), loss = sum over the batch of [mean L1(recon, x) + mean L1 of their frame-to-frame
differences], Adam lr 5e-4, betas (0.5, 0.999), batch 128; the data augmentation of
data_loader/h36m_loader.py (lines 49-60): Gaussian noise on the joint positions (variance
0.002 for 20 % of the windows, else 0.0001), then back to unit directions. The reference
trains on Human3.6M; the issue asks for our corpus motion, so that is what `train` uses.

FGD (scripts/model/embedding_space_evaluator.py, lines 74-156): the Frechet distance
between Gaussians fitted (np.mean, np.cov) to the features of generated and real windows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ...errors import S2AGInputError
from ...skeleton import POSE_DIM, dir_vec_to_pose, pose_to_dir_vec
from ...timing import N_POSES
from ...weights import read_safetensors, write_safetensors

FORMAT_NAME = "s2ag-fgd-net"
FORMAT_VERSION = 1
N_FRAMES = N_POSES
FEATURE_DIM = 32
PREFIX = "fgd/"


# --------------------------------------------------------------------------- Frechet distance

def sqrtm_psd(a: np.ndarray) -> np.ndarray:
    """Square root of a symmetric positive semi-definite matrix by eigendecomposition.

    Tiny negative eigenvalues (round-off) are clipped to 0, so the result is always real.
    """
    a = np.asarray(a, np.float64)
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_from_moments(mu1, sigma1, mu2, sigma2) -> float:
    """|mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2)).

    tr (S1 S2)^(1/2) = tr (S1^(1/2) S2 S1^(1/2))^(1/2), a symmetric PSD matrix, so no complex
    square root of a non-symmetric product is needed (the reference uses scipy's sqrtm).
    """
    mu1, mu2 = np.atleast_1d(mu1).astype(np.float64), np.atleast_1d(mu2).astype(np.float64)
    s1, s2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
    if mu1.shape != mu2.shape or s1.shape != s2.shape:
        raise ValueError("the two Gaussians have different dimensions")
    root1 = sqrtm_psd(s1)
    middle = root1 @ s2 @ root1
    tr_covmean = np.sqrt(np.clip(np.linalg.eigvalsh(0.5 * (middle + middle.T)), 0, None)).sum()
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean)


def frechet_distance(features_a: np.ndarray, features_b: np.ndarray) -> float:
    """Frechet distance between Gaussians fitted to two (N, D) feature sets."""
    a, b = np.asarray(features_a, np.float64), np.asarray(features_b, np.float64)
    if len(a) < 2 or len(b) < 2:
        raise ValueError("each feature set needs at least 2 samples for a covariance")
    return frechet_from_moments(a.mean(0), np.cov(a, rowvar=False),
                                b.mean(0), np.cov(b, rowvar=False))


# --------------------------------------------------------------------------- the network

def _conv_norm_relu(c_in: int, c_out: int, downsample: bool = False) -> nn.Sequential:
    kernel, stride = (4, 2) if downsample else (3, 1)
    return nn.Sequential(nn.Conv1d(c_in, c_out, kernel, stride), nn.BatchNorm1d(c_out),
                         nn.LeakyReLU(0.2))


class PoseEncoderConv(nn.Module):
    def __init__(self, dim: int = POSE_DIM):
        super().__init__()
        self.net = nn.Sequential(
            _conv_norm_relu(dim, 32), _conv_norm_relu(32, 64),
            _conv_norm_relu(64, 64, downsample=True), nn.Conv1d(64, 32, 3))
        self.out_net = nn.Sequential(
            nn.Linear(384, 256), nn.BatchNorm1d(256), nn.LeakyReLU(1.0),
            nn.Linear(256, 128), nn.BatchNorm1d(128), nn.LeakyReLU(1.0),
            nn.Linear(128, FEATURE_DIM))
        self.fc_mu = nn.Linear(FEATURE_DIM, FEATURE_DIM)
        self.fc_logvar = nn.Linear(FEATURE_DIM, FEATURE_DIM)  # unused by the plain autoencoder

    def forward(self, poses):  # (B, 34, 27) -> (B, 32)
        return self.fc_mu(self.out_net(self.net(poses.transpose(1, 2)).flatten(1)))


class PoseDecoderConv(nn.Module):
    def __init__(self, dim: int = POSE_DIM):
        super().__init__()
        self.pre_net = nn.Sequential(
            nn.Linear(FEATURE_DIM, 64), nn.BatchNorm1d(64), nn.LeakyReLU(1.0),
            nn.Linear(64, 136))
        self.net = nn.Sequential(
            nn.ConvTranspose1d(4, 32, 3), nn.BatchNorm1d(32), nn.LeakyReLU(0.2),
            nn.ConvTranspose1d(32, 32, 3), nn.BatchNorm1d(32), nn.LeakyReLU(0.2),
            nn.Conv1d(32, 32, 3), nn.Conv1d(32, dim, 3))

    def forward(self, feat):  # (B, 32) -> (B, 34, 27)
        return self.net(self.pre_net(feat).view(len(feat), 4, -1)).transpose(1, 2)


class EmbeddingNet(nn.Module):
    """The pose autoencoder; `pose_encoder(x)` is the FGD feature."""

    def __init__(self):
        super().__init__()
        self.pose_encoder = PoseEncoderConv()
        self.decoder = PoseDecoderConv()

    def forward(self, poses):
        return self.decoder(self.pose_encoder(poses))


def reconstruction_loss(recon, target):
    """Reference loss: per window mean L1 + mean L1 of frame differences, summed over windows."""
    per_window = (recon - target).abs().mean(dim=(1, 2))
    per_window = per_window + (recon.diff(dim=1) - target.diff(dim=1)).abs().mean(dim=(1, 2))
    return per_window.sum()


# --------------------------------------------------------------------------- wrapper

@dataclass
class FGDNet:
    """The trained network plus the mean its inputs are relative to."""

    net: EmbeddingNet
    mean_dir_vec: np.ndarray
    info: dict = field(default_factory=dict)

    def features(self, dir_vec: np.ndarray, batch: int = 1024) -> np.ndarray:
        """(N, 34, 27) absolute direction vectors -> (N, 32) features."""
        x = np.asarray(dir_vec, np.float32)
        if x.ndim != 3 or x.shape[1:] != (N_FRAMES, POSE_DIM):
            raise S2AGInputError(f"FGD windows must be (N, 34, 27), got {x.shape}")
        self.net.eval()
        out = []
        with torch.inference_mode():
            for i in range(0, len(x), batch):
                chunk = torch.from_numpy(x[i:i + batch] - self.mean_dir_vec)
                out.append(self.net.pose_encoder(chunk).numpy())
        return np.concatenate(out).astype(np.float64)

    def save(self, path, overwrite: bool = False) -> Path:
        tensors = {PREFIX + k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}
        meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                "architecture": "GTC EmbeddingNet, pose mode (PoseEncoderConv + PoseDecoderConv)",
                "n_frames": N_FRAMES, "pose_dim": POSE_DIM, "feature_dim": FEATURE_DIM,
                "mean_dir_vec": [float(v) for v in self.mean_dir_vec], "training": self.info}
        return write_safetensors(path, tensors, meta, overwrite=overwrite)


def load(path) -> FGDNet:
    tensors, metadata = read_safetensors(path)
    try:
        meta = json.loads(metadata.get("s2ag", ""))
    except json.JSONDecodeError:
        meta = None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise S2AGInputError(f"'{path}' is not an FGD network (format {FORMAT_NAME!r}); train "
                             "one with python -m model_runtime.training.evaluation.fgd")
    if meta.get("format_version") != FORMAT_VERSION:
        raise S2AGInputError(f"'{path}' has FGD format version {meta.get('format_version')!r}; "
                             f"this code reads version {FORMAT_VERSION}")
    net = EmbeddingNet()
    state = {k[len(PREFIX):]: torch.from_numpy(v) for k, v in tensors.items()
             if k.startswith(PREFIX)}
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise S2AGInputError(f"'{path}' does not fit the FGD network: {exc}") from None
    mean = np.asarray(meta["mean_dir_vec"], np.float32)
    return FGDNet(net.eval(), mean, meta.get("training", {}))


# --------------------------------------------------------------------------- training

@contextlib.contextmanager
def torch_threads(n: int | None):
    """Run with n intra-op threads (None: leave torch's choice), restoring it afterwards.

    Small networks on a shared machine run several times faster on 1 thread than on
    oversubscribed cores.
    """
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def augment(dir_vec: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The reference's noise on joint positions, back to unit directions: (B, 34, 27)."""
    joints = dir_vec_to_pose(dir_vec)
    strong = rng.random(len(joints)) < 0.2
    std = np.where(strong, np.sqrt(0.002), np.sqrt(0.0001))[:, None, None, None]
    noisy = joints + rng.standard_normal(joints.shape).astype(np.float32) * std
    return pose_to_dir_vec(noisy.astype(np.float32))[0]


def train(dir_vec: np.ndarray, mean_dir_vec: np.ndarray, epochs: int = 60, seed: int = 0,
          batch_size: int = 128, lr: float = 5e-4, val_dir_vec: np.ndarray | None = None,
          use_augment: bool = True, max_steps: int | None = None, log=print) -> FGDNet:
    """Train the autoencoder on (N, 34, 27) absolute direction vectors; keeps the best-val state.

    Seeded: the same data, seed and torch build give the same weights.
    """
    x = np.asarray(dir_vec, np.float32)
    mean = np.asarray(mean_dir_vec, np.float32).reshape(POSE_DIM)
    if x.ndim != 3 or x.shape[1:] != (N_FRAMES, POSE_DIM) or len(x) < 2:
        raise S2AGInputError(f"FGD training needs (N >= 2, 34, 27) windows, got {x.shape}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = EmbeddingNet()
    opt = torch.optim.Adam(net.parameters(), lr=lr, betas=(0.5, 0.999))
    batch_size = min(batch_size, len(x))  # BatchNorm needs 2+ windows; small sets still train
    best, best_state, history, step, start = np.inf, None, [], 0, time.time()
    for epoch in range(epochs):
        net.train()
        order = rng.permutation(len(x))
        total, seen = 0.0, 0
        for i in range(0, len(order) - batch_size + 1, batch_size):  # drop_last, as the ref.
            batch = x[order[i:i + batch_size]]
            batch = augment(batch, rng) if use_augment else batch
            target = torch.from_numpy(batch - mean)
            loss = reconstruction_loss(net(target), target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item()
            seen += batch_size
            step += 1
            if max_steps is not None and step >= max_steps:
                break
        train_loss = total / max(1, seen)
        val_loss = _mean_loss(net, val_dir_vec, mean) if val_dir_vec is not None else train_loss
        history.append({"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss})
        if val_loss < best:
            best = val_loss
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        log(f"fgd net: epoch {epoch + 1}/{epochs}  train {train_loss:.4f}  val {val_loss:.4f}  "
            f"({time.time() - start:.0f} s)")
        if max_steps is not None and step >= max_steps:
            break
    if best_state is None:
        raise S2AGInputError("FGD training diverged (the loss is not finite); check the data")
    net.load_state_dict(best_state)
    info = {"seed": seed, "epochs_run": len(history), "steps": step, "batch_size": batch_size,
            "lr": lr, "windows": len(x), "best_val_loss": best, "augment": use_augment,
            "history": history, "wall_s": round(time.time() - start, 1)}
    return FGDNet(net.eval(), mean, info)


def _mean_loss(net: EmbeddingNet, dir_vec: np.ndarray, mean: np.ndarray) -> float:
    """Mean per-window reconstruction loss (eval mode, no augmentation)."""
    net.eval()
    x = torch.from_numpy(np.asarray(dir_vec, np.float32) - mean)
    with torch.inference_mode():
        total = sum(reconstruction_loss(net(x[i:i + 1024]), x[i:i + 1024]).item()
                    for i in range(0, len(x), 1024))
    return total / len(x)


# --------------------------------------------------------------------------- command line

def main(argv=None) -> int:
    from .data import load_split

    p = argparse.ArgumentParser(prog="python -m model_runtime.training.evaluation.fgd",
                                description="Train the FGD pose autoencoder on corpus motion.")
    p.add_argument("--corpus", required=True, help="corpus folder (manifest.json + shards)")
    p.add_argument("--out", required=True, help="where to write the .safetensors network")
    p.add_argument("--split", default="train", help="windows to train on (default: train)")
    p.add_argument("--val-split", default=None, help="windows that pick the best epoch")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)
    data = load_split(args.corpus, args.split)
    val = load_split(args.corpus, args.val_split, data.corpus).dir_vec if args.val_split else None
    with torch_threads(args.threads):
        net = train(data.dir_vec, data.mean_dir_vec, args.epochs, args.seed, args.batch_size,
                    val_dir_vec=val)
    net.info.update(corpus=str(args.corpus), split=args.split, val_split=args.val_split,
                    corpus_sha256=data.corpus.manifest.get("corpus_sha256"))
    print(f"wrote {net.save(args.out, overwrite=args.overwrite)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
