# SPDX-License-Identifier: GPL-3.0-or-later
"""Speech input: WAV reading, mono mix-down, resampling to 16 kHz and sanity checks.

Numpy and the standard library only. `load_speech` is the one call most code needs: it
returns mono float32 samples at 16 kHz, the rate the MFCC features are defined at, or raises
`S2AGInputError` with a message that names the file, the problem and the fix.

WAV support: PCM 8/16/24/32-bit through the stdlib `wave` module; IEEE float 32/64-bit and
WAVE_FORMAT_EXTENSIBLE files (which Python 3.11's `wave` rejects) through our own RIFF chunk
parser. Any channel count is averaged to mono.
"""

from __future__ import annotations

import math
import struct
import wave
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .errors import S2AGInputError
from .timing import SAMPLE_RATE


# Checks in validate_speech. Levels are in full-scale units (1.0 = 0 dBFS).
MIN_SAMPLE_RATE = 8000  # below this speech loses the bands the mel features use
MIN_SPEECH_SECONDS = 0.1
SILENT_PEAK = 1e-4  # -80 dBFS
SILENT_RMS = 3e-5  # about -90 dBFS: catches faint hiss whose rare peaks pass SILENT_PEAK
MAX_PLAUSIBLE_PEAK = 16.0  # float samples beyond +24 dBFS are mis-scaled, not loud
MAX_CLIPPED_FRACTION = 0.01
CLIP_LEVEL = 0.999  # "at the ceiling" means within 0.1 % of the peak
CLIP_MIN_RUN = 3  # a flat top is at least this many equal-sign samples at the ceiling
SPEAKING_DB = 30.0  # 20 ms frames within this of the loudest count as speaking
# A mix of the channels this far below its loudest channel (-20 dB) means the channels cancel
# out (one is polarity-inverted): the loudest channel is the speech then.
CANCELLED_MIX = 0.1

# Resampler: Kaiser-windowed sinc with >= 100 dB stopband attenuation and its transition band
# at about 92.5-99.5 % of the lower Nyquist (7.4-7.95 kHz when going down to 16 kHz), close to
# soxr's "HQ" response: flat (< 0.01 dB) to 7.4 kHz, -100 dB from 8 kHz.
RESAMPLE_HALF_TAPS = 96  # filter half-length, in samples of the lower of the two rates
RESAMPLE_CUTOFF = 0.96  # middle of the transition band, as a fraction of the lower Nyquist
RESAMPLE_KAISER_BETA = 10.06  # 0.1102 * (100 dB - 8.7)

_FORMAT_PCM = 0x0001
_FORMAT_FLOAT = 0x0003
_FORMAT_EXTENSIBLE = 0xFFFE
_FORMAT_NAMES = {0x0002: "MS ADPCM", 0x0006: "A-law", 0x0007: "mu-law", 0x0011: "IMA ADPCM",
                 0x0055: "MP3"}
# Magic bytes of formats people commonly hand us instead of WAV.
_OTHER_CONTAINERS = {b"fLaC": "FLAC", b"OggS": "Ogg", b"ID3": "MP3", b"FORM": "AIFF",
                     b"\x1aE\xdf\xa3": "Matroska/WebM"}
_CONVERT_HINT = "convert it to a PCM or 32-bit float WAV (e.g. Audacity: Export > WAV)"


# --------------------------------------------------------------------------------------------
# Reading WAV files


def read_wav(path: str | Path) -> tuple[np.ndarray, int]:
    """Read a WAV file as float32 samples in [-1, 1], shape (frames, channels), and its rate."""
    path = Path(path)
    try:
        with wave.open(str(path), "rb") as reader:
            return _read_pcm_with_wave(reader, path)
    except (wave.Error, EOFError, RuntimeError):
        # float, extensible, truncated or not a WAV at all (the stdlib raises a bare
        # RuntimeError on some broken chunk sizes): our own parser says which
        pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise S2AGInputError(
            f"cannot open audio file {path}: {reason}; check the path and that it is a file"
        ) from None
    return _read_riff(path)


def to_mono(samples: np.ndarray) -> np.ndarray:
    """Average the channels of a (frames, channels) array; a 1-D array is returned as is."""
    samples = np.asarray(samples)
    if samples.ndim == 1:
        return samples.astype(np.float32, copy=False)
    if samples.ndim != 2 or samples.shape[1] == 0:
        raise S2AGInputError(
            f"audio samples must be 1-D (mono) or (frames, channels); got shape {samples.shape}"
        )
    return mono_mix(samples)[0]


def _rms(x: np.ndarray) -> float:
    x = x[::7]   # a level, not a measurement: no float64 copy of long speech
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64)))) if x.size else 0.0


def is_quiet(mixed: np.ndarray) -> bool:
    """Whether a mix is too quiet to be speech (-60 dBFS RMS): do its channels cancel?"""
    return _rms(mixed) < 1e-3


def mono_mix(samples: np.ndarray, mixed: np.ndarray | None = None):
    """(mono float32, note or None) from (frames, channels) samples: the channels' average
    (`mixed`, when the caller has it already), or, where the channels cancel out in it (one
    is polarity-inverted, so the average is silent though each channel holds speech), the
    loudest channel and a note saying so."""
    samples = np.asarray(samples)
    if mixed is None:
        mixed = samples.mean(axis=1, dtype=np.float64).astype(np.float32)
    if samples.shape[1] < 2:
        return mixed, None
    levels = [_rms(samples[:, c]) for c in range(samples.shape[1])]
    loudest = int(np.argmax(levels))
    if _rms(mixed) >= CANCELLED_MIX * levels[loudest]:
        return mixed, None
    return samples[:, loudest].astype(np.float32), (
        f"its {samples.shape[1]} channels cancel out when mixed (one is polarity-inverted, "
        f"so the mix would be silent): the loudest, channel {loudest + 1}, is used")


def load_wav_mono(path: str | Path) -> tuple[np.ndarray, int]:
    """Read a WAV file and mix it down to mono: (float32 samples, sample rate)."""
    samples, rate = read_wav(path)
    return to_mono(samples), rate


def load_speech(path: str | Path) -> tuple[np.ndarray, int]:
    """Read, mix down, check and resample a speech WAV: (float32 samples at 16 kHz, 16000)."""
    path = Path(path)
    signal, rate = load_wav_mono(path)
    # Checked at the file's own rate: resampling would blur the flat tops of clipped audio
    # and smear NaNs over their neighbours.
    try:
        validate_speech(signal, rate)
    except S2AGInputError as exc:
        raise S2AGInputError(f"{path}: {exc}") from None
    return to_16k(signal, rate), SAMPLE_RATE


def wav_truncation(path) -> str | None:
    """A warning when a WAV holds less sound than its header says (cut off while it was
    written or copied), else None. The readers decode what is there; this says so. Streaming
    writers that leave the data size 0 or 0xFFFFFFFF are not truncated."""
    try:
        size = Path(path).stat().st_size
        with open(path, "rb") as f:
            head = f.read(1 << 16)   # the chunks before the sound are small
    except OSError:
        return None
    if head[:4] != b"RIFF" or head[8:12] != b"WAVE":
        return None
    byte_rate = 0
    for chunk_id, n, at in _chunk_spans(head):
        if chunk_id == b"fmt " and at + 12 <= len(head):
            (byte_rate,) = struct.unpack_from("<I", head, at + 8)
        if chunk_id == b"data":
            have = size - at
            if n in (0, 0xFFFFFFFF) or have >= n or not byte_rate:
                return None
            return (f"the WAV file {path} ends early: its header promises "
                    f"{n / byte_rate:.2f} s of sound but the file holds {have / byte_rate:.2f} s "
                    "(cut off while it was written or copied?); only what is there is animated")
    return None


def _read_pcm_with_wave(reader: wave.Wave_read, path: Path) -> tuple[np.ndarray, int]:
    channels, width, rate = reader.getnchannels(), reader.getsampwidth(), reader.getframerate()
    payload = reader.readframes(reader.getnframes())
    return _decode_samples(payload, _FORMAT_PCM, 8 * width, channels, path), rate


def _read_riff(path: Path) -> tuple[np.ndarray, int]:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise S2AGInputError(f"cannot read audio file {path}: {exc.strerror or exc}") from None
    chunks = _riff_chunks(data, path)
    if b"fmt " not in chunks:
        raise S2AGInputError(f"audio file {path} is a corrupt WAV: it has no 'fmt ' chunk")
    tag, channels, rate, bits = _parse_fmt(chunks[b"fmt "], path)
    if b"data" not in chunks:
        raise S2AGInputError(
            f"audio file {path} is a corrupt WAV: it has no 'data' chunk (truncated?)"
        )
    return _decode_samples(chunks[b"data"], tag, bits, channels, path), rate


def _riff_chunks(data: bytes, path: Path) -> dict[bytes, bytes]:
    """The top-level chunks of a RIFF/WAVE file, by id (the first of each id wins)."""
    if len(data) < 12 or data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        kind = next((name for magic, name in _OTHER_CONTAINERS.items()
                     if data.startswith(magic)), None)
        if kind is None and len(data) >= 2 and data[0] == 0xFF and data[1] & 0xE0 == 0xE0:
            kind = "MP3"
        what = f"{kind} audio, not WAV" if kind else "not a WAV file (no RIFF/WAVE header)"
        if not data:
            what = "empty (0 bytes)"
        raise S2AGInputError(f"audio file {path} is {what}; {_CONVERT_HINT}")
    chunks: dict[bytes, bytes] = {}
    for chunk_id, size, at in _chunk_spans(data):
        chunks.setdefault(chunk_id, data[at:at + size])  # a short last chunk keeps what is there
    return chunks


def _chunk_spans(data: bytes):
    """(id, declared size, body offset) of each top-level chunk after the RIFF/WAVE header."""
    offset = 12
    while offset + 8 <= len(data):
        (size,) = struct.unpack_from("<I", data, offset + 4)
        yield data[offset:offset + 4], size, offset + 8
        offset += 8 + size + (size & 1)  # chunks are padded to even length


def _parse_fmt(fmt: bytes, path: Path) -> tuple[int, int, int, int]:
    """(format tag, channels, sample rate, bits per stored sample) from a 'fmt ' chunk."""
    if len(fmt) < 16:
        raise S2AGInputError(
            f"audio file {path} is truncated or corrupt: its 'fmt ' chunk is too short"
        )
    tag, channels, rate, _, block_align, bits = struct.unpack_from("<HHIIHH", fmt)
    if channels and block_align % channels == 0 and block_align // channels * 8 >= bits:
        # e.g. 12-bit samples stored left-justified in 16 bits: decode the container, as the
        # stdlib `wave` does for plain PCM
        bits = block_align // channels * 8
    if tag == _FORMAT_EXTENSIBLE:
        if len(fmt) < 40:
            raise S2AGInputError(
                f"audio file {path} is a corrupt WAV: its extensible 'fmt ' chunk is too short"
            )
        (tag,) = struct.unpack_from("<H", fmt, 24)  # first two bytes of the sub-format GUID
    if tag not in (_FORMAT_PCM, _FORMAT_FLOAT):
        name = _FORMAT_NAMES.get(tag, "an unsupported encoding")
        raise S2AGInputError(
            f"audio file {path} uses {name} (WAV format tag 0x{tag:04x}); {_CONVERT_HINT}"
        )
    return tag, channels, rate, bits


def _decode_samples(payload: bytes, tag: int, bits: int, channels: int,
                    path: Path) -> np.ndarray:
    """Interleaved little-endian sample bytes -> float32 (frames, channels) in [-1, 1]."""
    supported = (8, 16, 24, 32) if tag == _FORMAT_PCM else (32, 64)
    if bits not in supported:
        kind = "PCM" if tag == _FORMAT_PCM else "float"
        raise S2AGInputError(
            f"audio file {path} has {bits}-bit {kind} samples, which are not supported "
            f"(use {'/'.join(map(str, supported))}-bit); {_CONVERT_HINT}"
        )
    if channels < 1:
        raise S2AGInputError(f"audio file {path} is a corrupt WAV: it says it has 0 channels")
    frame_bytes = channels * bits // 8
    usable = len(payload) - len(payload) % frame_bytes  # drop a partial last frame
    raw = np.frombuffer(payload, dtype=np.uint8, count=usable)
    if tag == _FORMAT_FLOAT:
        values = raw.view("<f4" if bits == 32 else "<f8").astype(np.float32)
    elif bits == 8:
        values = (raw.astype(np.float32) - 128.0) / 128.0  # 8-bit WAV is unsigned
    elif bits == 24:
        values = _int24_to_float(raw)
    else:
        ints = raw.view("<i2" if bits == 16 else "<i4")
        values = (ints / float(2 ** (bits - 1))).astype(np.float32)
    return values.reshape(-1, channels)


def _int24_to_float(raw: np.ndarray) -> np.ndarray:
    triples = raw.reshape(-1, 3).astype(np.int32)
    ints = triples[:, 0] | (triples[:, 1] << 8) | (triples[:, 2] << 16)
    ints = np.where(ints >= 1 << 23, ints - (1 << 24), ints)  # sign-extend 24 -> 32 bits
    return (ints / float(1 << 23)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Checks


def as_mono_float(signal, what: str = "audio signal", dtype=np.float64) -> np.ndarray:
    """`signal` as a 1-D float array (float64, or its own float type with dtype=None), or
    S2AGInputError saying what is wrong with it."""
    if not isinstance(signal, np.ndarray):
        try:
            signal = np.asarray(signal)
        except (TypeError, ValueError):
            raise S2AGInputError(f"{what} must be a numpy array of samples") from None
    if signal.dtype.kind != "f":
        hint = ""
        if signal.dtype.kind in "iu":
            hint = " (for 16-bit integers divide by 32768)"
        raise S2AGInputError(
            f"{what} must hold floating-point samples in [-1, 1], got dtype {signal.dtype}{hint}"
        )
    if signal.ndim != 1:
        hint = "; mix channels down with model_runtime.audio.to_mono" if signal.ndim == 2 else ""
        raise S2AGInputError(f"{what} must be 1-D (mono), got shape {signal.shape}{hint}")
    return signal if dtype is None else signal.astype(dtype, copy=False)


def validate_speech(signal: np.ndarray, sr: int, *,
                    max_clipped_fraction: float = MAX_CLIPPED_FRACTION) -> None:
    """Raise S2AGInputError unless `signal` (1-D float, rate `sr`) is usable speech."""
    _check_rate(sr)
    x = as_mono_float(signal, dtype=None)   # checked in place: no float64 copy of long speech
    if x.size == 0:
        raise S2AGInputError("the audio is empty (0 samples); choose a file that contains speech")
    _check_finite(x)
    seconds = x.size / sr
    if seconds < MIN_SPEECH_SECONDS:
        raise S2AGInputError(
            f"the audio is only {seconds * 1000:.0f} ms long; at least "
            f"{MIN_SPEECH_SECONDS * 1000:.0f} ms of speech is needed"
        )
    _check_level(x)
    clipped = clipped_fraction(x)
    if clipped > max_clipped_fraction:
        raise S2AGInputError(
            f"the audio is heavily clipped: {clipped:.1%} of its samples sit flat at the peak "
            f"level (limit {max_clipped_fraction:.1%}); re-record or re-export it at a lower "
            f"gain so the waveform peaks stay below full scale"
        )


def clipped_fraction(signal: np.ndarray) -> float:
    """Fraction of samples in flat tops: runs of >= 3 same-sign samples within 0.1 % of the peak.

    Counting runs rather than single peak samples keeps peak-normalised clean speech (a few
    isolated samples at 1.0) at ~0, and measuring against the signal's own peak also catches
    audio that was clipped and then turned down.
    """
    x = as_mono_float(signal, dtype=None)
    peak = float(np.abs(x).max(initial=0.0))
    if peak == 0.0:
        return 0.0
    # int8 flags: long speech must not cost 8 bytes per sample here (30 min = 29 M samples).
    at_ceiling = (x >= CLIP_LEVEL * peak).view(np.int8) - (x <= -CLIP_LEVEL * peak).view(np.int8)
    changes = np.flatnonzero(np.diff(at_ceiling)) + 1
    starts = np.concatenate(([0], changes))
    lengths = np.diff(np.concatenate((starts, [x.size])))
    in_flat_top = (at_ceiling[starts] != 0) & (lengths >= CLIP_MIN_RUN)
    return float(lengths[in_flat_top].sum() / x.size)


def _check_rate(sr) -> None:
    _check_positive_rate(sr)
    if sr < MIN_SAMPLE_RATE:
        raise S2AGInputError(
            f"sample rate {sr} Hz is too low for the speech features (they use 0-8 kHz); "
            f"use audio recorded at {MIN_SAMPLE_RATE} Hz or more, ideally 16 kHz or more"
        )


def _check_finite(x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        first = int(np.argmax(bad))
        raise S2AGInputError(
            f"the audio contains {int(bad.sum())} NaN or infinite samples (first at sample "
            f"{first}); the file is corrupt or was written by a broken tool, re-export it"
        )


def _check_level(x: np.ndarray) -> None:
    centred = x - float(x.mean(dtype=np.float64))  # a constant DC offset is silence too
    peak = float(np.abs(centred).max())
    rms = float(np.sqrt(np.mean(np.square(centred), dtype=np.float64)))
    if peak < SILENT_PEAK or rms < SILENT_RMS:
        raise S2AGInputError(
            f"the audio is silent (peak {_dbfs(peak)}, RMS {_dbfs(rms)}); check that the "
            f"right file or track was chosen and that the microphone was not muted"
        )
    if np.abs(x).max() > MAX_PLAUSIBLE_PEAK:
        raise S2AGInputError(
            f"the audio samples reach {np.abs(x).max():.4g}, far outside [-1, 1]; the samples "
            f"are mis-scaled (integer values stored as float?), normalise them to [-1, 1]"
        )


def _dbfs(level: float) -> str:
    return "-inf dBFS" if level <= 0 else f"{20 * math.log10(level):.0f} dBFS"


def speaking_power(wav16k: np.ndarray) -> float:
    """Mean power of the speech itself (full scale 1.0): 20 ms frames within SPEAKING_DB of
    the loudest, so the pauses do not lower it."""
    k = SAMPLE_RATE // 50
    frames = wav16k[: len(wav16k) // k * k].reshape(-1, k)
    if not len(frames):
        return float(np.mean(wav16k ** 2)) if len(wav16k) else 0.0
    power = np.mean(frames ** 2, axis=1)
    active = power >= power.max() * 10 ** (-SPEAKING_DB / 10)
    return float(power[active].mean())


# --------------------------------------------------------------------------------------------
# Resampling


def to_16k(signal: np.ndarray, sr: int) -> np.ndarray:
    """Resample a 1-D float signal from `sr` Hz to 16 kHz (band-limited); float32 out.

    Polyphase windowed-sinc filtering with the exact rational ratio 16000 / sr; the output
    has ceil(n * 16000 / sr) samples and output sample m sits at input time m * sr / 16000.
    """
    _check_positive_rate(sr)
    up, down = resampling_ratio(sr)
    if up == down:  # a float32 copy, without a float64 one on the way (long speech)
        return as_mono_float(signal, dtype=None).astype(np.float32)
    return _resample_polyphase(as_mono_float(signal), up, down).astype(np.float32)


def resampling_ratio(sr: int, target: int = SAMPLE_RATE) -> tuple[int, int]:
    """(up, down) in lowest terms with target / sr = up / down."""
    common = math.gcd(int(sr), int(target))
    return int(target) // common, int(sr) // common


def _kernel(offsets: np.ndarray, up: int, down: int) -> np.ndarray:
    """Filter value at integer offsets, in samples of the up-sampled (sr * up) signal."""
    widest = max(up, down)
    half = RESAMPLE_HALF_TAPS * widest
    cutoff = RESAMPLE_CUTOFF * 0.5 / widest  # cycles per up-sampled sample
    inside = np.abs(offsets) <= half
    taper = np.sqrt(np.clip(1.0 - (offsets / half) ** 2, 0.0, None))
    kaiser = np.i0(RESAMPLE_KAISER_BETA * taper) / np.i0(RESAMPLE_KAISER_BETA)
    # `up` makes up for the zeros a plain up-sampler would insert between samples.
    return np.where(inside, up * 2 * cutoff * np.sinc(2 * cutoff * offsets) * kaiser, 0.0)


@lru_cache(maxsize=8)
def _polyphase_taps(up: int, down: int) -> tuple[np.ndarray, int]:
    """Per output phase r (output index mod up), the taps over input samples n0-T .. n0+T."""
    half = RESAMPLE_HALF_TAPS * max(up, down)
    reach = -(-half // up) + 1  # T: input samples each side that can fall inside the filter
    phase = (np.arange(up) * down) % up
    offsets = phase[:, None] + (reach - np.arange(2 * reach + 1))[None, :] * up
    taps = _kernel(offsets, up, down)
    taps.flags.writeable = False
    return taps, reach


def _resample_polyphase(x: np.ndarray, up: int, down: int) -> np.ndarray:
    taps, reach = _polyphase_taps(up, down)
    n_out = -(-x.size * up // down)
    padded = np.concatenate((np.zeros(reach), x, np.zeros(reach + 1)))
    windows = sliding_window_view(padded, 2 * reach + 1)
    out = np.empty(n_out)
    # Outputs r, r + up, r + 2 up, ... share one set of taps and step `down` inputs apart,
    # so each phase is one matrix-vector product over a strided view.
    for r in range(min(up, n_out)):
        count = -(-(n_out - r) // up)
        first = (r * down) // up
        out[r::up] = windows[first::down][:count] @ taps[r]
    return out


def _check_positive_rate(sr) -> None:
    if isinstance(sr, bool) or not isinstance(sr, (int, np.integer)) or sr <= 0:
        raise S2AGInputError(f"sample rate must be a positive integer in Hz, got {sr!r}")
