# SPDX-License-Identifier: GPL-3.0-or-later
"""One adversarial training step of S2AG: the objective and optimisers of the reference.

Generator loss = 500 * Huber + 5 * non-saturating GAN + 0.1 * speaker KLD
               + 0.05 * diversity term;  discriminator loss = binary cross-entropy.
Our first addition, off by default: `seed_follow` * 500 * Huber on the seed frames alone. The
reference weighs the 4 seed frames like the other 30, and a short training learns to ignore
them; at synthesis the next window then starts away from where the last one ended (a pop
at every 2 s join). Weighting them makes the generator continue from its seed.
A second addition, also off by default: self-seeding. At synthesis a window's seed is the
previous window's own output, not captured motion; trained only on captured seeds, the
generator either ignores the seed (pops) or, made to follow it, carries the captured
motion's momentum on into pauses. A self-seeded window gets as its seed the generator's own
last 4 frames of the window 30 frames earlier (as synthesis would), and as the target of its
seed frames a ramp from that seed to the captured motion: continue from where you are, then
follow the speech.
A third, off by default: `speed_match` * 500 * the mean absolute difference between the
generated and the captured wrists' speeds. Regression averages over the gesture forms the
speech does not decide, and opposite directions cancel into small, even motion that never
rests; a speed is direction-free, so matching it asks for motion where the speech has
strokes and stillness where it pauses, without saying which way the hand goes.
A fourth, off by default: `speed_level` * 500 * the mean absolute difference between the
generated and the captured window's mean wrist speed. A frame's absolute speed difference
is minimised by the median speed, which is low where the speech does not decide the
timing, so the motion stays small; a window's mean speed is less skewed and asks for as
much motion as the captured window has, leaving the frame-level terms to time it.
A fifth, off by default: `spread_level` * 500 * the mean absolute difference between the
generated and the captured window's wrist spread (each wrist's mean distance from its own
mean position over the window). Regression pulls every gesture toward the mean one, so the
hands stay near the centre; the spread asks for as much room as the captured window takes,
in whichever direction.
Adam (0.5, 0.999), learning rates 5e-4 (generator) and 1e-4 (discriminator).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch.nn import functional as F

from ..config import ModelConfig
from ..model_torch import PoseGenerator, build_discriminator
from ..skeleton import BONES, LEFT_ARM, N_BONES, RIGHT_ARM, TED_BONE_LENGTHS
from ..synthesis import WindowGeometry

LOG_EPS = 1e-8


@dataclass(frozen=True)
class LossWeights:
    regression: float = 500.0
    gan: float = 5.0
    kld: float = 0.1
    diversity: float = 0.05
    seed_follow: float = 0.0   # extra weight of the seed frames' Huber (0: the reference)
    speed_match: float = 0.0   # weight of the wrist-speed term (0: the reference)
    speed_level: float = 0.0   # weight of the window's mean wrist-speed term (0: the reference)
    spread_level: float = 0.0  # weight of the window's wrist-spread term (0: the reference)


@dataclass
class Batch:
    """One batch of windows: seeds (B, 34, 28), word ids (B, 34), audio, speaker ids, targets."""

    pre_seq: torch.Tensor
    words: torch.Tensor
    audio: torch.Tensor
    speakers: torch.Tensor
    target: torch.Tensor       # (B, 34, 27) direction vectors minus the mean

    def to(self, device):
        return Batch(*(t.to(device) for t in (self.pre_seq, self.words, self.audio,
                                               self.speakers, self.target)))


def huber(a, b, beta):
    """The reference's scaled smooth L1: smooth_l1(a / beta, b / beta) * beta."""
    return F.smooth_l1_loss(a / beta, b / beta) * beta


def diversity_term(out, out_other, z, z_other):
    """Reward outputs that differ when the speaker z differs (reference, beta 0.05)."""
    beta = 0.05
    pose = (F.smooth_l1_loss(out / beta, out_other.detach() / beta, reduction="none") * beta)
    pose = pose.sum(dim=(1, 2))
    z_dist = F.l1_loss(z.detach(), z_other.detach(), reduction="none").mean(dim=1)
    return torch.clamp(-(pose / (z_dist + 1e-5)), min=-1000).mean()


def _chain_to(joint: int) -> tuple[int, ...]:
    """The bones (indices into skeleton.BONES) from the spine joint out to `joint`."""
    chain = []
    while joint != 0:
        bone = next(i for i, (_, child) in enumerate(BONES) if child == joint)
        chain.insert(0, bone)
        joint = BONES[bone][0]
    return tuple(chain)


# A wrist's velocity is the sum of its chain's direction changes times their lengths; the
# mean pose cancels in a difference.
WRIST_CHAINS = (_chain_to(LEFT_ARM[-1]), _chain_to(RIGHT_ARM[-1]))


def _wrist_sums(delta: torch.Tensor) -> list[torch.Tensor]:
    """(B, T, 27) differences of direction vectors -> per wrist (B, T, 3): the same
    difference of the wrist's position, with the reference's bone lengths."""
    d = delta.reshape(delta.shape[0], -1, N_BONES, 3)
    lengths = torch.as_tensor(TED_BONE_LENGTHS, dtype=delta.dtype, device=delta.device)
    return [(d[:, :, list(chain)] * lengths[list(chain)].view(1, 1, -1, 1)).sum(dim=2)
            for chain in WRIST_CHAINS]


def _norm(v: torch.Tensor) -> torch.Tensor:
    return torch.sqrt((v * v).sum(dim=-1) + 1e-10)


def wrist_speeds(pose: torch.Tensor) -> torch.Tensor:
    """(B, T, 27) direction vectors (minus their mean) -> (B, T - 1, 2) wrist speeds per frame."""
    return torch.stack([_norm(v) for v in _wrist_sums(pose[:, 1:] - pose[:, :-1])], dim=-1)


def wrist_spreads(pose: torch.Tensor) -> torch.Tensor:
    """(B, T, 27) -> (B, 2) each wrist's mean distance from its mean position in the window."""
    centred = pose - pose.mean(dim=1, keepdim=True)
    return torch.stack([_norm(v).mean(dim=1) for v in _wrist_sums(centred)], dim=-1)


def kld(mu, log_var):
    return -0.5 * torch.mean(1 + log_var - mu.pow(2) - log_var.exp())


def glided_target(seed: torch.Tensor, captured: torch.Tensor, frames: int) -> torch.Tensor:
    """(B, n_seed, 27) seed, (B, T, 27) captured motion -> a target that holds the seed, then
    moves onto the captured motion: the seed's offset from it at the last seed frame fades
    out over `frames` frames (a raised cosine, so the glide starts and ends at rest)."""
    n_seed = seed.shape[1]
    k = torch.arange(1, captured.shape[1] - n_seed + 1, dtype=captured.dtype,
                     device=captured.device)
    fade = torch.where(k <= frames, 0.5 * (1 + torch.cos(torch.pi * k / (frames + 1))),
                       torch.zeros_like(k)).view(1, -1, 1)
    offset = (seed[:, -1] - captured[:, n_seed - 1]).unsqueeze(1)
    return torch.cat([seed, captured[:, n_seed:] + offset * fade], dim=1)


class S2AGTrainer:
    """Holds the two networks and their optimisers; `step(batch)` returns the losses."""

    def __init__(self, cfg: ModelConfig, device: str = "cpu", weights: LossWeights = LossWeights(),
                 gan_warmup_steps: int = 0, glide: int = 0):
        self.cfg, self.device, self.w = cfg, device, weights
        self.glide = glide
        self.gen = PoseGenerator(cfg).to(device)
        self.disc = build_discriminator(cfg).to(device)
        self.opt_g = torch.optim.Adam(self.gen.parameters(), lr=5e-4, betas=(0.5, 0.999))
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=1e-4, betas=(0.5, 0.999))
        self.gan_warmup_steps = gan_warmup_steps
        self.steps = 0

    def self_seeded(self, b: Batch, rows: torch.Tensor, prev: Batch) -> tuple[Batch, torch.Tensor]:
        """Batch b with rows `rows` seeded by the generator's own end of `prev` (the windows
        30 frames earlier), and the regression target whose seed frames ramp from it."""
        n_seed = self.cfg.n_pre_poses
        self.gen.eval()
        with torch.no_grad():
            tail = self.gen(prev.pre_seq, prev.words, prev.audio, prev.speakers)[0][:, -n_seed:]
        self.gen.train()
        pre_seq = b.pre_seq.clone()
        pre_seq[rows, :n_seed, :-1] = tail
        target = b.target.clone()
        if self.glide:
            target[rows] = glided_target(tail, b.target[rows], self.glide)
        else:
            # as synthesis cross-fades a window's seed frames: 0.2, 0.4, 0.6, 0.8 of the new one
            new = WindowGeometry(self.cfg.n_poses, n_seed).blend[1]
            ramp = torch.from_numpy(new).to(tail.device).view(1, -1, 1)
            target[rows, :n_seed] = tail * (1 - ramp) + b.target[rows, :n_seed] * ramp
        return replace(b, pre_seq=pre_seq), target

    def step(self, batch: Batch, prev: tuple | None = None) -> dict:
        """One step; `prev` = (rows, batch of the windows 30 frames before those rows) to
        self-seed them."""
        self.gen.train()
        self.disc.train()
        b = batch.to(self.device)
        reg_target = b.target
        if prev is not None:
            b, reg_target = self.self_seeded(b, prev[0].to(self.device), prev[1].to(self.device))
        use_gan = self.steps >= self.gan_warmup_steps
        losses = {}
        if use_gan:
            with torch.no_grad():
                fake = self.gen(b.pre_seq, b.words, b.audio, b.speakers)[0]
            d_real, d_fake = self.disc(b.target), self.disc(fake)
            d_loss = -torch.mean(torch.log(d_real + LOG_EPS) + torch.log(1 - d_fake + LOG_EPS))
            self.opt_d.zero_grad(set_to_none=True)
            d_loss.backward()
            self.opt_d.step()
            losses["disc"] = d_loss.item()

        out, z, mu, log_var = self.gen(b.pre_seq, b.words, b.audio, b.speakers)
        regression = huber(out, reg_target, 0.1)
        n_seed = self.cfg.n_pre_poses
        seed_term = huber(out[:, :n_seed], reg_target[:, :n_seed], 0.1)
        other = b.speakers[torch.randperm(len(b.speakers), device=b.speakers.device)]
        out_other, z_other, _, _ = self.gen(b.pre_seq, b.words, b.audio, other)
        div = diversity_term(out, out_other, z, z_other)
        k = kld(mu, log_var)
        speed, speed_target = wrist_speeds(out), wrist_speeds(reg_target)
        speed_term = F.l1_loss(speed, speed_target)
        level_term = F.l1_loss(speed.mean(dim=1), speed_target.mean(dim=1))
        spread_term = F.l1_loss(wrist_spreads(out), wrist_spreads(reg_target))
        loss = (self.w.regression * (regression + self.w.seed_follow * seed_term
                                     + self.w.speed_match * speed_term
                                     + self.w.speed_level * level_term
                                     + self.w.spread_level * spread_term)
                + self.w.kld * k + self.w.diversity * div)
        if use_gan:
            gen_gan = -torch.mean(torch.log(self.disc(out) + LOG_EPS))
            loss = loss + self.w.gan * gen_gan
            losses["gan"] = gen_gan.item()
        self.opt_g.zero_grad(set_to_none=True)
        loss.backward()
        self.opt_g.step()
        self.steps += 1
        losses.update(huber=regression.item(), seed_huber=seed_term.item(),
                      speed=speed_term.item(), speed_level=level_term.item(),
                      spread_level=spread_term.item(), kld=k.item(),
                      diversity=div.item(), total=loss.item())
        return losses
