# SPDX-License-Identifier: GPL-3.0-or-later
"""Audio input: WAV decoding, mono mix-down, 16 kHz resampling and the speech checks.

Tests whose names contain librosa, soxr or scipy import those packages inside the test; the
rest need numpy only (so `-k "not librosa and not soxr and not scipy"` runs on any numpy).
"""

from __future__ import annotations

import json
import struct
import wave
from pathlib import Path

import numpy as np
import pytest

from model_runtime import S2AGInputError
from model_runtime import audio
from support import resampling_filter

RNG = np.random.default_rng(7)


# --------------------------------------------------------------------------------------------
# Helpers: writing WAV files of every kind with numpy


def write_pcm(path: Path, ints: np.ndarray, width: int, rate: int = 16000) -> Path:
    """Integer samples (frames, channels) as a PCM WAV through the stdlib writer."""
    ints = np.asarray(ints).reshape(len(ints), -1)
    if width == 1:
        payload = (ints + 128).astype(np.uint8).tobytes()
    elif width == 3:
        little = ints.astype("<i4").view(np.uint8).reshape(*ints.shape, 4)
        payload = little[..., :3].tobytes()
    else:
        payload = ints.astype(f"<i{width}").tobytes()
    with wave.open(str(path), "wb") as writer:
        writer.setnchannels(ints.shape[1])
        writer.setsampwidth(width)
        writer.setframerate(rate)
        writer.writeframes(payload)
    return path


def write_riff(path: Path, payload: bytes, *, tag: int, channels: int, bits: int,
               rate: int = 16000, extensible: bool = False,
               extra_chunks: tuple[tuple[bytes, bytes], ...] = ()) -> Path:
    """A hand-made RIFF/WAVE file: optional extra chunks before 'data', odd sizes padded."""
    block = channels * bits // 8
    fmt = struct.pack("<HHIIHH", 0xFFFE if extensible else tag, channels, rate, rate * block,
                      block, bits)
    if extensible:  # cbSize, valid bits, channel mask, sub-format GUID (tag + fixed tail)
        fmt += struct.pack("<HHI", 22, bits, 0) + struct.pack("<H", tag)
        fmt += b"\x00\x00\x00\x00\x10\x00\x80\x00\x00\xaa\x00\x38\x9b\x71"
    body = b"WAVE"
    for chunk_id, data in ((b"fmt ", fmt), *extra_chunks, (b"data", payload)):
        body += chunk_id + struct.pack("<I", len(data)) + data + b"\x00" * (len(data) & 1)
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)
    return path


def speech_clips(data_dir: Path) -> list[Path]:
    manifest = json.loads((data_dir / "speech" / "manifest.json").read_text())
    return [data_dir / "speech" / clip["path"] for clip in manifest["clips"]]


def snr_db(reference: np.ndarray, test: np.ndarray) -> float:
    """Energy of `reference` over energy of `test - reference`, in dB (real or complex)."""
    reference = np.asarray(reference, dtype=np.complex128)
    error = np.asarray(test, dtype=np.complex128) - reference
    return float(10 * np.log10(np.sum(np.abs(reference) ** 2) / np.sum(np.abs(error) ** 2)))


# --------------------------------------------------------------------------------------------
# Decoding


@pytest.mark.parametrize("width", [1, 2, 3, 4])
def test_pcm_widths_decode_to_exact_full_scale_floats(tmp_path, width):
    bits = 8 * width
    full = 2 ** (bits - 1)
    ints = np.concatenate(([-full, full - 1, 0, 1, -1], RNG.integers(-full, full, 995)))
    path = write_pcm(tmp_path / f"pcm{bits}.wav", ints, width, rate=22050)
    samples, rate = audio.read_wav(path)
    assert rate == 22050
    assert samples.dtype == np.float32 and samples.shape == (1000, 1)
    np.testing.assert_array_equal(samples[:, 0], (ints / full).astype(np.float32))
    assert samples[0, 0] == -1.0 and samples[1, 0] <= 1.0  # 32-bit max rounds to 1.0f


@pytest.mark.parametrize("bits", [32, 64])
@pytest.mark.parametrize("extensible", [False, True])
def test_float_wavs_decode_exactly(tmp_path, bits, extensible):
    values = RNG.uniform(-1, 1, (777, 2)).astype(f"<f{bits // 8}")
    path = write_riff(tmp_path / "float.wav", values.tobytes(), tag=3, channels=2, bits=bits,
                      rate=44100, extensible=extensible)
    samples, rate = audio.read_wav(path)
    assert rate == 44100 and samples.shape == (777, 2) and samples.dtype == np.float32
    np.testing.assert_array_equal(samples, values.astype(np.float32))


def test_extensible_24_bit_pcm_and_extra_chunks(tmp_path):
    ints = RNG.integers(-2 ** 23, 2 ** 23, (500, 3))
    little = ints.astype("<i4").view(np.uint8).reshape(500, 3, 4)[..., :3]
    # An odd-sized LIST chunk before 'data' checks the pad byte is skipped.
    path = write_riff(tmp_path / "ext24.wav", little.tobytes(), tag=1, channels=3, bits=24,
                      rate=48000, extensible=True, extra_chunks=((b"LIST", b"INFOodd"),))
    samples, rate = audio.read_wav(path)
    assert rate == 48000 and samples.shape == (500, 3)
    np.testing.assert_array_equal(samples, (ints / 2 ** 23).astype(np.float32))


def test_12_bit_samples_in_16_bit_containers_decode(tmp_path):
    ints = RNG.integers(-2048, 2048, (300, 2)) * 16  # left-justified, low 4 bits zero
    path = write_riff(tmp_path / "pcm12.wav", ints.astype("<i2").tobytes(), tag=1, channels=2,
                      bits=12, extensible=True)
    with open(path, "r+b") as handle:  # block align: 2 channels x 2 bytes
        handle.seek(32)
        handle.write(struct.pack("<H", 4))
    samples, _ = audio.read_wav(path)
    np.testing.assert_array_equal(samples, (ints / 32768).astype(np.float32))


@pytest.mark.parametrize("channels", [2, 6])
def test_multichannel_is_averaged_to_mono(tmp_path, channels):
    ints = RNG.integers(-20000, 20000, (4000, channels))
    path = write_pcm(tmp_path / "multi.wav", ints, 2)
    mono, rate = audio.load_wav_mono(path)
    assert rate == 16000 and mono.shape == (4000,) and mono.dtype == np.float32
    np.testing.assert_allclose(mono, ints.mean(axis=1) / 32768, rtol=0, atol=1e-7)


def test_truncated_data_keeps_whole_frames(tmp_path):
    values = RNG.uniform(-1, 1, (100, 2)).astype("<f4")
    path = write_riff(tmp_path / "cut.wav", values.tobytes(), tag=3, channels=2, bits=32)
    path.write_bytes(path.read_bytes()[:-6])  # cut into the last frame, header not updated
    samples, _ = audio.read_wav(path)
    np.testing.assert_array_equal(samples, values[:99])


def test_a_cut_off_wav_is_named_with_what_it_promised_and_holds(tmp_path):
    ints = RNG.integers(-20000, 20000, 16000)
    whole = write_pcm(tmp_path / "whole.wav", ints, 2)        # 1 s at 16 kHz
    assert audio.wav_truncation(whole) is None
    cut = tmp_path / "cut.wav"
    cut.write_bytes(whole.read_bytes()[:-8000])               # the last 0.25 s lost
    note = audio.wav_truncation(cut)
    assert "ends early" in note and "promises 1.00 s" in note and "holds 0.75 s" in note
    streamed = bytearray(whole.read_bytes()[:-8000])
    streamed[40:44] = struct.pack("<I", 0xFFFFFFFF)           # a streaming writer's size
    (tmp_path / "streamed.wav").write_bytes(bytes(streamed))
    assert audio.wav_truncation(tmp_path / "streamed.wav") is None
    assert audio.wav_truncation(tmp_path / "missing.wav") is None


def test_real_speech_files_decode(data_dir):
    for path in speech_clips(data_dir):
        samples, rate = audio.read_wav(path)
        with wave.open(str(path)) as reader:
            expected = np.frombuffer(reader.readframes(reader.getnframes()), "<i2") / 32768
            assert rate == reader.getframerate()
        np.testing.assert_array_equal(samples[:, 0], expected.astype(np.float32))


# --------------------------------------------------------------------------------------------
# Unreadable files: always S2AGInputError naming the file


def _bad_file_cases(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Case -> (file, what the message must say). File names avoid the expected words."""
    good = RNG.uniform(-0.5, 0.5, 1000).astype("<f4").tobytes()
    files = {case: tmp_path / f"case{index}.wav" for index, case in enumerate([
        "missing", "zero bytes", "text", "flac", "mp3", "short header", "no data", "no fmt",
        "adpcm", "float16", "pcm48", "zero channels"])}
    expected = {
        "missing": "cannot open", "directory": "cannot open", "zero bytes": "empty (0 bytes)",
        "text": "not a WAV file", "flac": "FLAC audio, not WAV", "mp3": "MP3 audio, not WAV",
        "short header": "'fmt ' chunk is too short", "no data": "no 'data' chunk",
        "no fmt": "no 'fmt ' chunk", "adpcm": "IMA ADPCM", "float16": "16-bit float",
        "pcm48": "48-bit PCM", "zero channels": "0 channels",
    }
    files["directory"] = tmp_path
    files["zero bytes"].write_bytes(b"")
    files["text"].write_text("these are my notes, not audio\n" * 10)
    files["flac"].write_bytes(b"fLaC" + bytes(100))
    files["mp3"].write_bytes(b"ID3\x04" + bytes(100))
    files["short header"].write_bytes(b"RIFF\x24\x00\x00\x00WAVEfmt \x10\x00\x00\x00\x01\x00")
    raw = write_riff(files["no data"], good, tag=3, channels=1, bits=32).read_bytes()
    files["no data"].write_bytes(raw[:raw.index(b"data")])
    files["no fmt"].write_bytes(b"RIFF\x0c\x00\x00\x00WAVEdata\x00\x00\x00\x00")
    write_riff(files["adpcm"], good, tag=0x11, channels=1, bits=4)
    write_riff(files["float16"], good, tag=3, channels=1, bits=16)
    write_riff(files["pcm48"], good[:996], tag=1, channels=1, bits=48, extensible=True)
    write_riff(files["zero channels"], good, tag=3, channels=0, bits=32)
    return {case: (files[case], expected[case]) for case in expected}


def test_unreadable_files_raise_input_error_naming_the_file(tmp_path):
    for case, (path, expected) in _bad_file_cases(tmp_path).items():
        with pytest.raises(S2AGInputError) as caught:
            audio.read_wav(path)
        message = str(caught.value)
        assert str(path) in message, (case, message)
        assert expected in message.replace(str(path), ""), (case, message)
        assert isinstance(caught.value, ValueError)
        with pytest.raises(S2AGInputError, match="cannot|corrupt|not a WAV|file|bit"):
            audio.load_speech(path)


# --------------------------------------------------------------------------------------------
# validate_speech


def _speech(data_dir: Path) -> np.ndarray:
    return audio.load_wav_mono(speech_clips(data_dir)[0])[0]


def test_real_speech_passes_validation(data_dir):
    for path in speech_clips(data_dir):
        signal, rate = audio.load_wav_mono(path)
        audio.validate_speech(signal, rate)
        # Peak-normalised clean speech has isolated peak samples, not flat tops.
        normalised = signal / np.abs(signal).max()
        assert audio.clipped_fraction(normalised) < 1e-4
        audio.validate_speech(normalised, rate)


@pytest.mark.parametrize("case, signal, expected", [
    ("empty", np.zeros(0, np.float32), "empty"),
    ("too short", np.full(800, 0.1, np.float32) * np.sign(np.sin(np.arange(800))), "ms long"),
    ("zeros", np.zeros(32000, np.float32), "silent"),
    ("-100 dBFS hiss", (RNG.standard_normal(32000) * 1e-5).astype(np.float32), "silent"),
    ("DC offset only", np.full(32000, 0.3, np.float32), "silent"),
    ("NaN", np.where(np.arange(32000) == 5000, np.nan, 0.1).astype(np.float32), "NaN"),
    ("Inf", np.where(np.arange(32000) == 7, np.inf, 0.1), "NaN or infinite"),
    ("int16", np.zeros(32000, np.int16), "floating-point"),
    ("stereo", np.zeros((32000, 2), np.float32), "1-D"),
    ("complex", np.zeros(32000, np.complex64), "floating-point"),
    ("integer-scaled float", (RNG.standard_normal(32000) * 8000).astype(np.float32),
     "mis-scaled"),
])
def test_bad_signals_raise_clear_errors(case, signal, expected):
    with pytest.raises(S2AGInputError, match=expected):
        audio.validate_speech(signal, 16000)


@pytest.mark.parametrize("rate, expected", [
    (0, "positive integer"), (-16000, "positive integer"), (16000.0, "positive integer"),
    (True, "positive integer"), (4000, "too low"),
])
def test_bad_sample_rates(rate, expected):
    with pytest.raises(S2AGInputError, match=expected):
        audio.validate_speech(np.full(32000, 0.1, np.float32), rate)


def test_faint_hiss_is_silent_even_when_a_few_peaks_pass_the_peak_floor():
    hiss = (np.random.default_rng(1).standard_normal(32000) * 2.5e-5).astype(np.float32)
    assert np.abs(hiss).max() > audio.SILENT_PEAK
    with pytest.raises(S2AGInputError, match=r"silent \(peak -\d+ dBFS, RMS -9\d dBFS\)"):
        audio.validate_speech(hiss, 16000)


def test_heavy_clipping_is_an_error_mild_clipping_is_not(data_dir):
    speech = _speech(data_dir)
    heavy = np.clip(speech / np.abs(speech).max() * 8, -1, 1)
    mild = np.clip(speech / np.abs(speech).max() * 1.3, -1, 1)
    assert audio.clipped_fraction(heavy) > 0.05
    assert 0 < audio.clipped_fraction(mild) < audio.MAX_CLIPPED_FRACTION
    with pytest.raises(S2AGInputError, match=r"heavily clipped: \d+\.\d% .*lower gain"):
        audio.validate_speech(heavy, 16000)
    audio.validate_speech(mild, 16000)
    # Clipped and then turned down is still clipped; a looser limit lets it through.
    with pytest.raises(S2AGInputError, match="clipped"):
        audio.validate_speech(0.25 * heavy, 16000)
    audio.validate_speech(heavy, 16000, max_clipped_fraction=0.9)


def test_clipped_fraction_counts_flat_tops_only():
    x = np.zeros(1000)
    x[10] = 1.0  # isolated peak sample: not clipping
    x[100:110] = 1.0  # 10-sample flat top
    x[200:202] = -1.0  # 2 samples: too short to call a flat top
    x[300:305] = -1.0  # 5-sample flat bottom
    assert audio.clipped_fraction(x) == pytest.approx(15 / 1000)
    assert audio.clipped_fraction(np.zeros(10)) == 0.0


def test_load_speech_prefixes_the_file_name(tmp_path, data_dir):
    speech = _speech(data_dir)
    clipped = np.clip(speech * 30, -1, 1)
    path = write_pcm(tmp_path / "loud.wav", np.round(clipped * 32767).astype(np.int64), 2)
    with pytest.raises(S2AGInputError, match=r"loud\.wav: the audio is heavily clipped"):
        audio.load_speech(path)
    silent = write_pcm(tmp_path / "silent.wav", np.zeros(16000, np.int64), 2)
    with pytest.raises(S2AGInputError, match=r"silent\.wav: the audio is silent"):
        audio.load_speech(silent)


def test_load_speech_returns_16k_float32(data_dir):
    for path in speech_clips(data_dir):
        signal, rate = audio.load_speech(path)
        native, native_rate = audio.load_wav_mono(path)
        assert rate == 16000 and signal.dtype == np.float32 and signal.ndim == 1
        assert signal.size == -(-native.size * 16000 // native_rate)
        if native_rate == 16000:
            np.testing.assert_array_equal(signal, native)


def test_load_speech_mixes_down_and_resamples_float_stereo(tmp_path):
    t = np.arange(44100) / 44100
    left, right = 0.5 * np.sin(2 * np.pi * 440 * t), 0.3 * np.sin(2 * np.pi * 440 * t)
    stereo = np.stack([left, right], axis=1).astype("<f4")
    path = write_riff(tmp_path / "stereo.wav", stereo.tobytes(), tag=3, channels=2, bits=32,
                      rate=44100)
    signal, rate = audio.load_speech(path)
    assert rate == 16000 and signal.shape == (16000,)
    expected = 0.4 * np.sin(2 * np.pi * 440 * np.arange(16000) / 16000)
    np.testing.assert_allclose(signal[1000:-1000], expected[1000:-1000], atol=1e-5)


# --------------------------------------------------------------------------------------------
# Resampling


def test_16k_input_is_returned_unchanged_as_float32():
    x = RNG.uniform(-1, 1, 5000)
    y = audio.to_16k(x, 16000)
    assert y.dtype == np.float32
    np.testing.assert_array_equal(y, x.astype(np.float32))


@pytest.mark.parametrize("rate", [8000, 11025, 22050, 24000, 32000, 44100, 48000, 96000])
@pytest.mark.parametrize("tone_hz", [220.0, 3000.0, 7000.0])
def test_resampled_tones_match_the_analytic_16k_tone(rate, tone_hz):
    if tone_hz >= rate / 2 * 0.9:
        tone_hz = 1000.0  # the input rate cannot carry this tone
    n = rate // 2
    x = 0.5 * np.cos(2 * np.pi * tone_hz * np.arange(n) / rate + 0.3)
    y = audio.to_16k(x, rate)
    assert y.size == -(-n * 16000 // rate)
    expected = 0.5 * np.cos(2 * np.pi * tone_hz * np.arange(y.size) / 16000 + 0.3)
    edge = 400  # the filter sees zeros before the start and after the end
    assert np.abs(y[edge:-edge] - expected[edge:-edge]).max() < 5e-6  # measured <= 1.1e-6


@pytest.mark.parametrize("rate", [22050, 44100, 48000])
def test_content_above_8k_is_rejected(rate):
    t = np.arange(rate) / rate
    for tone_hz in (8100.0, 9000.0, 10500.0):
        y = audio.to_16k(0.9 * np.sin(2 * np.pi * tone_hz * t), rate)
        # >= 94 dB down (measured >= 104 dB): nothing aliases into the 0-8 kHz band
        assert np.sqrt(np.mean(y[800:-800] ** 2)) < 0.9 * 2e-5


def test_polyphase_equals_scipy_resample_poly_with_our_filter():
    from scipy.signal import resample_poly

    for rate in (8000, 11025, 22050, 44100, 48000, 44056):
        x = RNG.uniform(-1, 1, 3001)
        up, down = audio.resampling_ratio(rate)
        expected = resample_poly(x, up, down, window=resampling_filter(up, down) / up)
        got = audio.to_16k(x, rate)
        assert got.shape == expected.shape
        assert np.abs(got - expected).max() < 2e-7, rate  # float32 output rounding


@pytest.mark.slow
def test_resampler_agrees_with_librosa_soxr_hq_on_real_speech(data_dir):
    import librosa

    for path in speech_clips(data_dir):
        native, rate = audio.load_wav_mono(path)
        if rate == 16000:
            continue
        ours = audio.to_16k(native, rate).astype(np.float64)
        theirs = librosa.resample(native.astype(np.float64), orig_sr=rate, target_sr=16000)
        assert ours.size == theirs.size
        # The two filters differ only in their 7.4-8 kHz roll-off; there LJSpeech has real
        # energy, so the whole-band SNR is ~40-55 dB, while below 6 kHz they agree to 96-113 dB.
        assert snr_db(theirs, ours) > 38, path.name
        spectrum_ours, spectrum_theirs = np.fft.rfft(ours), np.fft.rfft(theirs)
        below_6k = np.fft.rfftfreq(ours.size, 1 / 16000) < 6000
        assert snr_db(spectrum_theirs[below_6k], spectrum_ours[below_6k]) > 90, path.name


def test_to_16k_rejects_bad_input():
    with pytest.raises(S2AGInputError, match="positive integer"):
        audio.to_16k(np.zeros(100), 0)
    with pytest.raises(S2AGInputError, match="1-D"):
        audio.to_16k(np.zeros((100, 2)), 22050)
    with pytest.raises(S2AGInputError, match="floating-point"):
        audio.to_16k(np.zeros(100, np.int16), 22050)
    assert audio.to_16k(np.zeros(0), 22050).shape == (0,)


def test_broken_chunk_size_gives_our_error(tmp_path):
    """The stdlib's wave module raises a bare RuntimeError on this header; we explain it."""
    import io

    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(np.zeros(1000, np.int16).tobytes())
    data = bytearray(buf.getvalue())
    data[17] = 0xFF  # the fmt chunk's size, now far past the end of the file
    path = tmp_path / "broken.wav"
    path.write_bytes(bytes(data))
    with pytest.raises(S2AGInputError, match="broken.wav"):
        audio.load_speech(path)


def test_polarity_inverted_stereo_is_not_called_silent(tmp_path):
    t = np.arange(16000) / 16000
    speech = 0.3 * np.sin(2 * np.pi * 220 * t) * (1 + np.sin(2 * np.pi * 3 * t))
    ints = np.round(np.stack([speech, -speech], axis=1) * 32767).astype(np.int64)
    path = write_pcm(tmp_path / "inverted.wav", ints, 2)
    samples, rate = audio.load_speech(path)   # not "the audio is silent"
    assert rate == 16000 and np.sqrt(np.mean(samples ** 2)) > 0.1
    mono, note = audio.mono_mix(ints / 32768)
    np.testing.assert_allclose(mono, ints[:, 0] / 32768, atol=1e-7)
    assert note and "cancel" in note and "channel 1" in note
    assert audio.mono_mix(np.stack([speech, speech * 0.5], axis=1))[1] is None
