# SPDX-License-Identifier: GPL-3.0-or-later
"""Motion that the speech drives: captured gesture units placed on the speech's timeline.

The Bandai clips are acted gestures captured without speech, so the speech/motion pairs are
made. Here the speech decides what the body does, by construction:

1. Phrases. Voiced frames (`prosody.voiced`) with gaps of up to `MERGE_GAP` frames closed
   form phrases. Each phrase gets one gesture unit that starts `PREP` frames before its first
   voiced frame (preparation) and ends `RETRACT` frames after its last (retraction); units
   that would leave less than `MIN_REST` frames (1.6 s) of rest between them are merged, so
   through a short pause the hands keep gesturing (the captured motion advances at
   `PAUSE_RATE` of the speaking rate there) and only a long silence lets them settle.
2. Gesture units. A unit is one captured clip's active part (its own preparation, strokes
   and retraction, idle frames trimmed; clips joined through their rest when one is too
   short), drawn from the utterance's style with a length near the unit's length times the
   playback speed (the style's own tempo and the speech's arousal), and an energy near the
   speech's arousal. Clips are mirrored at random.
3. Strokes on stresses. The clip is time-warped (monotone, piecewise linear, both ends
   pinned) so that as many wrist-speed strokes as the speed bounds allow land exactly on the
   phrase's prosodic peaks (`prosody.peaks`: onset strength weighted by loudness, the
   stressed syllables); dynamic programming picks the anchors. Between anchors the clip
   plays at an even pace: the speech decides when strokes happen, not the speed of every
   frame (a real speaker's wrist speed hardly follows the onsets frame by frame).
4. Gesture space at the captured size. The warped motion is moved around the style's
   centre (`gesture_space`: the TED mean pose shifted by where the style's hands sit), its
   excursions at their captured size, a little larger in loud passages.
5. Rest. In long silences the body holds the style's rest (the captured rest torso, hands
   lowered from the centre); units start and end there, joined with short cross-fades.

`compose` is also the rule-based baseline of the evaluation: the same units, no network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ...skeleton import MIRROR_JOINTS, pose_to_dir_vec
from . import gesture_space, prosody
from .bandai import MotionClip

MERGE_GAP = 4        # frames of silence (0.27 s) that do not end a phrase
PREP, RETRACT = 2, 6  # frames of preparation before and retraction after a phrase
# units closer than this (1.6 s) are one unit: speakers hold or keep gesturing through
# short pauses (pause / speaking speed 0.84 in real conversation) and settle in long ones
MIN_REST = 24
MAX_UNIT, MIN_UNIT = 40, 16  # longer units are split into parts of at least MIN_UNIT frames
PAUSE_RATE = 0.7     # captured-motion rate in silent frames inside a unit
LOUDNESS_GAIN = (0.85, 0.3)  # excursion scale = a + b * loudness (0..1, smoothed)
MIN_SPEED, MAX_SPEED = 0.4, 2.2
# a style plays its clips faster or slower by its own captured wrist speed (over the mean),
# so an aroused style keeps its tempo though every style's strokes meet the same stresses
STYLE_TEMPO = (0.5, 2.0)
JOIN = 3             # cross-fade frames at a unit's ends and between clips
IDLE_SPEED = 0.12    # m/s: slower wrists than this at a clip's ends are idle, trimmed
EXCERPT_OVER = 1.5   # clips longer than this times the wanted length give an excerpt
CLIP_SIGMA = 0.25    # energy match when drawing clips
LENGTH_SIGMA = 0.35  # log-length match when drawing clips
# Gaussian low-pass of the captured clips (frames): slower strokes, raises and holds keep
# their shape; in the waving clips the 2-3 Hz hand oscillation (not a co-speech form) drops
# to a tenth, leaving the wave's raise, sway and lowering.
LOWPASS_SIGMA = 1.5
WAVE_LOWPASS_SIGMA = 3.0


@dataclass
class Unit:
    """A captured clip's active part (low-passed, idle ends trimmed): one gesture unit."""

    name: str
    positions: np.ndarray   # (T, 10, 3)
    centre: np.ndarray      # (2, 3) its wrists' mean offsets from the shoulders
    energy: float           # 0..1 rank of its mean wrist speed


@dataclass
class UnitPool:
    units: list
    by_style: dict          # style label -> unit indices
    centre: dict            # style label -> (2, 3) its wrists' centre (right-arm axes)
    tempo: dict             # style label -> playback speed from its captured wrist speed
    rest_pose: dict         # style label -> (10, 3) rest torso, hands settled

    @classmethod
    def of(cls, clips: list[MotionClip], min_frames: int = 8) -> UnitPool:
        units, styles, speeds = [], [], []
        for c in clips:
            sigma = WAVE_LOWPASS_SIGMA if c.content.startswith("wave") else LOWPASS_SIGMA
            smooth = gaussian_filter1d(c.positions, sigma, axis=0, mode="nearest")
            active = trim_idle(smooth)
            if len(active) < min_frames:
                continue
            units.append(Unit(c.name, active, gesture_space.clip_centre(active), 0.0))
            styles.append(c.style_label)
            speeds.append(prosody.wrist_speed(active).mean())
        energy = prosody.percentile_rank(np.array(speeds))
        by_style: dict = {}
        for i, (u, s) in enumerate(zip(units, styles)):
            u.energy = float(energy[i])
            by_style.setdefault(s, []).append(i)
        overall = float(np.mean(speeds))
        tempo = {s: float(np.clip(np.mean([speeds[i] for i in idx]) / overall, *STYLE_TEMPO))
                 for s, idx in by_style.items()}
        # where each style holds its hands, against the median of all styles
        style_mean = {s: np.median(np.stack([units[i].centre for i in idx]), 0)
                      for s, idx in by_style.items()}
        typical = np.median(np.stack(list(style_mean.values())), 0)
        centre, rest_pose = {}, {}
        for s, idx in by_style.items():
            torso = np.median(np.stack([units[i].positions[0] for i in idx]), axis=0)
            sw = gesture_space.shoulder_width(torso[None])
            centre[s] = gesture_space.style_centre(sw, style_mean[s] - typical)
            rest_pose[s] = gesture_space.rest_pose(torso, gesture_space.rest_of(centre[s], sw))
        return cls(units, by_style, centre, tempo, rest_pose)


@dataclass
class Composition:
    style: str
    positions: np.ndarray    # (T, 10, 3) on the speech's 15 fps clock
    dir_vec: np.ndarray      # (T, 27)
    source_clips: list
    peaks_on_strokes: float  # share of prosodic peaks with a wrist-speed stroke within 1 frame
    rest_share: float        # share of frames at rest (outside gesture units)


def trim_idle(positions: np.ndarray) -> np.ndarray:
    speed = prosody.wrist_speed(positions)
    moving = np.flatnonzero(speed > IDLE_SPEED)
    if moving.size == 0:
        return positions[:0]
    a, b = max(int(moving[0]) - 2, 0), min(int(moving[-1]) + 3, len(positions))
    return positions[a:b]


def mirror(positions: np.ndarray) -> np.ndarray:
    out = positions[..., list(MIRROR_JOINTS), :].copy()
    out[..., 0] *= -1.0
    return out


def phrases(voiced: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of voiced frames, gaps of up to MERGE_GAP closed."""
    v = np.asarray(voiced, bool)
    idx = np.flatnonzero(v)
    if idx.size == 0:
        return []
    runs, a, prev = [], int(idx[0]), int(idx[0])
    for i in idx[1:]:
        if i - prev > MERGE_GAP + 1:
            runs.append((a, prev + 1))
            a = int(i)
        prev = int(i)
    runs.append((a, prev + 1))
    return [(a, b) for a, b in runs if b - a >= 2]


def unit_spans(voiced: np.ndarray, level: np.ndarray | None = None) -> list[tuple]:
    """(start, end, joined_before, joined_after) of each gesture unit: phrases widened by
    preparation and retraction, merged when they would leave too little rest between them;
    units longer than `MAX_UNIT` split where the speech is quietest (`level`), so a long
    phrase carries several gesture phrases; those join each other without going back to
    rest (the flags say which ends join a neighbour)."""
    n = len(voiced)
    spans = []
    for a, b in phrases(voiced):
        a, b = max(a - PREP, 0), min(b + RETRACT, n)
        if spans and a - spans[-1][1] < MIN_REST:
            spans[-1] = (spans[-1][0], b)
        else:
            spans.append((a, b))
    level = np.zeros(n) if level is None else np.asarray(level, float)
    out = []
    for a, b in spans:
        parts = _split(a, b, level)
        out += [(x, y, i > 0, i < len(parts) - 1) for i, (x, y) in enumerate(parts)]
    return out


def _split(a: int, b: int, level: np.ndarray) -> list[tuple[int, int]]:
    if b - a <= MAX_UNIT:
        return [(a, b)]
    cut = a + MIN_UNIT + int(np.argmin(level[a + MIN_UNIT:b - MIN_UNIT + 1]))
    return _split(a, cut, level) + _split(cut, b, level)


def _held_part(src: np.ndarray, keep_start: bool, keep_end: bool) -> np.ndarray:
    """The clip without its preparation (unless keep_start) and retraction (unless
    keep_end): cut at the slowest frame after the first stroke / before the last, where the
    hands are up and nearly still, so a neighbouring gesture phrase can take over there."""
    speed = prosody.wrist_speed(src)
    strokes = prosody.strokes(speed)
    a, b = 0, len(src)
    if len(strokes) >= 2:
        if not keep_start:
            a = int(strokes[0] + np.argmin(speed[strokes[0]:strokes[1] + 1]))
        if not keep_end:
            b = int(strokes[-2] + np.argmin(speed[strokes[-2]:strokes[-1] + 1])) + 1
    return src[a:b] if b - a >= 8 else src


def anchors(peaks: np.ndarray, strokes: np.ndarray, n_out: int, n_src: int,
            speed: float) -> list[tuple[int, int]]:
    """(output frame, source frame) anchors from (0, 0) to (n_out-1, n_src-1): the most
    prosodic peaks on strokes with every segment's speed in bounds; ties go to `speed`."""
    start, end = (0, 0), (n_out - 1, n_src - 1)

    def fits(a, b):
        dt, ds = b[0] - a[0], b[1] - a[1]
        return dt >= 2 and MIN_SPEED * dt <= ds <= MAX_SPEED * dt

    cands = [(int(p), int(s)) for p in peaks for s in strokes if 2 <= p <= n_out - 3]
    cands.sort()
    nodes = [start] + cands + [end]
    best = np.full(len(nodes), -np.inf)
    prev = np.full(len(nodes), -1)
    best[0] = 0.0
    for k in range(1, len(nodes)):
        for j in range(k):
            if best[j] == -np.inf or not fits(nodes[j], nodes[k]):
                continue
            dt, ds = nodes[k][0] - nodes[j][0], nodes[k][1] - nodes[j][1]
            gain = (1.0 if k < len(nodes) - 1 else 0.0) - 0.05 * abs(np.log(ds / dt / speed))
            if best[j] + gain > best[k]:
                best[k], prev[k] = best[j] + gain, j
    if best[-1] == -np.inf:  # the clip cannot fit at these speeds: a plain linear stretch
        return [start, end]
    chain, k = [], len(nodes) - 1
    while k >= 0:
        chain.append(nodes[k])
        k = prev[k]
    return chain[::-1]


def warp(chain: list, rate: np.ndarray) -> np.ndarray:
    """Source frame for each output frame: anchors met exactly, the source advancing in
    proportion to `rate` between them; the step into frame t follows rate[t], so the wrist
    speed (a backward difference, as every figure measures it) peaks on the frame whose
    onset drives it, not one frame (67 ms) later."""
    n_out = chain[-1][0] + 1
    at = np.zeros(n_out)
    for (t0, s0), (t1, s1) in zip(chain[:-1], chain[1:]):
        c = np.concatenate([[0.0], np.cumsum(rate[t0 + 1:t1 + 1])])
        at[t0:t1 + 1] = s0 + (s1 - s0) * c / max(c[-1], 1e-9)
    return at


def resample(positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    lo = np.clip(np.floor(at).astype(int), 0, len(positions) - 1)
    hi = np.clip(lo + 1, 0, len(positions) - 1)
    f = (at - lo)[:, None, None]
    return positions[lo] * (1 - f) + positions[hi] * f


def _join(pieces: list) -> np.ndarray:
    out = pieces[0]
    for nxt in pieces[1:]:
        b = min(JOIN, len(out), len(nxt))
        r = (np.arange(1, b + 1) / (b + 1))[:, None, None]
        out = np.concatenate([out[:-b], out[-b:] * (1 - r) + nxt[:b] * r, nxt[b:]])
    return out


def _draw_clips(pool: UnitPool, style: str, want: float, arousal: float, rng):
    """Clips of `style` whose active parts together last about `want` frames."""
    idx = np.array(pool.by_style[style])
    lengths = np.array([len(pool.units[i].positions) for i in idx], float)
    energy = np.array([pool.units[i].energy for i in idx])
    pieces, names, total = [], [], 0.0
    while total < 0.8 * want:
        left = max(want - total, 8.0)
        w = (np.exp(-0.5 * (np.log(lengths / left) / LENGTH_SIGMA) ** 2)
             * np.exp(-0.5 * ((energy - arousal) / CLIP_SIGMA) ** 2) + 1e-6)
        if total > 0:
            w *= lengths <= 1.3 * left   # a second clip only fills what is left
            w += 1e-9
        u = pool.units[idx[rng.choice(len(idx), p=w / w.sum())]]
        flip = rng.random() < 0.5
        p = mirror(u.positions) if flip else u.positions
        if len(p) > EXCERPT_OVER * left:
            # a long take (several gestures in one clip) gives an excerpt of the length
            # wanted, so it plays at its own tempo instead of being squeezed into the unit
            n = int(round(left))
            start = int(rng.integers(0, len(p) - n + 1))
            p = p[start:start + n]
        # right-arm axes are the same for both arms: mirroring swaps the arms
        pieces.append((p, u.centre[::-1] if flip else u.centre))
        names.append(u.name + (" (mirrored)" if flip else ""))
        total += len(p)
    return pieces, names


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    k = np.hanning(width + 2)[1:-1]
    return np.convolve(np.pad(x, width // 2, mode="edge"), k / k.sum(), mode="valid")[:len(x)]


def compose(speech: prosody.SpeechProsody, arousal: float, pool: UnitPool, rng,
            style: str | None = None) -> Composition:
    """Motion for one utterance of len(speech.onset) frames."""
    n = len(speech.onset)
    if style is None:
        styles = sorted(pool.by_style)
        w = np.sqrt([len(pool.by_style[s]) for s in styles])
        style = styles[rng.choice(len(styles), p=w / w.sum())]
    rest_pose = pool.rest_pose[style]
    out = np.repeat(rest_pose[None].astype(np.float64), n, axis=0)
    voiced = np.asarray(speech.voiced, bool)
    speed = float(np.clip(pool.tempo[style] * (0.8 + 0.5 * arousal), MIN_SPEED, MAX_SPEED))
    # loudness 0..1 within the utterance's voiced range, smoothed over about half a second
    loud = speech.loudness_db.astype(np.float64)
    top = np.percentile(loud[voiced], 95) if voiced.any() else loud.max()
    level = _smooth(np.clip((loud - (top - 25.0)) / 25.0, 0.0, 1.0), 7)
    names, in_unit = [], np.zeros(n, bool)
    for a, b, joined_before, joined_after in unit_spans(voiced, level):
        a = max(a - JOIN, 0) if joined_before else a   # overlap the phrase before
        length = b - a
        pieces, used = _draw_clips(pool, style, length * speed, arousal, rng)
        names += used
        whole = _join([p for p, _ in pieces])
        src = _held_part(whole, not joined_before, not joined_after)
        strokes = prosody.strokes(prosody.wrist_speed(src))
        peaks = np.asarray([p - a for p in speech.peaks if a <= p < b])
        rate = np.where(voiced[a:b], 1.0, PAUSE_RATE)
        if not joined_before:
            rate[:PREP] = 1.0       # preparation and retraction move
        if not joined_after:
            rate[-RETRACT:] = 1.0
        chain = anchors(peaks, strokes, length, len(src), speed)
        moved = resample(src, warp(chain, rate))
        amp = LOUDNESS_GAIN[0] + LOUDNESS_GAIN[1] * level[a:b]
        unit = gesture_space.into_gesture_space(moved, pieces[0][1], pool.centre[style],
                                                amplitude=amp, rest_frame=whole[0])
        j = min(JOIN + 1, length // 2)
        fade_in = np.minimum((np.arange(length) + 1) / j, 1.0)
        fade_out = np.ones(length) if joined_after else np.minimum(
            (length - np.arange(length)) / j, 1.0)
        ramp = np.minimum(fade_in, fade_out)[:, None, None]
        # from rest, or from the phrase before where this one takes over from it
        out[a:b] = out[a:b] * (1 - ramp) + unit * ramp
        in_unit[a:b] = True
    positions = out.astype(np.float32)
    dir_vec, _ = pose_to_dir_vec(positions)
    hits = _peaks_on_strokes(speech.peaks, prosody.strokes(prosody.wrist_speed(positions)))
    return Composition(style, positions, dir_vec.astype(np.float32), names, hits,
                       float(1.0 - in_unit.mean()) if n else 1.0)


def _peaks_on_strokes(peaks, stroke_frames, tol: int = 1) -> float:
    if len(peaks) == 0:
        return float("nan")
    if len(stroke_frames) == 0:
        return 0.0
    d = np.abs(np.asarray(peaks)[:, None] - np.asarray(stroke_frames)[None, :]).min(1)
    return float((d <= tol).mean())
