# SPDX-License-Identifier: GPL-3.0-or-later
"""Both engines reproduce the authors' reference forward pass (s2ag_parity.npz)."""

import json

import numpy as np
import pytest
import torch

from model_runtime.config import expected_shapes, preset, tcn_aliases
from model_runtime.engine_numpy import NumpyGenerator
from model_runtime.model_torch import (AffDiscriminator, ConvDiscriminator, PoseGenerator,
                                       canonical_tensors, load_tensors)
from support import NumpyDiscriminator

OUT_ATOL = 1e-5


@pytest.fixture(scope="module")
def fx(reference_dir):
    d = np.load(reference_dir / "s2ag_parity.npz")
    return {k: d[k] for k in d.files}


def _params(fx, prefix):
    return {k[len(prefix):]: v for k, v in fx.items() if k.startswith(prefix)}


def _canonical(params):
    aliases = tcn_aliases(preset("paper"))
    return {k: v for k, v in params.items() if k not in aliases}


def _rel(a, b):
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-12))


@pytest.fixture(scope="module")
def torch_models(fx):
    cfg = preset("paper")
    gen = PoseGenerator(cfg).eval()
    gen.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in
                         _params(fx, "param/").items()}, strict=True)
    disc = AffDiscriminator(cfg).eval()
    disc.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in
                          _params(fx, "disc_param/").items()}, strict=True)
    return gen, disc


def test_state_dict_layout_equals_reference(reference_dir):
    layout = json.loads((reference_dir / "s2ag_generator_state_dict.json").read_text())
    cfg = preset("paper")
    for part, module in (("generator", PoseGenerator(cfg)),
                         ("discriminator", AffDiscriminator(cfg))):
        ref = {e["key"]: tuple(e["shape"]) for e in layout[part]["state_dict"]}
        ours = {k: tuple(v.shape) for k, v in module.state_dict().items()}
        assert ours == ref
        assert sum(p.numel() for p in module.parameters()) == layout[part]["n_parameters"]
        canon = {k: s for k, s in ref.items() if k not in tcn_aliases(cfg)}
        assert expected_shapes(cfg, part) == canon


def test_gtc_parts_layout_equals_reference(reference_dir):
    layout = json.loads((reference_dir / "gtc_generator_state_dict.json").read_text())
    cfg = preset("paper", variant="no_affective")
    ref = {e["key"]: tuple(e["shape"]) for e in layout["gtc_conv_discriminator"]["state_dict"]}
    assert {k: tuple(v.shape) for k, v in ConvDiscriminator(cfg).state_dict().items()} == ref
    wav_ref = {e["key"]: tuple(e["shape"]) for e in layout["gtc_generator"]["state_dict"]
               if e["key"].startswith("audio_encoder.")}
    gen = PoseGenerator(preset("paper", variant="no_mfcc"))
    assert {k: tuple(v.shape) for k, v in gen.state_dict().items()
            if k.startswith("audio_encoder.")} == wav_ref


@pytest.mark.slow
def test_torch_generator_matches_reference(fx, torch_models):
    gen, disc = torch_models
    mids = {}

    def record(name):
        def hook(module, inputs, output):
            output = output[0] if isinstance(output, tuple) else output  # the GRU returns (out, h)
            mids[name] = (inputs[0].detach().clone(), output.detach().clone())
        return hook

    hooks = [m.register_forward_hook(record(name)) for name, m in gen.named_modules() if name]
    with torch.no_grad():
        out = gen(*(torch.from_numpy(fx[f"in/{k}"]) for k in
                    ("pre_seq", "text", "mfcc", "vid_indices")), eps=torch.from_numpy(fx["in/eps"]))
        p = disc(out[0])
    for h in hooks:
        h.remove()
    for name, value in zip(("dir_vec", "z", "z_mu", "z_log_var"), out):
        assert np.abs(value.numpy() - fx[f"out/{name}"]).max() <= OUT_ATOL, name
    assert np.abs(p.numpy() - fx["out/disc"]).max() <= OUT_ATOL
    checked = 0
    for key, ref in fx.items():
        if not key.startswith("mid/"):
            continue
        name, _, which = key[4:].partition(":")
        got = mids[name][0 if which == "input" else 1].numpy().reshape(ref.shape)
        assert _rel(got, ref) <= 1e-5, key
        checked += 1
    assert checked == sum(k.startswith("mid/") for k in fx)


def test_numpy_generator_matches_reference(fx):
    cfg = preset("paper")
    gen = NumpyGenerator(cfg, _canonical(_params(fx, "param/")))
    dir_vec, z, mu, log_var = gen.forward(fx["in/pre_seq"], fx["in/text"], fx["in/mfcc"],
                                          fx["in/vid_indices"], fx["in/eps"])
    for name, value in (("dir_vec", dir_vec), ("z", z), ("z_mu", mu), ("z_log_var", log_var)):
        assert value.dtype == np.float32
        assert np.abs(value - fx[f"out/{name}"]).max() <= OUT_ATOL, name
    # the intermediates the engine exposes as separate stages
    assert _rel(gen.audio_encoder(fx["in/mfcc"]), fx["mid/audio_encoder"]) <= 1e-5
    assert _rel(gen.text_encoder(fx["in/text"]), fx["mid/text_encoder"]) <= 1e-5
    aff = gen.aff_encoder(fx["in/pre_seq"][..., :27])
    assert _rel(aff, fx["mid/aff_encoder"]) <= 1e-5
    # the engine's frames are time-major, node-major: (B, T, 9 bones * C) for (B, C, T, 9)
    st_gcn1 = gen.aff_encoder.st_gcn1(fx["in/pre_seq"][..., :27])
    assert _rel(st_gcn1.reshape(3, 34, 9, -1).transpose(0, 3, 1, 2),
                fx["mid/aff_encoder.st_gcn1"]) <= 1e-5
    gru_out = gen.gru(fx["mid/gru:input"])
    assert _rel(gru_out, fx["mid/gru"]) <= 1e-5


@pytest.mark.slow
def test_numpy_affective_encoder_on_seed_frames_matches_torch(fx, torch_models):
    """The decoder's affective input is 4 seed frames, then zeros: the engine computes only the
    frames the seed reaches and takes the rest from a cached all-zero run. Same as torch's full
    pass, for seeds of 1 and 4 frames, the longest seed that still takes the short path (14
    frames: its reach, 13 + 19, ends one frame before the window's end), the first that does
    not, and an input that moves everywhere; batches of 1 and 5."""
    gen = NumpyGenerator(preset("paper"), _canonical(_params(fx, "param/")))
    rng = np.random.default_rng(3)
    for batch, moving in ((5, 1), (1, 4), (5, 4), (5, 14), (1, 15), (5, 34)):
        seq = np.zeros((batch, 34, 27), np.float32)
        seq[:, :moving] = rng.standard_normal((batch, moving, 27))
        with torch.no_grad():
            ref = torch_models[0].aff_encoder(torch.from_numpy(seq)).numpy()
        assert _rel(gen.aff_encoder(seq), ref) <= 1e-5, moving
    assert (34, 27) in gen.aff_encoder._zero_cache   # the seed-only inputs took the short path


def test_numpy_discriminator_matches_reference(fx):
    disc = NumpyDiscriminator(preset("paper"), _params(fx, "disc_param/"))
    p = disc(fx["out/dir_vec"])
    assert p.shape == (3, 1)
    assert np.abs(p - fx["out/disc"]).max() <= OUT_ATOL


def test_constraint_bit_is_ignored_like_the_reference(fx):
    gen = NumpyGenerator(preset("paper"), _canonical(_params(fx, "param/")))
    pre = fx["in/pre_seq"].copy()
    pre[..., 27] = 1 - pre[..., 27]
    a = gen.forward(fx["in/pre_seq"], fx["in/text"], fx["in/mfcc"], fx["in/vid_indices"],
                    fx["in/eps"])[0]
    b = gen.forward(pre, fx["in/text"], fx["in/mfcc"], fx["in/vid_indices"], fx["in/eps"])[0]
    assert np.array_equal(a, b)


@pytest.mark.parametrize("name", [pytest.param("paper", marks=pytest.mark.slow), "compact"])
@pytest.mark.parametrize("variant", ["s2ag", "no_mfcc", "no_affective"])
def test_numpy_equals_torch_on_random_inputs(name, variant):
    torch.manual_seed(7)
    cfg = preset(name, variant=variant, n_words=40, n_speakers=6)
    gen = PoseGenerator(cfg)
    disc = (ConvDiscriminator if variant == "no_affective" else AffDiscriminator)(cfg)
    _randomise_batchnorm(gen)
    _randomise_batchnorm(disc)
    gen.eval()
    disc.eval()
    b = 4
    rng = np.random.default_rng(3)
    pre = np.zeros((b, 34, 28), np.float32)
    pre[:, :4, :27] = rng.normal(0, 0.3, (b, 4, 27))
    pre[:, :4, 27] = 1
    words = rng.integers(0, cfg.n_words, (b, 34))
    audio = (rng.normal(0, 0.1, (b, 36266)) if variant == "no_mfcc"
             else rng.normal(0, 0.05, (b, 37, 71))).astype(np.float32)
    vid = rng.integers(0, cfg.n_speakers, b)
    eps = rng.normal(size=(b, 16)).astype(np.float32)
    with torch.no_grad():
        ref = gen(torch.from_numpy(pre), torch.from_numpy(words), torch.from_numpy(audio),
                  torch.from_numpy(vid), eps=torch.from_numpy(eps))[0].numpy()
        ref_p = disc(torch.from_numpy(ref)).numpy()
    ng = NumpyGenerator(cfg, canonical_tensors(gen))
    out = ng.forward(pre, words, audio, vid, eps)[0]
    assert np.abs(out - ref).max() <= OUT_ATOL
    assert np.abs(NumpyDiscriminator(cfg, canonical_tensors(disc))(ref) - ref_p).max() <= OUT_ATOL
    # and the canonical tensors load back into a fresh torch model unchanged
    again = load_tensors(PoseGenerator(cfg).eval(), canonical_tensors(gen))
    with torch.no_grad():
        out2 = again(torch.from_numpy(pre), torch.from_numpy(words), torch.from_numpy(audio),
                     torch.from_numpy(vid), eps=torch.from_numpy(eps))[0].numpy()
    assert np.array_equal(out2, ref)


def _randomise_batchnorm(module):
    """Non-trivial running statistics, so folding BatchNorm is really tested."""
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.normal_(0, 0.3, generator=g)
                m.running_var.uniform_(0.5, 2.0, generator=g)
                m.weight.uniform_(0.5, 1.5, generator=g)
                m.bias.normal_(0, 0.2, generator=g)
