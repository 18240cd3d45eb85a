# SPDX-License-Identifier: GPL-3.0-or-later
"""S2AG in torch: the generator, its affective discriminator, and GTC's parts for the ablations.

Module and parameter names follow the authors' reference so that a state dict
loads key for key. The paper's pieces:
  MFCC encoder          -> MFCCEncoder         (audio_encoder)
  text encoder          -> TextEncoderTCN      (text_encoder)
  speaker / style VAE   -> speaker_embedding, speaker_mu, speaker_log_var
  affective encoder     -> AffectiveEncoder    (two ST-graph convolutions, bones then body parts)
  decoder               -> 4-layer bidirectional GRU, directions summed, then a 2-layer MLP
  discriminator         -> AffDiscriminator (affective encoder + GRU)
  ablations             -> WavEncoder ("w/o MFCC") and ConvDiscriminator ("w/o affective")
Torch is optional for the add-on: `engine_numpy` runs the same maths without it.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import ModelConfig, tcn_aliases
from .errors import S2AGInputError
from .graph import affective_graphs
from .skeleton import BODY_PARTS

# ------------------------------------------------------------------------- text (TCN)


class WeightNormConv1d(nn.Conv1d):
    """Conv1d with the old weight-norm parametrisation (weight_g, weight_v) of the reference."""

    def __init__(self, c_in, c_out, kernel, **kw):
        super().__init__(c_in, c_out, kernel, **kw)
        v = self.weight.detach().clone()
        del self.weight
        self.weight_v = nn.Parameter(v)
        self.weight_g = nn.Parameter(v.norm(dim=(1, 2), keepdim=True))

    def effective_weight(self) -> torch.Tensor:
        return self.weight_g * self.weight_v / self.weight_v.norm(dim=(1, 2), keepdim=True)

    def forward(self, x):
        return F.conv1d(x, self.effective_weight(), self.bias, self.stride, self.padding,
                        self.dilation)


class Chomp1d(nn.Module):
    """Drops the right padding so the convolution is causal."""

    def __init__(self, size):
        super().__init__()
        self.size = size

    def forward(self, x):
        return x[:, :, :-self.size].contiguous()


class TemporalBlock(nn.Module):
    def __init__(self, c_in, c_out, kernel, dilation, dropout):
        super().__init__()
        pad = (kernel - 1) * dilation
        self.conv1 = WeightNormConv1d(c_in, c_out, kernel, padding=pad, dilation=dilation)
        self.conv2 = WeightNormConv1d(c_out, c_out, kernel, padding=pad, dilation=dilation)
        # The reference also lists the convs inside `net`, so each weight has two keys.
        self.net = nn.Sequential(self.conv1, Chomp1d(pad), nn.ReLU(), nn.Dropout(dropout),
                                 self.conv2, Chomp1d(pad), nn.ReLU(), nn.Dropout(dropout))
        self.downsample = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else None

    def forward(self, x):
        res = x if self.downsample is None else self.downsample(x)
        return F.relu(self.net(x) + res)


class TemporalConvNet(nn.Module):
    def __init__(self, c_in, channels, kernel, dropout):
        super().__init__()
        layers = []
        for i, c_out in enumerate(channels):
            layers.append(TemporalBlock(c_in if i == 0 else channels[i - 1], c_out, kernel,
                                        2 ** i, dropout))
        self.network = nn.Sequential(*layers)

    def forward(self, x):
        return self.network(x)


class TextEncoderTCN(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.embedding = nn.Embedding(cfg.n_words, cfg.word_embed_dim)
        self.tcn = TemporalConvNet(cfg.word_embed_dim, [cfg.text_hidden] * cfg.text_levels,
                                   cfg.text_kernel, cfg.dropout)
        self.decoder = nn.Linear(cfg.text_hidden, cfg.text_feat)
        self.drop = nn.Dropout(cfg.emb_dropout)

    def forward(self, words):  # (B, T) int64 -> (B, T, 32)
        emb = self.drop(self.embedding(words))
        return self.decoder(self.tcn(emb.transpose(1, 2)).transpose(1, 2))


# ------------------------------------------------------------------------- audio


class MFCCEncoder(nn.Module):
    """The 71 MFCC time frames are the conv channels; the 37 feature rows are the conv axis.

    conv4's 34 output channels become the 34 pose frames (a reference quirk kept as is).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        chans = [cfg.mfcc_frames, 64, 64, 48, cfg.n_poses]
        for i, (a, b) in enumerate(zip(chans[:-1], chans[1:])):
            k = 5 if i < 2 else 3
            setattr(self, f"conv{i + 1}", nn.Conv1d(a, b, k, padding=k // 2))
            setattr(self, f"batch_norm{i + 1}", nn.BatchNorm1d(b))
        self.linear1 = nn.Linear(cfg.mfcc_rows, cfg.audio_feat)
        self.activation = nn.LeakyReLU(0.3)

    def forward(self, mfcc):  # (B, 37, 71) -> (B, 34, 32)
        x = mfcc.transpose(1, 2)
        for i in range(1, 5):
            x = self.activation(getattr(self, f"batch_norm{i}")(getattr(self, f"conv{i}")(x)))
        return self.activation(self.linear1(x))


class WavEncoder(nn.Module):
    """GTC's raw-waveform encoder, used by the paper's "w/o MFCC encoder" ablation."""

    def __init__(self):
        super().__init__()
        self.feat_extractor = nn.Sequential(
            nn.Conv1d(1, 16, 15, stride=5, padding=1600), nn.BatchNorm1d(16), nn.LeakyReLU(0.3),
            nn.Conv1d(16, 32, 15, stride=6), nn.BatchNorm1d(32), nn.LeakyReLU(0.3),
            nn.Conv1d(32, 64, 15, stride=6), nn.BatchNorm1d(64), nn.LeakyReLU(0.3),
            nn.Conv1d(64, 32, 15, stride=6),
        )

    def forward(self, wav):  # (B, 36266) -> (B, 34, 32)
        return self.feat_extractor(wav.unsqueeze(1)).transpose(1, 2)


# ------------------------------------------------------------------------- affective encoder


class GraphConv(nn.Module):
    """Temporal conv to K * C channels, then mix nodes with each adjacency slice and sum."""

    def __init__(self, c_in, c_out, n_slices, t_kernel):
        super().__init__()
        self.n_slices = n_slices
        self.conv = nn.Conv2d(c_in, c_out * n_slices, (t_kernel, 1), padding=(t_kernel // 2, 0))

    def forward(self, x, A):  # x (N, C, T, V), A (K, V, V)
        g = self.conv(x)
        n, kc, t, v = g.shape
        return torch.einsum("nkctv,kvw->nctw", g.view(n, self.n_slices, kc // self.n_slices, t, v),
                            A)


class STGraphConv(nn.Module):
    """One spatial-temporal graph block: graph conv over K adjacency slices, then a temporal conv.

    The temporal conv's kernel also spans `node_kernel` neighbouring node indices
    (zero padded), independent of the graph: a reference detail kept as is.
    """

    def __init__(self, c_in, c_out, n_slices, node_kernel, t_kernel=9):
        super().__init__()
        self.gcn = GraphConv(c_in, c_out, n_slices, t_kernel)
        self.tcn = nn.Sequential(
            nn.BatchNorm2d(c_out), nn.ReLU(),
            nn.Conv2d(c_out, c_out, (t_kernel, node_kernel),
                      padding=(t_kernel // 2, node_kernel // 2)),
            nn.BatchNorm2d(c_out))
        self.residual = nn.Sequential(nn.Conv2d(c_in, c_out, 1), nn.BatchNorm2d(c_out))
        self.activation = nn.LeakyReLU(0.01)

    def forward(self, x, A):
        return self.activation(self.tcn(self.gcn(x, A)) + self.residual(x))


class AffectiveEncoder(nn.Module):
    """Bones graph (9 nodes) -> body parts graph (3 nodes) -> two 1-D convs: (B, 34, 27) -> (B, 34, 8)."""

    def __init__(self, c: int = 16, feat: int = 8):
        super().__init__()
        a1, a2 = affective_graphs()
        self.register_buffer("A1", torch.from_numpy(a1), persistent=False)
        self.register_buffer("A2", torch.from_numpy(a2), persistent=False)
        self.register_buffer("parts", torch.tensor(BODY_PARTS).reshape(-1), persistent=False)
        self.st_gcn1 = STGraphConv(3, c, a1.shape[0], 5)
        self.batch_norm1 = nn.BatchNorm1d(c * 9)
        self.st_gcn2 = STGraphConv(3 * c, c, a2.shape[0], 3)
        self.batch_norm2 = nn.BatchNorm1d(3 * c)
        self.conv3 = nn.Conv1d(3 * c, c, 5, padding=2)
        self.batch_norm3 = nn.BatchNorm1d(c)
        self.conv4 = nn.Conv1d(c, feat, 3, padding=1)
        self.batch_norm4 = nn.BatchNorm1d(feat)
        self.activation = nn.LeakyReLU(0.01)

    def forward(self, dir_vec):
        b, t, _ = dir_vec.shape
        x = dir_vec.reshape(b, t, 9, 3).permute(0, 3, 1, 2)               # (B, 3, T, 9 bones)
        x = self.st_gcn1(x, self.A1)                                       # (B, C, T, 9)
        c = x.shape[1]
        # BatchNorm1d over channel c*9 + bone
        x = self.batch_norm1(x.permute(0, 1, 3, 2).reshape(b, c * 9, t))
        x = x.reshape(b, c, 9, t).permute(0, 1, 3, 2)
        # gather body parts: channel c*3 + bone-in-part, node = part
        x = x[..., self.parts].reshape(b, c, t, 3, 3).permute(0, 1, 4, 2, 3).reshape(b, 3 * c, t, 3)
        x = self.st_gcn2(x, self.A2)                                       # (B, C, T, 3 parts)
        x = self.batch_norm2(x.permute(0, 1, 3, 2).reshape(b, 3 * c, t))   # channel c*3 + part
        x = self.activation(self.batch_norm3(self.conv3(x)))
        x = self.activation(self.batch_norm4(self.conv4(x)))
        return x.transpose(1, 2)


# ------------------------------------------------------------------------- generator


class PoseGenerator(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.audio_encoder = WavEncoder() if cfg.hears_waveform else MFCCEncoder(cfg)
        self.text_encoder = TextEncoderTCN(cfg)
        if cfg.has_affective_encoder:
            self.aff_encoder = AffectiveEncoder(cfg.aff_channels, cfg.aff_feat)
        self.speaker_embedding = nn.Sequential(nn.Embedding(cfg.n_speakers, cfg.z_size),
                                               nn.Linear(cfg.z_size, cfg.z_size))
        self.speaker_mu = nn.Linear(cfg.z_size, cfg.z_size)
        self.speaker_log_var = nn.Linear(cfg.z_size, cfg.z_size)
        self.gru = nn.GRU(cfg.gru_input, cfg.gru_hidden, cfg.gru_layers, batch_first=True,
                          bidirectional=True, dropout=cfg.dropout if cfg.gru_layers > 1 else 0.0)
        self.out = nn.Sequential(nn.Linear(cfg.gru_hidden, cfg.out_hidden), nn.LeakyReLU(0.01),
                                 nn.Linear(cfg.out_hidden, cfg.pose_dim))

    # The pieces are separate so long synthesis can encode every window's speech at once.
    def encode_speech(self, words, audio):
        """(B, 34) word ids and (B, 37, 71) MFCC (or (B, samples) wave) -> (B, 34, 64)."""
        return torch.cat((self.audio_encoder(audio), self.text_encoder(words)), dim=2)

    def speaker_style(self, vid_indices):
        s = self.speaker_embedding(vid_indices)
        return self.speaker_mu(s), self.speaker_log_var(s)

    def decode(self, pre_seq, speech, z):
        """pre_seq (B, 34, 28) seed + bit, speech (B, 34, 64), z (B, 16) -> (B, 34, 27)."""
        pose = self.aff_encoder(pre_seq[..., :self.cfg.pose_dim]) \
            if self.cfg.has_affective_encoder else pre_seq
        zs = z.unsqueeze(1).expand(-1, pre_seq.shape[1], -1)
        h, _ = self.gru(torch.cat((pose, speech, zs), dim=2))
        h = h[..., :self.cfg.gru_hidden] + h[..., self.cfg.gru_hidden:]
        return self.out(h)

    def forward(self, pre_seq, in_text, in_audio, vid_indices, eps=None):
        """The reference's forward: returns (dir_vec, z, z_mu, z_log_var).

        Like the reference, z is sampled even in eval mode; pass eps to fix the noise.
        """
        mu, log_var = self.speaker_style(vid_indices)
        if eps is None:
            eps = torch.randn_like(mu)
        z = mu + eps * torch.exp(0.5 * log_var)
        return self.decode(pre_seq, self.encode_speech(in_text, in_audio), z), z, mu, log_var


# ------------------------------------------------------------------------- discriminators


def _gru_head(n_in, cfg: ModelConfig):
    return nn.GRU(n_in, cfg.disc_gru_hidden, cfg.disc_gru_layers, batch_first=True,
                  bidirectional=True, dropout=cfg.dropout if cfg.disc_gru_layers > 1 else 0.0)


class AffDiscriminator(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.hidden = cfg.disc_gru_hidden
        self.aff_encoder = AffectiveEncoder(cfg.aff_channels, cfg.aff_feat)
        self.gru = _gru_head(cfg.aff_feat, cfg)
        self.out = nn.Linear(self.hidden, 1)
        self.out2 = nn.Linear(cfg.n_poses, 1)

    def forward(self, poses):  # (B, 34, 27) -> (B, 1) probability of "real"
        return torch.sigmoid(self.logits(poses))

    def logits(self, poses):
        h, _ = self.gru(self.aff_encoder(poses))
        h = h[..., :self.hidden] + h[..., self.hidden:]
        return self.out2(self.out(h).squeeze(-1))


class ConvDiscriminator(nn.Module):
    """GTC's discriminator, used by the "w/o affective encoder" ablation.

    GTC wrote LeakyReLU(True), i.e. slope 1.0 (an identity); kept for fidelity.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.hidden = cfg.disc_gru_hidden
        self.pre_conv = nn.Sequential(
            nn.Conv1d(cfg.pose_dim, 16, 3), nn.BatchNorm1d(16), nn.LeakyReLU(1.0),
            nn.Conv1d(16, 8, 3), nn.BatchNorm1d(8), nn.LeakyReLU(1.0),
            nn.Conv1d(8, 8, 3))
        self.gru = _gru_head(8, cfg)
        self.out = nn.Linear(self.hidden, 1)
        self.out2 = nn.Linear(cfg.n_poses - 6, 1)

    def forward(self, poses):
        return torch.sigmoid(self.logits(poses))

    def logits(self, poses):
        h, _ = self.gru(self.pre_conv(poses.transpose(1, 2)).transpose(1, 2))
        h = h[..., :self.hidden] + h[..., self.hidden:]
        return self.out2(self.out(h).squeeze(-1))


def build_discriminator(cfg: ModelConfig) -> nn.Module:
    return AffDiscriminator(cfg) if cfg.has_affective_encoder else ConvDiscriminator(cfg)


def load_tensors(module: nn.Module, tensors: dict) -> nn.Module:
    """Load canonical (alias-free) numpy tensors; aliases share storage, so they fill themselves."""
    own = module.state_dict()
    aliases = _aliases(module)
    missing = [k for k in own if k not in tensors and k not in aliases]
    unexpected = [k for k in tensors if k not in own]
    if missing or unexpected:
        raise S2AGInputError(f"weights do not fit the model: missing {missing[:5]}, "
                             f"unexpected {unexpected[:5]}")
    with torch.no_grad():
        for k, v in tensors.items():
            own[k].copy_(torch.as_tensor(v))
    return module


def _aliases(module: nn.Module) -> set:
    """The TCN alias keys of a generator (config.tcn_aliases); discriminators have none."""
    return set(tcn_aliases(module.cfg)) if isinstance(module, PoseGenerator) else set()


def canonical_tensors(module: nn.Module) -> dict:
    """state_dict as numpy, TCN aliases dropped."""
    aliases = _aliases(module)
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()
            if k not in aliases}
