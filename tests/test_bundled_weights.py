# SPDX-License-Identifier: GPL-3.0-or-later
"""The shipped generator loads in both engines and animates real speech."""

import numpy as np
import pytest

from model_runtime import backend, bundled
from model_runtime.generate import ASSETS_DIR, BUNDLED_WEIGHTS, Request, generate
from model_runtime.synthesis import Style
from model_runtime.weights import load_bundle

SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"
TEXT = (ASSETS_DIR / "speech" / "austen_0870.txt").read_text()


def test_the_bundled_models_fit_the_size_limit():
    assert set(BUNDLED_WEIGHTS) == set(bundled.NAMES)
    assert sum(m.path.stat().st_size for m in bundled.MODELS) <= 20 * 2**20
    for m in bundled.MODELS:
        assert load_bundle(m.path).config.variant == m.variant, m.name


@pytest.fixture(scope="module", params=sorted(BUNDLED_WEIGHTS))
def bundle(request):
    return load_bundle(BUNDLED_WEIGHTS[request.param])


def test_metadata_says_what_it_is(bundle):
    assert bundle.provenance["selection"]
    assert "CC BY-NC 4.0" in bundle.provenance["licence"]
    assert len(bundle.speakers) == bundle.config.n_speakers >= 2
    assert all("/" in name for name in bundle.speakers)  # (actor, style) labels
    assert bundle.provenance["corpus_sha256"]


@pytest.mark.slow
def test_both_engines_generate_the_same_motion_from_real_speech(bundle):
    request = Request(SPEECH, TEXT, n_samples=4, style=Style(speaker=3, seed=2))
    out = {name: generate(bundle, request, engine=backend.load_engine(
        bundle.config, bundle.generator, name)) for name in ("numpy", "torch")}
    a, b = out["numpy"].dir_vec, out["torch"].dir_vec
    assert a.shape == (4, 124, 27) and np.isfinite(a).all()
    assert np.abs(a - b).max() <= 1e-4
    wrist = a.reshape(4, -1, 9, 3)[:, :, [5, 8]]
    assert np.abs(np.diff(wrist, axis=1)).mean() > 1e-3  # it moves


@pytest.mark.slow
def test_styles_and_variation_change_the_motion(bundle):
    engine = backend.NumpyEngine(bundle.config, bundle.generator)
    run = lambda **kw: generate(bundle, Request(SPEECH, TEXT, n_samples=1, style=Style(**kw)),  # noqa: E731
                                engine=engine).dir_vec[0]
    assert np.abs(run(speaker=0, variation=0.0) - run(speaker=5, variation=0.0)).max() > 1e-3
    assert np.abs(run(speaker=0, seed=1) - run(speaker=0, seed=2)).max() > 1e-4


def test_quiet_speech_is_flagged_for_the_raw_wave_model_only():
    """The raw-wave encoder hears the level, so quiet speech gets a warning with that model;
    the MFCC model hears little of it and gets none. Speech at its own level gets none."""
    from model_runtime.audio import load_speech
    from model_runtime.generate import quiet_speech_warning

    wav = load_speech(SPEECH)[0]
    raw_wave, s2ag = (load_bundle(BUNDLED_WEIGHTS[m]) for m in ("raw_wave", "s2ag"))
    quiet = wav * 10 ** (-25 / 20)            # 25 dB down
    note = quiet_speech_warning(raw_wave, quiet)
    assert note and "dBFS while speaking" in note and "S2AG model" in note
    assert quiet_speech_warning(raw_wave, wav) is None
    assert quiet_speech_warning(s2ag, quiet) is None
