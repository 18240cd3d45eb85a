# SPDX-License-Identifier: GPL-3.0-or-later
"""Human-scale and style figures: is the motion as big, as fast and as varied as a person's?

Issue 24 and ../shared/docs/GESTURE_NOTES.md ("Figures"). TED frame (x right, y DOWN,
z forward), 15 fps, joints (..., T, 10, 3): 0 spine, 1 neck, 3 head top, 4 and 7 shoulders,
6 and 9 wrists. Every figure is per clip (one speech, one take), in units of that clip's own
shoulder width sw (the mean over frames of |joint 4 - joint 7|), so bodies of any size
compare; then averaged over clips and takes.

- hands apart: mean distance between the two wrists;
- wrist below its shoulder: mean of y_wrist - y_shoulder (wrist 6 with shoulder 4, 9 with 7);
  `wrist_height_sw`, the style figure, is its negative (height above the shoulder);
- spread: mean distance of each wrist from its own mean position over the clip;
- wrist speed: the two wrists' mean speed per frame; its mean and 90th percentile;
- head forward: (head top - neck).z; lean: (neck - spine).z. The head top, not joint 2: the
  neck -> joint 2 bone is 6 cm long in the capture, so joint 2 barely shows the head's pitch;
- settled short pauses: every gap of 0.8 s or more between consecutive words, from 0.3 s
  after the earlier word ends to 0.3 s before the next starts; the mean wrist speed there
  over the mean wrist speed inside words, frames pooled over clips and takes;
- long silences: two utterances with 3.5 s of digital silence between them; per take, the
  mean wrist speed from 1 s after the first one's last word to the silence's end, over that
  take's speed inside words;
- style figures: per style, the mean over clips of wrist speed, spread, head forward, lean and
  wrist height, for the generated takes and for that style's captured clips (walks, runs,
  dashes and bows left out); their Spearman rank correlation across the styles; and the mean
  wrist speed of the aroused styles over the calm ones.
"""

from __future__ import annotations

import numpy as np

from ... import timing
from ..corpus.gesture_space import shoulder_width
from . import metrics

FPS = timing.FPS
WRISTS = metrics.WRIST_JOINTS
SHOULDERS = (4, 7)
SPINE, NECK, HEAD_TOP = 0, 1, 3
SHORT_GAP_S = 0.8
GAP_MARGIN_S = 0.3
LONG_SILENCE_S = 3.5
LONG_SETTLE_S = 1.0
LONG_SILENCE_CLIPS = 3      # the long-silence pair is generated for the first clips only
NOT_SPEECH_CONTENT = ("walk", "run", "dash", "bow")
AROUSED = frozenset({"angry", "active", "happy", "masculinity", "chimpira"})
CALM = frozenset({"sad", "tired", "exhausted", "old", "elderly", "not-confident"})
SIZE_KEYS = ("hands_apart_sw", "wrist_below_shoulder_sw", "spread_sw", "wrist_speed_sw_s",
             "wrist_speed_p90_sw_s")
STYLE_KEYS = ("wrist_speed_sw_s", "spread_sw", "head_forward_sw", "lean_sw", "wrist_height_sw")
STYLE_RANK_KEYS = {"wrist_speed_sw_s": "style_rank_wrist_speed",
                   "spread_sw": "style_rank_spread", "head_forward_sw": "style_rank_head_forward",
                   "lean_sw": "style_rank_lean", "wrist_height_sw": "style_rank_wrist_height"}


# --------------------------------------------------------------------------- per clip


def joints_of(dir_vec: np.ndarray, bone_lengths) -> np.ndarray:
    return metrics.joint_positions(np.asarray(dir_vec, np.float32), bone_lengths)


def wrist_speed(j: np.ndarray) -> np.ndarray:
    """(..., T, 10, 3) -> (..., T) mean speed of the two wrists, m/s (frame 0 repeats 1)."""
    v = metrics.speed_envelope(j, FPS, WRISTS)
    return np.concatenate([v[..., :1], v], axis=-1)


def jerk(j: np.ndarray) -> np.ndarray:
    """(..., T, 10, 3) -> (..., T - 3) mean wrist jerk magnitude, m/s^3."""
    w = j[..., list(WRISTS), :]
    return np.linalg.norm(np.diff(w, 3, axis=-3), axis=-1).mean(-1) * FPS ** 3


def wrist_speed_sw(j: np.ndarray) -> np.ndarray:
    """(..., T, 10, 3) -> (..., T) the wrists' mean speed in shoulder widths per second."""
    return wrist_speed(j) / shoulder_width(j)[..., None]


def clip_figures(j: np.ndarray) -> dict[str, float]:
    """The size and posture figures of one clip, (T, 10, 3) or takes (K, T, 10, 3) (their
    mean)."""
    j = np.asarray(j, np.float64)
    sw = shoulder_width(j)
    w = j[..., list(WRISTS), :]                                     # (..., T, 2, 3)
    below = (w[..., 1] - j[..., list(SHOULDERS), 1]).mean((-1, -2)) / sw
    spread = np.linalg.norm(w - w.mean(-3, keepdims=True), axis=-1).mean((-1, -2)) / sw
    v = wrist_speed_sw(j)
    per_take = {
        "hands_apart_sw": np.linalg.norm(w[..., 0, :] - w[..., 1, :], axis=-1).mean(-1) / sw,
        "wrist_below_shoulder_sw": below,
        "spread_sw": spread,
        "wrist_speed_sw_s": v.mean(-1),
        "wrist_speed_p90_sw_s": np.percentile(v, 90, axis=-1),
        "head_forward_sw": (j[..., HEAD_TOP, 2] - j[..., NECK, 2]).mean(-1) / sw,
        "lean_sw": (j[..., NECK, 2] - j[..., SPINE, 2]).mean(-1) / sw,
        "wrist_height_sw": -below,
    }
    return {k: float(np.mean(x)) for k, x in per_take.items()}


def mean_figures(figs: list[dict], keys=None) -> dict[str, float]:
    """The mean of each figure over clips (nan for none)."""
    keys = keys or (list(figs[0]) if figs else [])
    return {k: float(np.mean([f[k] for f in figs])) if figs else float("nan") for k in keys}


# --------------------------------------------------------------------------- pauses


def _frame_times(n: int) -> np.ndarray:
    return np.arange(n) / FPS


def word_frames(words: list, n: int) -> np.ndarray:
    """(n,) frames inside any word's [start, end]."""
    t = _frame_times(n)
    inside = np.zeros(n, bool)
    for w in words:
        inside |= (t >= w.start) & (t <= w.end)
    return inside


def short_gap_frames(words: list, n: int) -> np.ndarray:
    """(n,) frames of the settled short pauses: in every gap of SHORT_GAP_S or more between
    consecutive words, from GAP_MARGIN_S after one word's end to GAP_MARGIN_S before the
    next's start (the margins leave out a gesture's end and the next one's preparation)."""
    t = _frame_times(n)
    hit = np.zeros(n, bool)
    ordered = sorted(words, key=lambda w: w.start)
    ended = ordered[0].end if ordered else 0.0
    for w in ordered[1:]:
        if w.start - ended >= SHORT_GAP_S:
            hit |= (t >= ended + GAP_MARGIN_S) & (t <= w.start - GAP_MARGIN_S)
        ended = max(ended, w.end)     # overlapping words: the gap starts at the latest end
    return hit


def pause_sums(speed: np.ndarray, words: list) -> np.ndarray:
    """speed (..., T) -> [speed sum, frames] in short gaps, then inside words: summed over
    clips, so the ratio pools the frames (clips with few gap frames weigh little)."""
    n = speed.shape[-1]
    gap, inside = short_gap_frames(words, n), word_frames(words, n)
    takes = int(np.prod(speed.shape[:-1]))
    return np.array([speed[..., gap].sum(), gap.sum() * takes,
                     speed[..., inside].sum(), inside.sum() * takes], np.float64)


def pooled_pause_ratio(sums: list[np.ndarray]) -> float:
    if not sums:
        return float("nan")
    gap_sum, gap_n, word_sum, word_n = np.sum(sums, axis=0)
    if gap_n == 0 or word_n == 0 or word_sum == 0:
        return float("nan")
    return float((gap_sum / gap_n) / (word_sum / word_n))


def long_silence_ratio(speed: np.ndarray, words: list, last_word_end: float,
                       silence_end: float) -> float:
    """speed (K, T): per take, the mean speed from LONG_SETTLE_S after the last word before
    the silence to its end, over that take's speed inside words; mean over takes."""
    speed = np.atleast_2d(speed)
    t = _frame_times(speed.shape[-1])
    settled = (t >= last_word_end + LONG_SETTLE_S) & (t < silence_end)
    inside = word_frames(words, speed.shape[-1])
    if not settled.any() or not inside.any():
        return float("nan")
    return float(np.mean(speed[:, settled].mean(-1) / speed[:, inside].mean(-1)))


# --------------------------------------------------------------------------- styles


def spearman(a, b) -> float:
    """Spearman rank correlation (ties get their mean rank); nan under 3 pairs or constant."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


def _ranks(x: np.ndarray) -> np.ndarray:
    r = np.empty(len(x))
    r[np.argsort(x, kind="stable")] = np.arange(len(x))
    for v in np.unique(x):
        r[x == v] = r[x == v].mean()
    return r


def style_part(label: str) -> str:
    """'d2-hdrA/elderly' -> 'elderly'."""
    return label.rsplit("/", 1)[-1]


def aroused_over_calm(speed_by_style: dict[str, float]) -> float:
    """Mean wrist speed of the aroused styles over the calm ones (nan if either is absent)."""
    aroused = [v for s, v in speed_by_style.items() if style_part(s) in AROUSED]
    calm = [v for s, v in speed_by_style.items() if style_part(s) in CALM]
    if not aroused or not calm or np.mean(calm) == 0:
        return float("nan")
    return float(np.mean(aroused) / np.mean(calm))


def speech_like(clips: list) -> list:
    """Captured clips that are not locomotion or bows (nothing a seated speaker does)."""
    return [c for c in clips if c.content not in NOT_SPEECH_CONTENT]


def capture_reference(clips: list) -> dict:
    """From the captured clips (bandai.MotionClip; walks, runs, dashes and bows left out):
    the mean wrist jerk over all their frames (m/s^3), the figures of each style label, and
    the size figures over all clips (no speech: no pause figures)."""
    clips = speech_like(clips)
    figs = {id(c): clip_figures(c.positions) for c in clips}
    by_style: dict[str, list] = {}
    for c in clips:
        by_style.setdefault(c.style_label, []).append(figs[id(c)])
    styles = {s: mean_figures(f, STYLE_KEYS) for s, f in sorted(by_style.items())}
    jerks = [jerk(np.asarray(c.positions, np.float64)) for c in clips if len(c.positions) > 3]
    return {"jerk": float(np.concatenate(jerks).mean()) if jerks else float("nan"),
            "styles": styles, "size": mean_figures(list(figs.values()), SIZE_KEYS),
            "aroused_over_calm": aroused_over_calm(
                {s: f["wrist_speed_sw_s"] for s, f in styles.items()})}


def style_comparison(generated: dict[str, dict], captured: dict[str, dict]) -> dict:
    """generated / captured: style label -> its STYLE_KEYS figures. The rank correlation of
    each figure across the styles both have, and the generated aroused / calm speed ratio."""
    common = [s for s in generated if s in captured]
    out = {rank: spearman([generated[s][k] for s in common], [captured[s][k] for s in common])
           for k, rank in STYLE_RANK_KEYS.items()}
    out["aroused_over_calm"] = aroused_over_calm(
        {s: f["wrist_speed_sw_s"] for s, f in generated.items()})
    return out


def style_markdown(name: str, styles: dict, fig: dict) -> str:
    """styles: label -> {"generated": figures, "captured": figures or None}."""
    heads = ("wrist speed (sw/s)", "spread (sw)", "head forward (sw)", "lean (sw)",
             "wrist height (sw)")
    lines = [f"#### Styles: {name} (generated / captured)", "",
             "| style | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
    for label, pair in styles.items():
        cap = pair.get("captured") or {}
        cells = [f"{pair['generated'][k]:.2f} / " + (f"{cap[k]:.2f}" if k in cap else "-")
                 for k in STYLE_KEYS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    ranks = ", ".join(f"{h.split(' (')[0]} {fig.get(r, float('nan')):.2f}"
                      for h, r in zip(heads, STYLE_RANK_KEYS.values()))
    lines += ["", f"Rank correlation with the captured styles: {ranks}.",
              f"Aroused / calm wrist speed: {fig.get('aroused_over_calm', float('nan')):.2f} "
              f"(captured {fig.get('aroused_over_calm_capture', float('nan')):.2f})."]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CI check


def human_scale_check(gen, speeches: list, bone_lengths, styles: list[int],
                      takes: int = 2) -> dict:
    """The size figures and the aroused / calm speed ratio on a small fixed set (one seed,
    `takes` takes per style and speech; no pause figures): cheap enough for a test on the
    bundled weights. The ratio uses whichever aroused and calm styles `styles` holds (nan
    without both)."""
    figs, speed = [], {}
    for si in styles:
        per_style = [clip_figures(joints_of(gen(s.wav, s.words, si, 0, takes), bone_lengths))
                     for s in speeches]
        figs += per_style
        speed[gen.styles[si]] = mean_figures(per_style, ["wrist_speed_sw_s"])["wrist_speed_sw_s"]
    return {**mean_figures(figs, SIZE_KEYS), "style_wrist_speed_sw_s": speed,
            "aroused_over_calm": aroused_over_calm(speed)}
