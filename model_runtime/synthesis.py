# SPDX-License-Identifier: GPL-3.0-or-later
"""Long speech -> motion, window by window, as the reference's render_clip does it.

Window k > 0 is seeded with the last raw output frames of window k - 1 (constraint bit
set) and its seed frames are cross-faded with them. The window, the seed and the frame
rate are the model's (`WindowGeometry.of(cfg)`; the reference's: 34 frames at 15 fps, 4
seeded, a new window every 2 s). Only that seed is sequential: every window's speech is
encoded up front, a chunk of windows at a time, so memory is bounded by the chunk.
The batch axis carries K style samples: K takes come out of one pass.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import mfcc
from .errors import S2AGInputError
from .text import Vocab, as_timed_word, words_in_window, words_to_frames
from .timing import FPS, N_POSES, N_SEED, SAMPLE_RATE, window_samples

CHUNK_WINDOWS = 16
MAX_SAMPLES = 32     # style samples (takes) in one pass


@dataclass(frozen=True)
class WindowGeometry:
    """A model's windows: n_poses frames at fps, the first n_seed seeded from the last window.
    The defaults are a model without a config's values (`timing`); the runtime uses `of`."""

    n_poses: int = N_POSES
    n_seed: int = N_SEED
    fps: int = FPS

    @classmethod
    def of(cls, cfg) -> WindowGeometry:
        """The geometry of a model config; refused when its MFCC encoder does not fit it."""
        g = cls(int(cfg.n_poses), int(cfg.n_pre_poses), int(cfg.fps))
        if not 0 < g.n_seed < g.n_poses:
            raise S2AGInputError(f"these weights have {g.n_seed} seed frames in windows of "
                                 f"{g.n_poses}; the seed must be shorter than the window")
        if not cfg.hears_waveform and mfcc.frame_count(g.samples) != cfg.mfcc_frames:
            raise S2AGInputError(
                f"these weights expect {cfg.mfcc_frames} MFCC frames a window, but their "
                f"windows of {g.n_poses} poses hold {mfcc.frame_count(g.samples)}; the file "
                "is inconsistent: re-export it")
        return g

    @property
    def stride(self) -> int:
        return self.n_poses - self.n_seed          # 30 frames

    @property
    def unit_s(self) -> float:
        return self.n_poses / self.fps             # 2.2667 s

    @property
    def stride_s(self) -> float:
        return self.stride / self.fps              # 2.0 s

    @property
    def samples(self) -> int:
        return window_samples(self.n_poses, self.fps)   # 36266

    @functools.cached_property
    def blend(self) -> tuple[np.ndarray, np.ndarray]:
        """(previous, next) weights of the seed frames' cross-fade: 0.8..0.2, 0.2..0.8."""
        k = np.arange(1, self.n_seed + 1, dtype=np.float64)
        n = self.n_seed + 1
        return ((n - k) / n).astype(np.float32)[:, None], (k / n).astype(np.float32)[:, None]


@dataclass(frozen=True)
class Window:
    index: int
    start_s: float
    end_s: float
    audio_start: int


def plan_windows(n_samples: int, sr: int = SAMPLE_RATE,
                 geometry: WindowGeometry = WindowGeometry()) -> list[Window]:
    """The reference's window schedule for a clip of n_samples."""
    if n_samples <= 0:
        raise S2AGInputError("the speech is empty: there is nothing to animate")
    length = n_samples / sr
    unit, stride = geometry.unit_s, geometry.stride_s
    count = 1 if length < unit else math.ceil((length - unit) / stride) + 1
    windows = []
    for k in range(count):
        start = min(k * stride, length)
        end = min(start + unit, length)
        if start < end:
            windows.append(Window(k, start, end, math.floor(start / length * n_samples)))
    return windows


@dataclass
class Style:
    """Which style to sample: a speaker id (or one per sample, to set styles side by side),
    or a point z in the 16-d style space.

    `variation` scales the sampling noise (0 gives the style's mean, or exactly the
    point z; around a point the noise has unit spread before scaling); the same
    `seed` gives the same motion, and sample i is the same whatever K is.
    """

    speaker: int | tuple = 0
    z: np.ndarray | None = None
    variation: float = 1.0
    seed: int = 0


@dataclass
class Motion:
    dir_vec: np.ndarray      # (K, frames, 27) bone directions, mean added, TED frame
    fps: int                 # the model's frame rate
    audio_frames: int        # frames covered by the audio; dir_vec runs a little past it
    n_windows: int

    def trimmed(self) -> np.ndarray:
        return self.dir_vec[:, :self.audio_frames]


def window_inputs(wav16k: np.ndarray, words, vocab: Vocab, windows: list[Window],
                  hears_waveform: bool = False, geometry: WindowGeometry = WindowGeometry()
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 34) word ids and the audio input of each window: (N, 37, 71) MFCC or (N, samples)."""
    # only the words these windows can see, so long speech is not quadratic in its words
    span = words_in_window(words, windows[0].start_s, windows[-1].end_s)
    text = np.stack([words_to_frames(span, w.start_s, w.end_s, vocab, geometry.n_poses)
                     for w in windows])
    starts = [w.audio_start for w in windows]
    n = geometry.samples
    if hears_waveform:
        # each window's own samples, zero-padded past the end (no copy of the whole speech)
        audio = np.zeros((len(starts), n), np.float32)
        for row, s in zip(audio, starts):
            piece = wav16k[s:s + n]
            row[:len(piece)] = piece
    else:
        audio = mfcc.window_features(wav16k, starts, n)
    return text, audio.astype(np.float32)


def style_noise(style: Style, n_samples: int, n_windows: int) -> np.ndarray:
    """(n_windows, K, 16) noise; a fresh draw every window, as the reference does."""
    eps = np.stack([np.random.default_rng([style.seed, i]).standard_normal((n_windows, 16))
                    for i in range(n_samples)], axis=1)
    return (eps * style.variation).astype(np.float32)


def seed_frames(mean_dir_vec: np.ndarray, n_samples: int, seed_pose=None,
                geometry: WindowGeometry = WindowGeometry()) -> np.ndarray:
    """Window 0's (K, 34, 28) input: a given pose (bit 1) or the mean pose (zeros, bit 0)."""
    n_seed = geometry.n_seed
    seq = np.zeros((n_samples, geometry.n_poses, 28), np.float32)
    if seed_pose is not None:
        pose = np.asarray(seed_pose, np.float32)
        if pose.size not in (27, n_seed * 27) or not np.all(np.isfinite(pose)):
            raise S2AGInputError(f"the seed pose must be 1 or {n_seed} frames of 27 finite "
                                 f"direction values; got {pose.size} values")
        pose = pose.reshape(-1, 27)
        seq[:, :n_seed, :27] = np.broadcast_to(pose, (n_seed, 27)) - mean_dir_vec
        seq[:, :n_seed, 27] = 1.0
    return seq


def synthesize(engine, wav16k: np.ndarray, words, vocab: Vocab, mean_dir_vec: np.ndarray,
               n_samples: int = 1, style: Style | None = None, seed_pose=None,
               progress=None, cancelled=None) -> Motion:
    """Speech (16 kHz mono) + timed words -> K motions.

    `progress(done, total)` is called after each window; when `cancelled()` returns
    True the run stops and returns None.
    """
    style = style or Style()
    if n_samples < 1:
        raise S2AGInputError(f"the number of style samples must be at least 1, got {n_samples}")
    if n_samples > MAX_SAMPLES:
        raise S2AGInputError(f"at most {MAX_SAMPLES} style samples are made in one pass, "
                             f"got {n_samples}")
    geometry = WindowGeometry.of(engine.cfg)
    n_seed = geometry.n_seed
    wav16k = np.asarray(wav16k, np.float32)
    words = [as_timed_word(w) for w in words]
    windows = plan_windows(len(wav16k), geometry=geometry)
    mean = np.asarray(mean_dir_vec, np.float32).reshape(27)
    z_mu, z_log_var = _style_distribution(engine, style, n_samples)
    eps = style_noise(style, n_samples, len(windows))
    seq = seed_frames(mean, n_samples, seed_pose, geometry)
    out = np.empty((n_samples, geometry.stride * len(windows) + n_seed, 27), np.float32)
    for c0 in range(0, len(windows), CHUNK_WINDOWS):
        chunk = windows[c0:c0 + CHUNK_WINDOWS]
        prepared = engine.prepare(*window_inputs(wav16k, words, vocab, chunk,
                                                 engine.cfg.hears_waveform, geometry))
        for j, w in enumerate(chunk):
            if cancelled is not None and cancelled():
                return None
            z = z_mu + eps[w.index] * np.exp(0.5 * z_log_var)
            raw = engine.decode(seq, prepared[j:j + 1], z)
            place_window(out, raw, w.index, geometry)
            seq = np.zeros_like(seq)
            seq[:, :n_seed, :27] = raw[:, -n_seed:]  # raw, before blending
            seq[:, :n_seed, 27] = 1.0
            if progress is not None:
                progress(w.index + 1, len(windows))
    audio_frames = math.ceil(len(wav16k) / SAMPLE_RATE * geometry.fps)
    return Motion(out + mean, geometry.fps, min(audio_frames, out.shape[1]), len(windows))


def _style_distribution(engine, style: Style, n_samples: int):
    if style.z is not None:
        z = np.asarray(style.z, np.float32).reshape(-1)
        if z.shape != (16,) or not np.all(np.isfinite(z)):
            raise S2AGInputError("a style point must be 16 finite numbers")
        return np.broadcast_to(z, (n_samples, 16)), np.zeros((n_samples, 16), np.float32)
    n_speakers = engine.cfg.n_speakers
    ids = [int(s) for s in np.ravel(style.speaker)]   # one style, or one per sample
    if len(ids) not in (1, n_samples):
        raise S2AGInputError(f"give one speaker style or one for each of the {n_samples} "
                             f"samples; got {len(ids)}")
    for s in ids:
        if not 0 <= s < n_speakers:
            raise S2AGInputError(f"speaker style {s} does not exist; these weights have "
                                 f"styles 0 to {n_speakers - 1}")
    mu, log_var = engine.style(np.array(ids * (n_samples // len(ids)), np.int64))
    return mu, log_var


def place_window(out: np.ndarray, raw: np.ndarray, k: int,
                 geometry: WindowGeometry = WindowGeometry()) -> None:
    """Write window k at frame 30k, cross-fading its first 4 frames with what is there."""
    at, n_seed, n = geometry.stride * k, geometry.n_seed, geometry.n_poses
    if k == 0:
        out[:, :n] = raw
        return
    prev, new = geometry.blend
    out[:, at:at + n_seed] = out[:, at:at + n_seed] * prev + raw[:, :n_seed] * new
    out[:, at + n_seed:at + n] = raw[:, n_seed:]
