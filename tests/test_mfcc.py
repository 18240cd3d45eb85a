# SPDX-License-Identifier: GPL-3.0-or-later
"""The numpy MFCC feature against the reference fixtures, librosa and itself (batched).

Tolerances: errors are measured relative to the largest magnitude of the array compared.
Every stage matches the fixture to float32 rounding (<= 3e-7 of the array's max); the
37-row feature (max |value| ~0.1) to 5e-8 absolute. Tests whose names contain "librosa"
import librosa inside the test; the rest need numpy only.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from model_runtime import S2AGInputError
from model_runtime import audio, mfcc

STAGE_RTOL = 3e-7  # float32 rounding of the fixture, relative to each array's max
FEATURE_ATOL = 5e-8  # on values up to ~0.1: about 5e-7 relative
LIBROSA_RTOL = 1e-6  # numpy vs librosa on real speech, relative to the feature's max


def max_relative_error(got: np.ndarray, expected: np.ndarray) -> float:
    expected = np.asarray(expected, dtype=np.float64)
    return float(np.abs(np.asarray(got, np.float64) - expected).max() / np.abs(expected).max())


@pytest.fixture(scope="module")
def ref(reference_dir: Path):
    with np.load(reference_dir / "mfcc_reference.npz") as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def speech_16k(data_dir: Path) -> dict[str, np.ndarray]:
    """Every real speech clip at 16 kHz (LJSpeech resampled with our resampler)."""
    manifest = json.loads((data_dir / "speech" / "manifest.json").read_text())
    clips = {}
    for clip in manifest["clips"]:
        signal, rate = audio.load_speech(data_dir / "speech" / clip["path"])
        assert rate == 16000
        clips[clip["id"]] = signal
    assert len(clips) == 13
    return clips


# --------------------------------------------------------------------------------------------
# Against the reference fixture


def test_fixture_describes_the_setup_we_reproduce(ref):
    assert int(ref["sr"]) == mfcc.SAMPLE_RATE and int(ref["num_mfcc"]) == mfcc.N_MFCC
    assert ref["wav_infer_window"].size == mfcc.WINDOW_SAMPLES
    np.testing.assert_array_equal(ref["wav_infer_window"], ref["wav"][:mfcc.WINDOW_SAMPLES])


def test_mel_filterbank_is_bit_identical_to_the_fixture(ref):
    bank = mfcc.mel_filterbank()
    assert bank.shape == (128, 1025) and bank.dtype == np.float32
    np.testing.assert_array_equal(bank, ref["mel_filterbank"])
    assert mfcc.mel_filterbank() is bank  # cached
    with pytest.raises(ValueError):
        bank[0, 0] = 1.0  # read-only: a caller cannot corrupt the cache


def test_mel_scale_round_trips_and_has_its_knee_at_1khz():
    hz = np.array([0.0, 200.0, 999.0, 1000.0, 4321.0, 8000.0])
    np.testing.assert_allclose(mfcc.mel_to_hz(mfcc.hz_to_mel(hz)), hz, rtol=1e-12, atol=1e-9)
    assert mfcc.hz_to_mel(1000.0) == pytest.approx(15.0)
    assert mfcc.hz_to_mel(600.0) == pytest.approx(9.0)


@pytest.mark.parametrize("stage, key", [
    ("stft_power", "stft_power_infer"),
    ("mel_power", "mel_power_infer"),
    ("log_mel_db", "log_mel_db_infer"),
    ("raw_mfcc", "raw_mfcc_infer"),
])
def test_every_stage_matches_the_fixture(ref, stage, key):
    got = mfcc.mfcc_stages(ref["wav_infer_window"])[stage]
    assert got.shape == ref[key].shape
    assert max_relative_error(got, ref[key]) < STAGE_RTOL


def test_log_mel_matches_in_db_and_is_floored_80_db_below_its_max(ref):
    log_mel = mfcc.mfcc_stages(ref["wav_infer_window"])["log_mel_db"]
    assert np.abs(log_mel - ref["log_mel_db_infer"]).max() < 1e-5  # dB
    # The fixture never reaches the floor; trailing digital silence does.
    padded = np.concatenate((ref["wav"][:20000], np.zeros(16266, np.float32)))
    log_mel = mfcc.mfcc_stages(padded)["log_mel_db"]
    assert log_mel.min() == pytest.approx(log_mel.max() - 80.0, abs=1e-9)
    assert (log_mel[:, -10:] == log_mel.min()).all()


@pytest.mark.parametrize("pad_mode", ["constant", "reflect"])
def test_raw_mfcc_of_the_whole_wave_matches(ref, pad_mode):
    suffix = "" if pad_mode == "constant" else "_reflect"
    for wave_key, key in (("wav", "raw_mfcc_full"), ("wav_infer_window", "raw_mfcc_infer")):
        got = mfcc.mfcc_stages(ref[wave_key], pad_mode)["raw_mfcc"]
        assert max_relative_error(got, ref[key + suffix]) < STAGE_RTOL, key + suffix


@pytest.mark.parametrize("key, n_samples, crop, pad_mode", [
    ("feat_full", None, None, "constant"),
    ("feat_infer", 36266, None, "constant"),
    ("feat_train_uncropped", 44800, None, "constant"),
    ("feat_train_crop71", 44800, 71, "constant"),
    ("feat_infer_reflect", 36266, None, "reflect"),
    ("feat_train_crop71_reflect", 44800, 71, "reflect"),
])
def test_feature_matches_the_fixture(ref, key, n_samples, crop, pad_mode):
    feature = mfcc.mfcc_feature(ref["wav"][:n_samples], pad_mode)[:, :crop]
    assert feature.dtype == np.float32 and feature.shape == ref[key].shape
    np.testing.assert_allclose(feature, ref[key], rtol=0, atol=FEATURE_ATOL)


def test_feature_rows_are_mfcc_and_coefficient_axis_differences(ref):
    feature = mfcc.mfcc_feature(ref["wav_infer_window"]).astype(np.float64)
    m = mfcc.mfcc_stages(ref["wav_infer_window"])["raw_mfcc"] / 1000
    assert feature.shape == (37, 71)
    np.testing.assert_allclose(feature[:14], m, atol=1e-8)
    np.testing.assert_allclose(feature[14:26], m[2:] - m[1:-1], atol=1e-8)
    d1 = m[2:] - m[1:-1]
    np.testing.assert_allclose(feature[26:], d1[1:] - d1[:-1], atol=1e-8)


def test_constant_and_reflect_differ_only_at_the_edges(ref):
    constant = mfcc.mfcc_feature(ref["wav_infer_window"])
    reflect = mfcc.mfcc_feature(ref["wav_infer_window"], "reflect")
    differing = np.flatnonzero(np.abs(constant - reflect).max(axis=0) > 1e-6)
    assert differing.tolist() == [0, 1, 69, 70]


@pytest.mark.parametrize("n", [1, 100, 511, 512, 513, 2047, 2048, 5000, 36266, 36267, 44800])
def test_frame_count_is_one_plus_n_over_hop(n):
    signal = np.sin(np.arange(n) * 0.05).astype(np.float32) * 0.5
    assert mfcc.frame_count(n) == 1 + n // 512
    assert mfcc.mfcc_feature(signal).shape == (37, 1 + n // 512)


def test_float32_and_float64_input_agree(ref):
    wave32 = ref["wav_infer_window"]
    np.testing.assert_allclose(mfcc.mfcc_feature(wave32), mfcc.mfcc_feature(wave32.astype(float)),
                               atol=1e-9)


# --------------------------------------------------------------------------------------------
# Against librosa


@pytest.mark.parametrize("key, pad_mode", [("feat_full", "constant"), ("feat_infer", "constant"),
                                           ("feat_infer_reflect", "reflect")])
def test_librosa_reference_path_reproduces_the_fixture(ref, key, pad_mode):
    wave = ref["wav"] if key == "feat_full" else ref["wav_infer_window"]
    feature = mfcc.mfcc_feature_librosa(wave, pad_mode)
    assert feature.dtype == np.float32 and feature.shape == ref[key].shape
    np.testing.assert_allclose(feature, ref[key], rtol=0, atol=3e-8)


def test_librosa_filterbank_equals_ours():
    import librosa

    np.testing.assert_array_equal(librosa.filters.mel(sr=16000, n_fft=2048), mfcc.mel_filterbank())


@pytest.mark.parametrize("pad_mode", ["constant", "reflect"])
def test_numpy_equals_librosa_on_all_real_speech(speech_16k, pad_mode):
    worst = 0.0
    for clip_id, signal in speech_16k.items():
        ours = mfcc.mfcc_feature(signal, pad_mode)
        theirs = mfcc.mfcc_feature_librosa(signal, pad_mode)
        assert ours.shape == theirs.shape == (37, 1 + signal.size // 512), clip_id
        error = max_relative_error(ours, theirs)
        assert error < LIBROSA_RTOL, clip_id
        worst = max(worst, error)
    assert worst > 0  # a real comparison, not the same code twice


def test_numpy_stages_equal_librosa_stages_on_real_speech(speech_16k):
    import librosa

    signal = next(iter(speech_16k.values()))
    stages = mfcc.mfcc_stages(signal)
    power = np.abs(librosa.stft(signal)) ** 2
    mel = librosa.feature.melspectrogram(y=signal, sr=16000)
    assert max_relative_error(stages["stft_power"], power) < STAGE_RTOL
    assert max_relative_error(stages["mel_power"], mel) < STAGE_RTOL
    assert max_relative_error(stages["log_mel_db"], librosa.power_to_db(mel)) < STAGE_RTOL


# --------------------------------------------------------------------------------------------
# The batched window path


def _window(signal: np.ndarray, start: int, n: int = mfcc.WINDOW_SAMPLES) -> np.ndarray:
    window = np.zeros(n, np.float32)
    part = signal[start:start + n]
    window[:part.size] = part
    return window


def test_window_features_equal_per_window_features(speech_16k):
    signal = np.concatenate(list(speech_16k.values()))  # ~75 s of real speech
    starts = np.array([0, 32000, 777, 123456, signal.size - 40000, signal.size - 5000,
                       signal.size - 1, signal.size])
    batched = mfcc.window_features(signal, starts)
    assert batched.shape == (starts.size, 37, 71) and batched.dtype == np.float32
    for index, start in enumerate(starts):
        single = mfcc.mfcc_feature(_window(signal, start))
        np.testing.assert_allclose(batched[index], single, rtol=0, atol=1e-8)


def test_each_window_is_clipped_against_its_own_maximum():
    rng = np.random.default_rng(3)
    loud = rng.standard_normal(mfcc.WINDOW_SAMPLES) * 0.3
    quiet = rng.standard_normal(mfcc.WINDOW_SAMPLES) * 1e-5
    signal = np.concatenate((loud, quiet))
    batched = mfcc.window_features(signal, [0, mfcc.WINDOW_SAMPLES])
    quiet_alone = mfcc.mfcc_feature(quiet)
    np.testing.assert_allclose(batched[1], quiet_alone, rtol=0, atol=1e-8)
    # Clipping against the loud window's max (a batch-wide max) would flatten the quiet one.
    whole = mfcc.mfcc_stages(signal)["log_mel_db"]
    assert whole.min() > mfcc.mfcc_stages(quiet)["log_mel_db"].min()


def test_window_features_match_the_long_synthesis_fixture(reference_dir):
    with np.load(reference_dir / "long_synthesis_reference.npz") as data:
        clip_audio, expected = data["clip_audio"], data["window_mfcc"]
    spec = json.loads((reference_dir / "long_synthesis_reference.json").read_text())
    starts = [window["audio_start"] for window in spec["example"]["per_window"]]
    assert starts == [0, 32000, 64000]
    got = mfcc.window_features(clip_audio, starts)
    np.testing.assert_allclose(got, expected, rtol=0, atol=FEATURE_ATOL)


def test_window_features_reflect_mode_and_other_lengths(ref):
    wave = ref["wav"]
    reflect = mfcc.window_features(wave, [0], pad_mode="reflect")[0]
    np.testing.assert_allclose(reflect, ref["feat_infer_reflect"], rtol=0, atol=FEATURE_ATOL)
    train = mfcc.window_features(wave, [0], n_samples=44800)[0]
    np.testing.assert_allclose(train, ref["feat_train_uncropped"], rtol=0, atol=FEATURE_ATOL)
    assert mfcc.window_features(wave, np.array([], dtype=int)).shape == (0, 37, 71)


def test_all_zero_window_is_deterministic_and_finite():
    feature = mfcc.window_features(np.full(1000, 0.1, np.float32), [1000])[0]
    assert np.isfinite(feature).all()
    # log10(amin) = -100 dB everywhere: only coefficient 0 is non-zero.
    assert feature[0] == pytest.approx(np.full(71, -100 * np.sqrt(128) / 1000), abs=1e-6)
    np.testing.assert_allclose(feature[1:], 0.0, atol=1e-7)


def test_window_features_is_fast_for_a_minute_of_speech():
    signal = (np.random.default_rng(5).standard_normal(60 * 16000) * 0.1).astype(np.float32)
    starts = np.arange(30) * 32000  # the reference's 2 s stride: 30 windows
    mfcc.window_features(signal, starts)  # warm the caches
    best = min(_timed(mfcc.window_features, signal, starts) for _ in range(3))
    # ~70 ms on a 2-core CI box, ~2/3 of it numpy's own rfft; a per-window Python loop or a
    # dense filterbank product would be several times slower.
    assert best < 1.0


def _timed(function, *args) -> float:
    start = time.perf_counter()
    function(*args)
    return time.perf_counter() - start


# --------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize("signal, expected", [
    (np.zeros(0, np.float32), "empty"),
    (np.zeros((100, 2), np.float32), "1-D"),
    (np.zeros(100, np.int16), "floating-point"),
    (np.array([0.0, np.nan, 0.1]), "NaN"),
    (np.array([0.0, np.inf, 0.1]), "NaN or infinite"),
])
def test_bad_signals_raise_input_error(signal, expected):
    for compute in (mfcc.mfcc_feature, mfcc.mfcc_stages,
                    lambda s: mfcc.window_features(s, [0])):
        with pytest.raises(S2AGInputError, match=expected):
            compute(signal)


def test_bad_options_raise_input_error():
    signal = np.full(5000, 0.1, np.float32)
    with pytest.raises(S2AGInputError, match="pad_mode"):
        mfcc.mfcc_feature(signal, "edge")
    with pytest.raises(S2AGInputError, match=r"lie in \[0, 5000\]"):
        mfcc.window_features(signal, [0, 5001])
    with pytest.raises(S2AGInputError, match=r"lie in \[0, 5000\]"):
        mfcc.window_features(signal, [-1])
    with pytest.raises(S2AGInputError, match="integer sample indices"):
        mfcc.window_features(signal, [0.5])
    with pytest.raises(S2AGInputError, match="integer sample indices"):
        mfcc.window_features(signal, [[0]])
    for n_samples in (0, -5, 36266.0, True):
        with pytest.raises(S2AGInputError, match="window length"):
            mfcc.window_features(signal, [0], n_samples=n_samples)
