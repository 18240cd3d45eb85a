# SPDX-License-Identifier: GPL-3.0-or-later
"""A model's description, as one dataclass with named presets: its sizes and its clock.

`ModelConfig` is what every part reads about a model: the frame rate of its poses (`fps`),
its window (`n_poses`) and seed (`n_pre_poses`), what it hears (`audio_input`) and which
parts it has (`hears_waveform`, `has_affective_encoder`). Weights files store it; a file
written before a field existed loads with the value every model then had (`timing`).
`paper` reproduces the authors' reference sizes exactly (its state dict has the
reference's keys and shapes); `compact` is small enough to train on a CPU.
`expected_shapes` is the single statement of the tensor layout.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .errors import S2AGInputError
from .timing import FPS, N_POSES, N_SEED

# The paper's ablations, named after what they change.
VARIANTS = ("s2ag", "no_mfcc", "no_affective")


@dataclass(frozen=True)
class ModelConfig:
    variant: str = "s2ag"  # "no_mfcc": GTC raw-wave encoder; "no_affective": raw seed + conv discriminator
    fps: int = FPS                  # pose frames a second
    n_poses: int = N_POSES          # frames in a window
    n_pre_poses: int = N_SEED       # of them, seeded from the previous window
    pose_dim: int = 27
    n_words: int = 20
    word_embed_dim: int = 300
    text_hidden: int = 300
    text_levels: int = 4
    text_kernel: int = 2
    n_speakers: int = 5
    z_size: int = 16
    gru_hidden: int = 300
    gru_layers: int = 4
    dropout: float = 0.3
    emb_dropout: float = 0.1
    mfcc_frames: int = 71
    mfcc_rows: int = 37
    disc_gru_hidden: int = 64
    disc_gru_layers: int = 4

    # Sizes fixed by the architecture (the paper's Table 1), not tunable.
    audio_feat = 32
    text_feat = 32
    aff_feat = 8
    aff_channels = 16

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise S2AGInputError(
                f"unknown model variant {self.variant!r}; use one of {', '.join(VARIANTS)}"
            )
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, int) and not isinstance(v, bool) and v <= 0:
                raise S2AGInputError(f"model config: {f.name} must be positive, got {v}")

    @property
    def hears_waveform(self) -> bool:
        """The raw-waveform audio encoder (the w/o-MFCC ablation) in place of the MFCC one."""
        return self.variant == "no_mfcc"

    @property
    def has_affective_encoder(self) -> bool:
        """The affective encoder over the seed poses (in the generator and the discriminator);
        without it the seed goes in raw and the discriminator is GTC's convolutional one."""
        return self.variant != "no_affective"

    @property
    def audio_input(self) -> str:
        """What the audio encoder gets of each window's speech: "waveform" or "mfcc"."""
        return "waveform" if self.hears_waveform else "mfcc"

    @property
    def out_hidden(self) -> int:
        return self.gru_hidden // 2

    @property
    def pose_feat(self) -> int:
        """Width of the pose part of the GRU input."""
        return self.aff_feat if self.has_affective_encoder else self.pose_dim + 1

    @property
    def gru_input(self) -> int:
        return self.pose_feat + self.audio_feat + self.text_feat + self.z_size

    def replace(self, **changes) -> "ModelConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        if not isinstance(d, dict):
            raise S2AGInputError("model config must be a JSON object; the weights file is damaged")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise S2AGInputError(
                f"model config has unknown keys {unknown}; the weights were written by a newer or "
                "different tool"
            )
        for k, v in d.items():
            want = type(getattr(cls, k))
            if not isinstance(v, want) or isinstance(v, bool) and want is not bool:
                raise S2AGInputError(f"model config: {k} should be {want.__name__}, got {v!r}")
        return cls(**d)


PRESETS = {
    "paper": ModelConfig(),
    "compact": ModelConfig(
        word_embed_dim=50, text_hidden=64, gru_hidden=128, gru_layers=2,
        disc_gru_hidden=32, disc_gru_layers=2,
    ),
}


def preset(name: str, **changes) -> ModelConfig:
    if name not in PRESETS:
        raise S2AGInputError(f"unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    return PRESETS[name].replace(**changes)


# --------------------------------------------------------------------------- layout

def _bn(prefix: str, n: int) -> dict:
    return {f"{prefix}.weight": (n,), f"{prefix}.bias": (n,), f"{prefix}.running_mean": (n,),
            f"{prefix}.running_var": (n,), f"{prefix}.num_batches_tracked": ()}


def _lin(prefix: str, n_in: int, n_out: int) -> dict:
    return {f"{prefix}.weight": (n_out, n_in), f"{prefix}.bias": (n_out,)}


def _conv1d(prefix: str, c_in: int, c_out: int, k: int) -> dict:
    return {f"{prefix}.weight": (c_out, c_in, k), f"{prefix}.bias": (c_out,)}


def _gru(prefix: str, n_in: int, hidden: int, layers: int) -> dict:
    out = {}
    for layer in range(layers):
        width = n_in if layer == 0 else 2 * hidden
        for sfx in ("", "_reverse"):
            out[f"{prefix}.weight_ih_l{layer}{sfx}"] = (3 * hidden, width)
            out[f"{prefix}.weight_hh_l{layer}{sfx}"] = (3 * hidden, hidden)
            out[f"{prefix}.bias_ih_l{layer}{sfx}"] = (3 * hidden,)
            out[f"{prefix}.bias_hh_l{layer}{sfx}"] = (3 * hidden,)
    return out


def _st_gcn(prefix: str, c_in: int, c_out: int, k_nodes: int, k_time: int = 9) -> dict:
    out = {
        f"{prefix}.gcn.conv.weight": (c_out * 5, c_in, k_time, 1),
        f"{prefix}.gcn.conv.bias": (c_out * 5,),
        f"{prefix}.tcn.2.weight": (c_out, c_out, k_time, k_nodes),
        f"{prefix}.tcn.2.bias": (c_out,),
        f"{prefix}.residual.0.weight": (c_out, c_in, 1, 1),
        f"{prefix}.residual.0.bias": (c_out,),
    }
    out.update(_bn(f"{prefix}.tcn.0", c_out))
    out.update(_bn(f"{prefix}.tcn.3", c_out))
    out.update(_bn(f"{prefix}.residual.1", c_out))
    return out


def _aff_encoder(prefix: str, c: int = 16, feat: int = 8) -> dict:
    out = _st_gcn(f"{prefix}.st_gcn1", 3, c, 5)
    out.update(_bn(f"{prefix}.batch_norm1", c * 9))
    out.update(_st_gcn(f"{prefix}.st_gcn2", 3 * c, c, 3))
    out.update(_bn(f"{prefix}.batch_norm2", 3 * c))
    out.update(_conv1d(f"{prefix}.conv3", 3 * c, c, 5))
    out.update(_bn(f"{prefix}.batch_norm3", c))
    out.update(_conv1d(f"{prefix}.conv4", c, feat, 3))
    out.update(_bn(f"{prefix}.batch_norm4", feat))
    return out


def tcn_aliases(cfg: ModelConfig) -> dict:
    """Reference TCN blocks hold conv1/conv2 also as net.0/net.4: alias -> canonical key."""
    out = {}
    for i in range(cfg.text_levels):
        base = f"text_encoder.tcn.network.{i}"
        for alias, canon in (("net.0", "conv1"), ("net.4", "conv2")):
            for p in ("bias", "weight_g", "weight_v"):
                out[f"{base}.{alias}.{p}"] = f"{base}.{canon}.{p}"
    return out


def expected_shapes(cfg: ModelConfig, part: str = "generator") -> dict:
    """Canonical (alias-free) state-dict keys -> shapes, in the reference's key names."""
    s: dict = {}
    if part == "generator":
        if cfg.hears_waveform:
            chans = [1, 16, 32, 64, 32]
            for i, (a, b) in enumerate(zip(chans[:-1], chans[1:])):
                s.update(_conv1d(f"audio_encoder.feat_extractor.{3 * i}", a, b, 15))
                if i < 3:
                    s.update(_bn(f"audio_encoder.feat_extractor.{3 * i + 1}", b))
        else:
            chans = [cfg.mfcc_frames, 64, 64, 48, cfg.n_poses]
            for i, (a, b) in enumerate(zip(chans[:-1], chans[1:])):
                s.update(_conv1d(f"audio_encoder.conv{i + 1}", a, b, 5 if i < 2 else 3))
                s.update(_bn(f"audio_encoder.batch_norm{i + 1}", b))
            s.update(_lin("audio_encoder.linear1", cfg.mfcc_rows, cfg.audio_feat))
        s["text_encoder.embedding.weight"] = (cfg.n_words, cfg.word_embed_dim)
        for i in range(cfg.text_levels):
            c_in = cfg.word_embed_dim if i == 0 else cfg.text_hidden
            base = f"text_encoder.tcn.network.{i}"
            for name, width in (("conv1", c_in), ("conv2", cfg.text_hidden)):
                s[f"{base}.{name}.bias"] = (cfg.text_hidden,)
                s[f"{base}.{name}.weight_g"] = (cfg.text_hidden, 1, 1)
                s[f"{base}.{name}.weight_v"] = (cfg.text_hidden, width, cfg.text_kernel)
            if c_in != cfg.text_hidden:
                s.update(_conv1d(f"{base}.downsample", c_in, cfg.text_hidden, 1))
        s.update(_lin("text_encoder.decoder", cfg.text_hidden, cfg.text_feat))
        if cfg.has_affective_encoder:
            s.update(_aff_encoder("aff_encoder", cfg.aff_channels, cfg.aff_feat))
        s["speaker_embedding.0.weight"] = (cfg.n_speakers, cfg.z_size)
        s.update(_lin("speaker_embedding.1", cfg.z_size, cfg.z_size))
        s.update(_lin("speaker_mu", cfg.z_size, cfg.z_size))
        s.update(_lin("speaker_log_var", cfg.z_size, cfg.z_size))
        s.update(_gru("gru", cfg.gru_input, cfg.gru_hidden, cfg.gru_layers))
        s.update(_lin("out.0", cfg.gru_hidden, cfg.out_hidden))
        s.update(_lin("out.2", cfg.out_hidden, cfg.pose_dim))
    elif part == "discriminator":
        h = cfg.disc_gru_hidden
        if not cfg.has_affective_encoder:
            s.update(_conv1d("pre_conv.0", cfg.pose_dim, 16, 3))
            s.update(_bn("pre_conv.1", 16))
            s.update(_conv1d("pre_conv.3", 16, 8, 3))
            s.update(_bn("pre_conv.4", 8))
            s.update(_conv1d("pre_conv.6", 8, 8, 3))
            s.update(_gru("gru", 8, h, cfg.disc_gru_layers))
            s.update(_lin("out", h, 1))
            s.update(_lin("out2", cfg.n_poses - 6, 1))
        else:
            s.update(_aff_encoder("aff_encoder", cfg.aff_channels, cfg.aff_feat))
            s.update(_gru("gru", cfg.aff_feat, h, cfg.disc_gru_layers))
            s.update(_lin("out", h, 1))
            s.update(_lin("out2", cfg.n_poses, 1))
    else:
        raise ValueError(f"unknown part {part!r}")
    return s
