# SPDX-License-Identifier: GPL-3.0-or-later
"""Pair acted motion with speech so that gesture strokes land on prosodic peaks.

The Bandai clips are acted gestures (waves, raised hands, greetings), not co-speech, so a
speech/motion pair is made, not found:

1. Style and clips follow arousal. Each utterance has an arousal score in 0..1 (the rank of
   its loudness, pitch range and speaking rate among all utterances, `prosody`). Each motion
   clip has an energy score (the rank of its mean wrist speed). One (actor, style) is drawn
   for the utterance with weights favouring styles whose clips' energy is near the arousal,
   and clips of that style are drawn the same way (Gaussian weights on the energy gap) and
   concatenated, each joint cross-faded over `BLEND_FRAMES` frames. Clips are mirrored
   (left <-> right) at random: the data's one-handed clips favour neither side after that.
2. Strokes land on peaks. The concatenated motion is time-warped by a monotone
   piecewise-linear map from speech frames to motion frames whose slope (the playback speed)
   stays in [MIN_SPEED, MAX_SPEED]. Anchors map a prosodic peak's frame onto a wrist-speed
   stroke's frame; dynamic programming picks the longest chain of anchors (both sequences
   increasing, every speed between anchors within bounds), breaking ties toward the
   utterance's base speed. Peaks left out of the chain simply fall between anchors.
3. Energy follows arousal. The base speed grows with arousal (0.8x for the calmest speech,
   1.3x for the most aroused), so aroused speech plays its motion faster.

Limits: this is a plausible, rhythm-aligned pairing, not captured co-speech behaviour; the
gesture *form* is unrelated to the words (the motion vocabulary is the dataset's few acts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..skeleton import MIRROR_JOINTS, pose_to_dir_vec
from . import prosody
from .bandai import MotionClip

MIN_SPEED, MAX_SPEED = 0.7, 1.4
BLEND_FRAMES = 4
STYLE_SIGMA = 0.25  # width of the energy-arousal match when drawing a style
CLIP_SIGMA = 0.2    # ... and when drawing clips of that style


@dataclass
class MotionPool:
    """The clips one split may draw from, grouped by style, with energy ranks."""

    clips: list
    energy: np.ndarray          # (n_clips,) 0..1
    by_style: dict              # style label -> clip indices
    style_energy: dict          # style label -> mean energy rank of its clips

    @classmethod
    def of(cls, clips: list[MotionClip], min_frames: int = 8) -> MotionPool:
        clips = [c for c in clips if len(c.positions) >= min_frames]
        mean_speed = np.array([prosody.wrist_speed(c.positions).mean() for c in clips])
        energy = prosody.percentile_rank(mean_speed)
        by_style: dict = {}
        for i, c in enumerate(clips):
            by_style.setdefault(c.style_label, []).append(i)
        style_energy = {s: float(energy[idx].mean()) for s, idx in by_style.items()}
        return cls(clips, energy, by_style, style_energy)


@dataclass
class Pairing:
    style: str
    positions: np.ndarray   # (T, 10, 3) warped motion on the speech's 15 fps clock
    dir_vec: np.ndarray     # (T, 27) unit bone directions
    source_clips: list      # clip names used, in order
    peaks_hit_before: float  # share of prosodic peaks within 1 frame of a stroke, unwarped
    peaks_hit_after: float   # ... after the warp
    speed: float            # base speed


def mirror(positions: np.ndarray) -> np.ndarray:
    out = positions[:, list(MIRROR_JOINTS)].copy()
    out[..., 0] *= -1.0
    return out


def _gauss(gap, sigma):
    return np.exp(-0.5 * (np.asarray(gap) / sigma) ** 2)


def choose_style(pool: MotionPool, arousal: float, rng) -> str:
    styles = sorted(pool.by_style)
    # sqrt of the clip count: small styles appear, but less often than big ones
    w = np.array([_gauss(pool.style_energy[s] - arousal, STYLE_SIGMA)
                  * np.sqrt(len(pool.by_style[s])) for s in styles])
    return styles[rng.choice(len(styles), p=w / w.sum())]


def concatenate_clips(pool: MotionPool, style: str, arousal: float, n_frames: int, rng):
    """Clips of `style` drawn near the arousal and joined with cross-fades: >= n_frames."""
    idx = np.array(pool.by_style[style])
    w = _gauss(pool.energy[idx] - arousal, CLIP_SIGMA) + 1e-3
    pieces, names, total, last = [], [], 0, -1
    while total < n_frames:
        p = w.copy()
        if len(idx) > 1:
            p[idx == last] = 0.0  # no clip twice in a row
        k = idx[rng.choice(len(idx), p=p / p.sum())]
        clip = pool.clips[k].positions
        if rng.random() < 0.5:
            clip = mirror(clip)
        pieces.append(clip)
        names.append(pool.clips[k].name)
        total += len(clip) - (BLEND_FRAMES if len(pieces) > 1 else 0)
        last = k
    return _join(pieces), names


def _join(pieces: list) -> np.ndarray:
    out = pieces[0]
    ramp = (np.arange(1, BLEND_FRAMES + 1) / (BLEND_FRAMES + 1))[:, None, None]
    for nxt in pieces[1:]:
        b = min(BLEND_FRAMES, len(out), len(nxt))
        r = ramp[-b:] if b == BLEND_FRAMES else ramp[:b]
        mixed = out[-b:] * (1 - r) + nxt[:b] * r
        out = np.concatenate([out[:-b], mixed, nxt[b:]])
    return out


def _anchor_chain(peaks: np.ndarray, strokes: np.ndarray, n_out: int, n_src: int,
                  speed: float) -> list:
    """The longest chain of (peak, stroke) anchors, both increasing, with every speed between
    consecutive anchors (and from the start) in bounds; ties go to speeds near `speed`.

    Dynamic programming over all candidate pairs in order of the peak frame."""
    p = np.repeat(peaks.astype(float), len(strokes))
    s = np.tile(strokes.astype(float), len(peaks))
    # from the origin, and leaving the rest of the source reachable at the slowest speed
    ok = (s >= MIN_SPEED * p) & (s <= MAX_SPEED * p) & (p >= 2)
    ok &= s + MIN_SPEED * (n_out - 1 - p) <= n_src - 1
    p, s = p[ok], s[ok]
    if p.size == 0:
        return []
    cost = np.abs(np.log(np.maximum(s, 1e-3) / np.maximum(p, 1e-3) / speed))
    score = 1.0 - 0.1 * cost  # one anchor is worth more than any speed preference
    best, prev = score.copy(), np.full(p.size, -1)
    for k in range(p.size):
        dp, ds = p[k] - p[:k], s[k] - s[:k]
        fits = (dp >= 2) & (ds >= MIN_SPEED * dp) & (ds <= MAX_SPEED * dp)
        if fits.any():
            cand = np.where(fits, best[:k], -np.inf)
            j = int(np.argmax(cand))
            if cand[j] + score[k] > best[k]:
                best[k], prev[k] = cand[j] + score[k], j
    chain, k = [], int(np.argmax(best))
    while k >= 0:
        chain.append((p[k], s[k]))
        k = prev[k]
    return chain[::-1]


def warp_map(peaks: np.ndarray, strokes: np.ndarray, n_out: int, n_src: int,
             speed: float) -> np.ndarray:
    """Source frame (float) for each output frame: monotone, piecewise linear, speeds in
    [MIN_SPEED, MAX_SPEED], anchoring as many prosodic peaks on strokes as the bounds allow."""
    anchors = [(0.0, 0.0)] + _anchor_chain(np.asarray(peaks), np.asarray(strokes), n_out,
                                           n_src, speed)
    t0, s0 = anchors[-1]
    tail = n_out - 1 - t0
    if tail > 0:
        s_end = s0 + tail * np.clip((n_src - 1 - s0) / tail, MIN_SPEED, speed)
        anchors.append((n_out - 1.0, min(s_end, n_src - 1.0)))
    t, s = np.array(anchors).T
    return np.interp(np.arange(n_out, dtype=float), t, s)


def resample(positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    lo = np.clip(np.floor(at).astype(int), 0, len(positions) - 1)
    hi = np.clip(lo + 1, 0, len(positions) - 1)
    f = (at - lo)[:, None, None]
    return positions[lo] * (1 - f) + positions[hi] * f


def peak_hit_rate(peaks: np.ndarray, stroke_frames: np.ndarray, tol: int = 1) -> float:
    if len(peaks) == 0:
        return float("nan")
    if len(stroke_frames) == 0:
        return 0.0
    d = np.abs(np.asarray(peaks)[:, None] - np.asarray(stroke_frames)[None, :]).min(1)
    return float((d <= tol).mean())


def pair(speech: prosody.SpeechProsody, arousal: float, pool: MotionPool, rng,
         style: str | None = None) -> Pairing:
    """Motion for one utterance of len(speech.onset) frames."""
    n_out = len(speech.onset)
    style = style or choose_style(pool, arousal, rng)
    speed = float(np.clip(0.8 + 0.5 * arousal, MIN_SPEED, MAX_SPEED))
    source, names = concatenate_clips(pool, style, arousal, int(n_out * MAX_SPEED) + 8, rng)
    src_strokes = prosody.strokes(prosody.wrist_speed(source))
    at = warp_map(speech.peaks, src_strokes, n_out, len(source), speed)
    warped = resample(source, at)
    plain = resample(source, np.minimum(np.arange(n_out) * speed, len(source) - 1))
    before = peak_hit_rate(speech.peaks, prosody.strokes(prosody.wrist_speed(plain)))
    after = peak_hit_rate(speech.peaks, prosody.strokes(prosody.wrist_speed(warped)))
    dir_vec, _ = pose_to_dir_vec(warped)
    return Pairing(style, warped.astype(np.float32), dir_vec.astype(np.float32), names,
                   before, after, speed)
