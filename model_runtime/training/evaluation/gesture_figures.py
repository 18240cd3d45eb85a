# SPDX-License-Identifier: GPL-3.0-or-later
"""Does the motion follow the speech? The gesture figures of ../shared/docs/GESTURE_NOTES.md.

    python -m model_runtime.training.evaluation.gesture_figures --model W.safetensors [--rules]
        [--corpus DIR] [--takes 8] [--styles all] [--expressiveness 2] --out DIR

Every figure runs a generator the way the add-on does (`generate.generate` for a network,
whole speech, K takes in one pass) over every style, on the shared speech clips and, with
--corpus, on held-out voices (the corpus' val_voice utterances). Joints come from the
directions with the model's training bone lengths (metres, TED frame: x right, y DOWN,
z forward, joint 0 the spine at the origin; wrists are joints 6 and 9). With
--expressiveness E each model is also scored through the panel's Expressiveness control at
E, in its own columns: a user control, not the model's result. The captured Bandai motion
(--motion, default the shared npz; walks, runs, dashes and bows left out) is the reference
of the jerk and style figures, and has a column of its own: size figures only, since it has
no speech, and its contents are mostly hands raised and waved, not co-speech gesture.

- speech dependence: mean wrist distance between the output for a speech and for (a) the
  same speech reversed in time, (b) another clip's speech cut or looped to the same length,
  (c) the same speech with another clip's transcript stretched over it, each over the mean
  wrist distance between two noise seeds on the original (same speech, same transcript).
- human-scale figures (`human_scale`), per clip in units of the clip's shoulder width sw:
  hands apart, wrist below its shoulder, spread, wrist speed (mean and 90th percentile, sw/s);
  settled short pauses (word gaps of 0.8 s or more, 0.3 s in from either word, over the
  speed inside words, on every clip and the pause test's joined pair); long silences (two
  utterances with 3.5 s of silence, from 1 s after the last word, over speaking; generated
  for the first 3 clips of each style only, to keep the cost down); jerk over the captured
  clips' jerk.
- style figures (`human_scale`): per style, wrist speed, spread, head forward of the neck,
  lean and wrist height of the generated takes and of the style's captured clips; their
  Spearman rank correlation across the styles; aroused / calm wrist speed (also captured).
- rest in pauses (a diagnostic since issue 24; real speakers show 0.84): two utterances
  with 1.5 s of digital silence between them; mean wrist speed from 0.4 s after the first
  one's last word to the end of the silence, over the mean wrist speed while speaking
  (first word to last word of either utterance, pause left out).
  For diagnosis, not a target: the same without the pause's last 0.5 s, where a speaker
  (and the corpus' gesture units) already prepare the next utterance's first gesture.
  Also for diagnosis: the same two utterances with a pink noise floor 30 dB under the
  speech, as a microphone in a quiet room records them (the pause is then not digital
  silence), and the onset correlation of that take's first utterance.
- onset correlation (a diagnostic; real speakers show 0.02): Pearson correlation of the
  mean wrist speed per frame with the onset strength of the speech (librosa's recipe,
  `speech_onsets.onset_envelope`, averaged over each 1/15 s frame); baseline: the same
  motion against another clip's onset strength.
- beat consistency (a diagnostic): BEAT's score (`metrics.beat_consistency`) against the
  speech's onsets, and against as many onsets drawn uniformly at random (the random-onset
  baseline); `beat_margin` is the difference. For scale, `beat_margin_every_onset` is the
  margin of a motion with a beat on every onset of the speech: with BEAT's 0.3 s width and
  speech of about 4 onsets a second, random onsets already lie near some onset, so even
  that motion is only a little above the random baseline.
- stride autocorrelation: autocorrelation of the mean wrist height at 2 s (30 frames), on
  all the clips spoken one after another (a minute or more of continuous speech).
- gesture space: frames with a wrist above the head top; with a wrist above its own
  shoulder; with at least one wrist between neck height and 0.20 m below the spine joint and
  within 0.45 m of the midline.
- wrist speed: the mean wrist speed over all frames, and over the training motion's (for
  diagnosis: how big the motion is).
- jerk: mean magnitude of the wrists' third difference times fps^3, over the same figure
  for the real motion the model learned from (the corpus' training motion); `join_jerk` is
  the same figure on the frames where two synthesis windows meet over all other frames.
- style separation: per style, the mean pose (all joints, all frames, all clips) of each
  take; `within` is the mean distance between two takes' mean poses of one style,
  `between` the distance between two styles' mean poses; the share of style pairs whose
  `between` exceeds the mean of their two `within`.
- seed poses honoured (networks only; not an issue target, a check of the panel's Seed BVH):
  per style, the first clip started from two seed poses (the left arm hanging; reaching
  forward); the share of starts whose first frame's left upper arm is nearer its own seed's
  than the other seed's.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np

from ... import synthesis, timing
from ...errors import S2AGInputError
from ...text import TimedWord
from ..corpus import recording, tts
from . import human_scale as hs
from . import metrics, speech_onsets
from .human_scale import jerk, joints_of, wrist_speed

FPS = timing.FPS
SR = timing.SAMPLE_RATE
WRISTS = metrics.WRIST_JOINTS
SHOULDERS = hs.SHOULDERS
NECK, HEAD_TOP = 1, 3
PAUSE_S = 1.5
PAUSE_SETTLE_S = 0.4
PAUSE_PREPARE_S = 0.5   # the pause's end, left out of the settled figure
NOISE_FLOOR_DB = 30.0   # pink noise this far under the speech: a quiet room's microphone
STRIDE_FRAMES = timing.STRIDE_FRAMES
BOX_BELOW_SPINE_M = 0.20
BOX_HALF_WIDTH_M = 0.45
CAPTURE_COLUMN = "captured Bandai clips (no speech)"
DEFAULT_SPEECH = Path(__file__).resolve().parents[4] / "shared" / "data" / "speech"
DEFAULT_MOTION = DEFAULT_SPEECH.parent / "motion" / "bandai_upper10_15fps.npz"


@dataclass
class Speech:
    name: str
    wav: np.ndarray          # 16 kHz mono float32
    words: list              # TimedWord

    @property
    def seconds(self) -> float:
        return len(self.wav) / SR


# --------------------------------------------------------------------------- speech sets


def shared_speech(speech_dir) -> list[Speech]:
    """The speech clips of a folder (WAV with its .txt transcript; word timings from a .json
    forced alignment beside it, else the transcript aligned to the audio), as the corpus
    reads them; clips that cannot be read are skipped with their reason."""
    from ..corpus import speech_sources

    out = []
    for path in speech_sources.find_clips(speech_dir):
        try:
            c = speech_sources.load_clip(path)
        except S2AGInputError as exc:
            print(f"[figures] skipped {exc}", file=sys.stderr)
            continue
        out.append(Speech(path.stem, c.wav16k, [TimedWord(w.word, w.start, w.end)
                                                for w in c.words]))
    return out


def heldout_voices(corpus, split: str = "val_voice", n: int = 13, seed: int = 0) -> list:
    """n utterances of the corpus split (held-out voices), drawn at random; utterances whose
    closing words sit piled at the audio's end (untimed by espeak-ng) are left out."""
    recs = [r for r in corpus.utterances() if r["split"] == split
            and not tts.piled_at_the_end([TimedWord(*w) for w in r["words"]], r["seconds"])]
    if not recs:
        raise S2AGInputError(f"the corpus has no {split} utterances")
    pick = np.random.default_rng(seed).choice(len(recs), min(n, len(recs)), replace=False)
    out = []
    for i in sorted(pick):
        u = corpus.utterance(recs[i]["id"])
        out.append(Speech(f"{split}:{recs[i]['id']}", u["wav16k"],
                          [TimedWord(w, a, b) for w, a, b in u["words"]]))
    return out


def fitted(wav: np.ndarray, n: int) -> np.ndarray:
    """wav cut or looped to n samples."""
    return np.resize(wav, n).astype(np.float32)


def stretched(words: list, seconds: float) -> list:
    """Another transcript's words spread over `seconds`."""
    end = max(w.end for w in words) or 1.0
    k = seconds / end
    return [TimedWord(w.word, w.start * k, w.end * k) for w in words]


def joined(a: Speech, b: Speech, gap_s: float) -> tuple[np.ndarray, list]:
    gap = np.zeros(int(round(gap_s * SR)), np.float32)
    shift = a.seconds + gap_s
    words = list(a.words) + [TimedWord(w.word, w.start + shift, w.end + shift) for w in b.words]
    return np.concatenate([a.wav, gap, b.wav]), words


def continuous(speeches: list[Speech]) -> tuple[np.ndarray, list]:
    wav, words, t = [], [], 0.0
    for s in speeches:
        wav.append(s.wav)
        words += [TimedWord(w.word, w.start + t, w.end + t) for w in s.words]
        t += s.seconds
    return np.concatenate(wav), words


# --------------------------------------------------------------------------- generators


class NetworkGenerator:
    """A bundle through `generate.generate`, as the add-on runs it."""

    takes_seed_pose = True

    def __init__(self, bundle, engine=None):
        from ... import backend

        self.bundle = bundle
        self.engine = engine or backend.load_engine(bundle.config, bundle.generator)
        self.styles = list(bundle.speakers)
        self.windows = True

    def __call__(self, wav, words, style: int, seed: int, k: int,
                 seed_pose: np.ndarray | None = None) -> np.ndarray:
        from ...generate import Request, generate

        motion = generate(self.bundle, Request(speech=wav, text=words, n_samples=k,
                                               style=synthesis.Style(speaker=style, seed=seed),
                                               seed_pose=seed_pose),
                          engine=self.engine)
        return motion.trimmed()


class ShapedGenerator:
    """A generator's motion through the panel's Expressiveness control (the offsets from the
    mean pose scaled, `take_keys.shaped_directions`): a user control, scored in its own
    rows and never as the model's result."""

    takes_seed_pose = False

    def __init__(self, gen, mean_dir_vec, expressiveness: float):
        self.gen, self.mean_dir_vec, self.expressiveness = gen, mean_dir_vec, expressiveness
        self.styles, self.windows = gen.styles, gen.windows

    def __call__(self, wav, words, style: int, seed: int, k: int) -> np.ndarray:
        from ...take_keys import shaped_directions

        d = self.gen(wav, words, style, seed, k)
        return shaped_directions(d, self.mean_dir_vec, self.expressiveness).reshape(
            d.shape).astype(np.float32)


class RuleGenerator:
    """The rule-based baseline: the corpus' own gesture units placed on the speech by
    `corpus.compose`, no network (each take its own random draw of units)."""

    takes_seed_pose = False

    def __init__(self, clips, styles: list[str]):
        from ..corpus import compose

        self.pool = compose.UnitPool.of(clips)
        self.styles = [s for s in styles if s in self.pool.by_style]
        self._prosody: dict = {}
        self.windows = False

    def _speech(self, wav, words):
        from ..corpus import prosody

        # the same speech recurs for every style and take: analyse it once
        key = (hashlib.sha1(np.ascontiguousarray(wav).tobytes()).digest(),
               tuple((w.word, w.start, w.end) for w in words))
        if key not in self._prosody:
            self._prosody[key] = prosody.speech_prosody(wav, words)
        return self._prosody[key]

    def __call__(self, wav, words, style: int, seed: int, k: int) -> np.ndarray:
        from ..corpus import compose

        sp = self._speech(wav, words)
        takes = [compose.compose(sp, 0.5, self.pool, np.random.default_rng([seed, i]),
                                 style=self.styles[style]).dir_vec for i in range(k)]
        return np.stack(takes)


# --------------------------------------------------------------------------- figures


def wrist_distance(a: np.ndarray, b: np.ndarray) -> float:
    n = min(a.shape[-3], b.shape[-3])
    w = list(WRISTS)
    return float(np.linalg.norm(a[..., :n, w, :] - b[..., :n, w, :], axis=-1).mean())


def onset_strength_frames(wav: np.ndarray, n_frames: int) -> np.ndarray:
    """librosa's onset strength averaged over each 1/15 s frame."""
    env = speech_onsets.onset_envelope(wav)
    t = speech_onsets.envelope_times(len(env))
    idx = np.minimum((t * FPS).astype(int), n_frames - 1)
    total = np.bincount(idx, env, n_frames)
    count = np.maximum(np.bincount(idx, None, n_frames), 1)
    return total / count


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def gesture_space(j: np.ndarray) -> dict:
    w = j[..., list(WRISTS), :]
    above_head = (w[..., 1] < j[..., [HEAD_TOP], 1]).any(-1)
    above_shoulder = (w[..., 1] < j[..., list(SHOULDERS), 1]).any(-1)
    inside = ((w[..., 1] >= j[..., [NECK], 1]) & (w[..., 1] <= BOX_BELOW_SPINE_M)
              & (np.abs(w[..., 0]) <= BOX_HALF_WIDTH_M)).any(-1)
    return {"above_head": float(above_head.mean()), "above_shoulder": float(above_shoulder.mean()),
            "in_gesture_space": float(inside.mean())}


def real_motion(corpus, bone_lengths, split: str = "train", limit: int = 400) -> dict:
    """The jerk and wrist-speed figures of the corpus' own motion (what the model learned
    from)."""
    recs = [r for r in corpus.utterances() if r["split"] == split][:limit]
    if not recs:
        raise S2AGInputError(f"the corpus has no {split} utterances for the jerk reference")
    joints = [joints_of(corpus.utterance(r["id"])["dir_vec"], bone_lengths) for r in recs]
    return {"jerk": float(np.concatenate([jerk(j) for j in joints]).mean()),
            "speed": float(np.concatenate([wrist_speed(j) for j in joints]).mean())}


def seed_test_poses() -> dict:
    """Two start poses the training motion holds (unit directions, (9, 3)): the left arm
    hanging, and reaching forward with the forearm up (bones 4 and 5)."""
    from ... import skeleton

    hanging = skeleton.TED_MEAN_DIR_VEC.reshape(9, 3).astype(np.float64)
    hanging[4], hanging[5] = [-0.1, 1.0, 0.0], [-0.1, 1.0, 0.1]
    forward = hanging.copy()
    forward[4], forward[5] = [-0.2, 0.7, 0.7], [0.3, -0.2, 0.95]
    return {name: p / np.linalg.norm(p, axis=-1, keepdims=True)
            for name, p in (("hanging", hanging), ("forward", forward))}


def seed_pose_honoured(gen, speech: Speech, style: int) -> list[bool]:
    """Per seed pose: is the first frame's left upper arm nearer its own seed's?"""
    poses = seed_test_poses()
    first = {name: gen(speech.wav, speech.words, style, 0, 1, seed_pose=p.reshape(27))[0, 0]
             .reshape(9, 3)[4] for name, p in poses.items()}
    return [float(first[a] @ poses[a][4]) > float(first[a] @ poses[b][4])
            for a, b in (("hanging", "forward"), ("forward", "hanging"))]


def _join_frames(n: int) -> np.ndarray:
    """Jerk indices (third differences) that touch a window join's cross-fade."""
    hit = np.zeros(max(n - 3, 0), bool)
    for at in range(STRIDE_FRAMES, n, STRIDE_FRAMES):
        hit[max(at - 3, 0):at + timing.N_SEED] = True
    return hit


def _values():
    return field(default_factory=list)


@dataclass
class FigureValues:
    """The values the figures are averaged from, gathered clip by clip over the styles (one
    a clip unless said otherwise), each beside the method that adds it; `summary` turns
    them into the figures."""

    # speech dependence: the mean wrist distance from the output on the clip to the output
    seed: list = _values()                      # with another noise seed
    reversed: list = _values()                  # on the speech reversed in time
    other_speech: list = _values()              # on another clip's speech
    other_text: list = _values()                # under another clip's transcript

    def add_speech_dependence(self, a, other_seed, reversed_, other_speech, other_text):
        """A clip's output (joints) and its outputs changed one way each."""
        self.seed.append(wrist_distance(a, other_seed))
        self.reversed.append(wrist_distance(a, reversed_))
        self.other_speech.append(wrist_distance(a, other_speech))
        self.other_text.append(wrist_distance(a, other_text))

    # per take: wrist speed against the onset strength of the clip, of another clip, and
    # (filled by `pause_pair`) of the pause pair's first utterance under a noise floor
    onset_r: list = _values()
    onset_r_other: list = _values()
    onset_r_floor: list = _values()
    # per take: BEAT's score on the speech's onsets and on as many random ones; the same of
    # a beat on every onset
    beat: list = _values()
    beat_random: list = _values()
    beat_every_onset: list = _values()
    beat_random_every_onset: list = _values()

    def add_onsets(self, a, speed, onset, other_onset, onset_times, rng) -> None:
        """Per take of a clip: its wrist speed against the clip's and another clip's onset
        strength (per frame); BEAT's score on the clip's onsets (s) and on random ones."""
        m = min(speed.shape[-1], len(onset))
        other_onset = np.resize(other_onset, m)
        onsets = onset_times[onset_times < m / FPS]
        for k in range(len(speed)):
            self.onset_r.append(pearson(speed[k, :m], onset[:m]))
            self.onset_r_other.append(pearson(speed[k, :m], other_onset))
            if len(onsets):
                beats = metrics.kinematic_beats(a[k])
                self.beat.append(metrics.beat_consistency(onsets, beats))
                random_onsets = rng.uniform(0, m / FPS, len(onsets))
                self.beat_random.append(metrics.beat_consistency(random_onsets, beats))
                self.beat_every_onset.append(metrics.beat_consistency(onsets, onsets))
                self.beat_random_every_onset.append(
                    metrics.beat_consistency(random_onsets, onsets))

    speed: list = _values()                     # mean wrist speed (m/s)
    jerk: list = _values()
    join_jerk: list = _values()                 # where two synthesis windows meet (networks)
    other_jerk: list = _values()                # on the other frames

    def add_motion(self, a, speed, windows: bool) -> None:
        """A clip's wrist speed and jerk (at the window joins and elsewhere, with windows)."""
        self.speed.append(float(speed.mean()))
        jk = jerk(a)
        self.jerk.append(float(jk.mean()))
        if windows and jk.shape[-1] > STRIDE_FRAMES:
            hit = _join_frames(a.shape[-3])
            self.join_jerk.append(float(jk[..., hit].mean()))
            self.other_jerk.append(float(jk[..., ~hit].mean()))

    # the pause pair: mean wrist speed in the pause, without its last 0.5 s, while speaking;
    # in the pause and while speaking under a noise floor
    pause_speed: list = _values()
    settled_speed: list = _values()
    speaking_speed: list = _values()
    pause_speed_floor: list = _values()
    speaking_speed_floor: list = _values()

    def add_pause(self, speed, speed_floor, in_pause, settled, speaking) -> None:
        """The pause pair's wrist speeds, plain and under the noise floor, and its frames."""
        self.pause_speed.append(float(speed[:, in_pause].mean()))
        self.settled_speed.append(float(speed[:, settled].mean()))
        self.speaking_speed.append(float(speed[:, speaking].mean()))
        self.pause_speed_floor.append(float(speed_floor[:, in_pause].mean()))
        self.speaking_speed_floor.append(float(speed_floor[:, speaking].mean()))

    # appended to by `figures` and `pause_pair` as they go
    short_pause: list = _values()               # `human_scale.pause_sums`: clips, pause pairs
    long_silence: list = _values()              # the first LONG_SILENCE_CLIPS of each style
    stride_ac: list = _values()                 # per style and take, the continuous speech
    seed_pose: list = _values()                 # per style and seed pose (networks)
    space: list = _values()                     # `gesture_space` dicts
    # per style
    size: list = _values()                      # `human_scale.clip_figures` dicts
    take_means: dict = field(default_factory=dict)  # style -> (takes, 10, 3) mean poses
    by_style: dict = field(default_factory=dict)    # style name -> its STYLE_KEYS figures

    def add_style(self, style: int, name: str, clip_means: list, clip_sizes: list) -> None:
        """A style's clips: each take's mean pose per clip, each clip's size figures."""
        self.take_means[style] = np.mean(clip_means, axis=0)     # (takes, 10, 3)
        self.size += clip_sizes
        self.by_style[name] = hs.mean_figures(clip_sizes, hs.STYLE_KEYS)

    def summary(self, names: list, real: dict, capture: dict) -> dict:
        """The figures; `real`: the training motion's (`real_motion`), `capture`: the
        captured clips' (`human_scale.capture_reference`), each possibly empty."""
        seed, speaking, jerk_m_s3 = _mean(self.seed), _mean(self.speaking_speed), _mean(self.jerk)
        beat_random = _mean(self.beat_random)
        out = {
            "seed_wrist_cm": 100 * seed,
            "reversed_over_seed": _mean(self.reversed) / seed if seed > 0 else float("inf"),
            "other_speech_over_seed": (_mean(self.other_speech) / seed if seed > 0
                                       else float("inf")),
            "other_text_over_seed": _mean(self.other_text) / seed if seed > 0 else float("inf"),
            "reversed_wrist_cm": 100 * _mean(self.reversed),
            "pause_over_speaking": _mean(self.pause_speed) / speaking,
            "settled_over_speaking": _mean(self.settled_speed) / speaking,
            "pause_over_speaking_floor": (_mean(self.pause_speed_floor)
                                          / _mean(self.speaking_speed_floor)),
            "onset_correlation": _mean(self.onset_r),
            "onset_correlation_floor": _mean(self.onset_r_floor),
            "onset_correlation_other_speech": _mean(self.onset_r_other),
            "beat_consistency": _mean(self.beat),
            "beat_consistency_random_onsets": beat_random,
            "beat_margin": _mean(self.beat) - beat_random,
            "beat_margin_every_onset": (_mean(self.beat_every_onset)
                                        - _mean(self.beat_random_every_onset)),
            "stride_autocorrelation": _mean(self.stride_ac),
            "jerk_m_s3": jerk_m_s3,
            "jerk_ratio": jerk_m_s3 / real["jerk"] if real.get("jerk") else float("nan"),
            "wrist_speed_m_s": _mean(self.speed),
            "speed_ratio": _mean(self.speed) / real["speed"] if real.get("speed") else float("nan"),
            "join_jerk_ratio": (_mean(self.join_jerk) / _mean(self.other_jerk)
                                if self.join_jerk else float("nan")),
            "seed_pose_honoured": _mean(self.seed_pose),
        }
        for key in ("above_head", "above_shoulder", "in_gesture_space"):
            out[key] = float(np.mean([s[key] for s in self.space]))
        out.update(style_separation(self.take_means, names))
        out.update(self._human_scale(capture, jerk_m_s3))
        return out

    def _human_scale(self, capture: dict, jerk_m_s3: float) -> dict:
        captured = capture.get("styles", {})
        out = {**hs.mean_figures(self.size, hs.SIZE_KEYS),
               "settled_short_pauses": hs.pooled_pause_ratio(self.short_pause),
               "long_silence_over_speaking": _mean(self.long_silence),
               "jerk_over_capture": (jerk_m_s3 / capture["jerk"] if capture.get("jerk")
                                     else float("nan")),
               "aroused_over_calm_capture": capture.get("aroused_over_calm", float("nan")),
               "styles": {s: {"generated": f, "captured": captured.get(s)}
                          for s, f in self.by_style.items()}}
        out.update(hs.style_comparison(self.by_style, captured))
        return out


def _mean(values: list) -> float:
    return float(np.nanmean(values)) if values else float("nan")


def figures(gen, speeches: list[Speech], bone_lengths, takes: int = 8,
            styles: list[int] | None = None, real: dict | None = None,
            log=lambda msg: None, capture: dict | None = None) -> dict:
    """All figures of one generator over `styles` (default every style) and `speeches`;
    `real`: the training motion's figures (`real_motion`), for the jerk and speed ratios;
    `capture`: the captured clips' (`human_scale.capture_reference`), for the jerk against
    the capture and the style figures. The human-scale figures reuse the takes generated
    for the other figures; only the long-silence pair is generated for them, and only for
    the first `human_scale.LONG_SILENCE_CLIPS` clips of each style."""
    styles = list(range(len(gen.styles))) if styles is None else styles
    if len(speeches) < 2:
        raise S2AGInputError("the gesture figures need at least two speech clips")
    n = len(speeches)
    onset = [onset_strength_frames(s.wav, int(np.ceil(s.seconds * FPS))) for s in speeches]
    onset_times = [speech_onsets.onset_times(s.wav) for s in speeches]
    cont_wav, cont_words = continuous(speeches)
    rng = np.random.default_rng(0)
    v = FigureValues()
    for si in styles:
        t0 = time.time()
        means, style_size = [], []
        for i, s in enumerate(speeches):
            other = speeches[(i + 1) % n]
            a = joints_of(gen(s.wav, s.words, si, 0, takes), bone_lengths)
            b = joints_of(gen(s.wav, s.words, si, 1, takes), bone_lengths)
            r = joints_of(gen(s.wav[::-1].copy(), s.words, si, 0, takes), bone_lengths)
            o = joints_of(gen(fitted(other.wav, len(s.wav)), s.words, si, 0, takes),
                          bone_lengths)
            w = joints_of(gen(s.wav, stretched(other.words, s.seconds), si, 0, takes),
                          bone_lengths)
            v.add_speech_dependence(a, b, r, o, w)
            speed = wrist_speed(a)
            v.add_motion(a, speed, gen.windows)
            v.add_onsets(a, speed, onset[i], onset[(i + 1) % n], onset_times[i], rng)
            v.space.append(gesture_space(a))
            means.append(a.mean(axis=-3))            # (takes, 10, 3) per clip
            style_size.append(hs.clip_figures(a))
            v.short_pause.append(hs.pause_sums(hs.wrist_speed_sw(a), s.words))
            if i < hs.LONG_SILENCE_CLIPS:
                v.long_silence.append(long_silence(gen, s, other, si, takes, bone_lengths))
            pause_pair(v, gen, s, other, si, i, takes, bone_lengths, onset[i])
        c = joints_of(gen(cont_wav, cont_words, si, 0, takes), bone_lengths)
        height = -c[..., list(WRISTS), 1].mean(-1)
        v.stride_ac += [pearson(height[k, :-STRIDE_FRAMES], height[k, STRIDE_FRAMES:])
                        for k in range(takes)]
        v.add_style(si, gen.styles[si], means, style_size)
        if gen.takes_seed_pose:
            v.seed_pose += seed_pose_honoured(gen, speeches[0], si)
        log(f"style {si} ({gen.styles[si]}): {time.time() - t0:.1f} s")
    return v.summary(gen.styles, real or {}, capture or {})


def pause_pair(v: FigureValues, gen, s: Speech, other: Speech, style: int, i: int, takes: int,
               bone_lengths, onset: np.ndarray) -> None:
    """Clip `s` (the i-th, `onset` its onset strength) and `other` with a pause between
    them: their short pauses, the wrist speeds in the pause and while speaking; the same
    under a noise floor, and its first utterance's onset correlation."""
    wav, words = joined(s, other, PAUSE_S)
    pj = joints_of(gen(wav, words, style, 0, takes), bone_lengths)
    p = wrist_speed(pj)
    v.short_pause.append(hs.pause_sums(hs.wrist_speed_sw(pj), words))
    # the same as a microphone in a room records it (for diagnosis, not a target)
    floored = recording.with_floor(wav, NOISE_FLOOR_DB, "pink",
                                   np.random.default_rng([style, i]))
    pn = wrist_speed(joints_of(gen(floored, words, style, 0, takes), bone_lengths))
    first = min(pn.shape[-1], len(onset))     # the first utterance's frames
    v.onset_r_floor += [pearson(pn[k, :first], onset[:first]) for k in range(takes)]
    last = max(x.end for x in s.words)
    first2 = s.seconds + PAUSE_S + min(x.start for x in other.words)
    last2 = s.seconds + PAUSE_S + max(x.end for x in other.words)
    t = np.arange(p.shape[-1]) / FPS
    in_pause = (t >= last + PAUSE_SETTLE_S) & (t < s.seconds + PAUSE_S)
    speaking = (((t >= min(x.start for x in s.words)) & (t <= last))
                | ((t >= first2) & (t <= last2)))
    settled = in_pause & (t < s.seconds + PAUSE_S - PAUSE_PREPARE_S)
    v.add_pause(p, pn, in_pause, settled, speaking)


def long_silence(gen, s: Speech, other: Speech, style: int, takes: int, bone_lengths) -> float:
    """`s` and `other` with a long silence between them: the settled speed over speaking."""
    wav, words = joined(s, other, hs.LONG_SILENCE_S)
    j = joints_of(gen(wav, words, style, 0, takes), bone_lengths)
    return hs.long_silence_ratio(hs.wrist_speed_sw(j), words, max(x.end for x in s.words),
                                 s.seconds + hs.LONG_SILENCE_S)


def capture_column(clips: list, ref: dict) -> dict:
    """The captured clips' own size and gesture-space figures (no speech: no speech, pause
    or style-rank figures), a reference column for the table; `ref`: their
    `human_scale.capture_reference`."""
    clips = hs.speech_like(clips)
    space = hs.mean_figures([gesture_space(c.positions) for c in clips])
    return {**ref["size"], **space, "aroused_over_calm": ref["aroused_over_calm"]}


def style_separation(take_means: dict, names: list) -> dict:
    """take_means: style -> (takes, 10, 3) mean pose of each take."""
    def dist(p, q):
        return float(np.linalg.norm(p - q, axis=-1).mean())

    within = {s: np.mean([dist(m[i], m[j]) for i, j in combinations(range(len(m)), 2)])
              for s, m in take_means.items()}
    style_mean = {s: m.mean(0) for s, m in take_means.items()}
    pairs = list(combinations(sorted(take_means), 2))
    if not pairs:
        return {"style_pairs_separated": float("nan"), "style_between_cm": float("nan"),
                "style_within_cm": 100 * float(np.mean(list(within.values())))}
    between = [dist(style_mean[a], style_mean[b]) for a, b in pairs]
    separated = [bt > 0.5 * (within[a] + within[b]) for bt, (a, b) in zip(between, pairs)]
    return {"style_pairs_separated": float(np.mean(separated)),
            "style_between_cm": 100 * float(np.median(between)),
            "style_within_cm": 100 * float(np.mean(list(within.values())))}


# --------------------------------------------------------------------------- the command

# Issue 24's targets. Retired, kept as diagnostic rows: the pause speed (<= 0.4) and onset
# correlation (>= 0.2) targets, which real speakers miss (0.84 and 0.02), the beat margin
# (no motion met it), the gesture space and the style pairs (now the style ranks).
TARGETS = (  # key, test, text
    ("reversed_over_seed", lambda v: v >= 1.0, ">= 1.0"),
    ("other_text_over_seed", lambda v: v >= 0.3, ">= 0.3"),
    ("stride_autocorrelation", lambda v: v <= 0.3, "<= 0.3"),
    ("hands_apart_sw", lambda v: 1.3 <= v <= 1.9, "1.3-1.9"),
    ("spread_sw", lambda v: v >= 0.45, ">= 0.45"),
    ("wrist_speed_sw_s", lambda v: 1.0 <= v <= 2.1, "1.0-2.1"),
    ("above_head", lambda v: v <= 0.01, "<= 1 %"),
    ("above_shoulder", lambda v: 0.05 <= v <= 0.30, "5-30 %"),
    ("settled_short_pauses", lambda v: 0.5 <= v <= 1.1, "0.5-1.1"),
    ("long_silence_over_speaking", lambda v: v <= 0.3, "<= 0.3"),
    ("jerk_over_capture", lambda v: v <= 1.5, "<= 1.5"),
    ("join_jerk_ratio", lambda v: v <= 1.2, "<= 1.2 (no pops)"),
    ("style_rank_wrist_speed", lambda v: v >= 0.7, ">= 0.7"),
    ("style_rank_spread", lambda v: v >= 0.7, ">= 0.7"),
    ("style_rank_head_forward", lambda v: v >= 0.7, ">= 0.7"),
    ("style_rank_lean", lambda v: v >= 0.6, ">= 0.6"),
    ("style_rank_wrist_height", lambda v: v >= 0.6, ">= 0.6"),
    ("aroused_over_calm", lambda v: v >= 1.5, ">= 1.5"),
)
ROWS = (("seed_wrist_cm", "wrist distance between two noise seeds (cm)", "{:.2f}"),
        ("reversed_over_seed", "reversed speech / seed", "{:.2f}"),
        ("other_speech_over_seed", "other speech / seed", "{:.2f}"),
        ("other_text_over_seed", "other transcript / seed", "{:.2f}"),
        ("pause_over_speaking", "wrist speed in a pause / speaking", "{:.2f}"),
        ("settled_over_speaking", "  the same, without its last 0.5 s (preparation)",
         "{:.2f}"),
        ("pause_over_speaking_floor", f"  the same, under a {NOISE_FLOOR_DB:g} dB noise floor",
         "{:.2f}"),
        ("onset_correlation", "onset correlation", "{:.3f}"),
        ("onset_correlation_other_speech", "  against another clip's onsets", "{:.3f}"),
        ("onset_correlation_floor", f"  under a {NOISE_FLOOR_DB:g} dB noise floor", "{:.3f}"),
        ("beat_consistency", "beat consistency", "{:.3f}"),
        ("beat_consistency_random_onsets", "  with random onsets", "{:.3f}"),
        ("beat_margin", "  margin over random onsets", "{:+.3f}"),
        ("beat_margin_every_onset", "  margin of a beat on every onset", "{:+.3f}"),
        ("stride_autocorrelation", "wrist height autocorrelation at 2 s", "{:.2f}"),
        ("hands_apart_sw", "hands apart (sw)", "{:.2f}"),
        ("wrist_below_shoulder_sw", "wrist below its shoulder (sw)", "{:.2f}"),
        ("spread_sw", "spread: a wrist from its mean position in the clip (sw)", "{:.2f}"),
        ("wrist_speed_sw_s", "wrist speed, mean (sw/s)", "{:.2f}"),
        ("wrist_speed_p90_sw_s", "  90th percentile (sw/s)", "{:.2f}"),
        ("above_head", "frames, a wrist above the head", "{:.1%}"),
        ("above_shoulder", "frames, a wrist above its shoulder", "{:.1%}"),
        ("in_gesture_space", "frames, a wrist in the gesture space", "{:.1%}"),
        ("settled_short_pauses", "settled short pauses (word gaps >= 0.8 s) / speaking",
         "{:.2f}"),
        ("long_silence_over_speaking",
         f"long silences ({hs.LONG_SILENCE_S:g} s, from {hs.LONG_SETTLE_S:g} s in) / speaking",
         "{:.2f}"),
        ("wrist_speed_m_s", "wrist speed (m/s)", "{:.3f}"),
        ("speed_ratio", "  over the training motion's", "{:.2f}"),
        ("jerk_over_capture", "jerk / captured motion's", "{:.2f}"),
        ("jerk_ratio", "jerk / training motion's", "{:.2f}"),
        ("join_jerk_ratio", "jerk at window joins / elsewhere", "{:.2f}"),
        ("style_rank_wrist_speed", "styles vs capture, rank correlation: wrist speed", "{:.2f}"),
        ("style_rank_spread", "  spread", "{:.2f}"),
        ("style_rank_head_forward", "  head forward of the neck", "{:.2f}"),
        ("style_rank_lean", "  neck forward of the spine (lean)", "{:.2f}"),
        ("style_rank_wrist_height", "  wrist height", "{:.2f}"),
        ("aroused_over_calm", "aroused / calm styles' wrist speed", "{:.2f}"),
        ("style_pairs_separated", "style pairs further apart than takes", "{:.0%}"),
        ("style_between_cm", "  median distance between styles (cm)", "{:.2f}"),
        ("style_within_cm", "  mean distance between takes (cm)", "{:.2f}"),
        ("seed_pose_honoured", "starts nearer their seed pose (Seed BVH)", "{:.0%}"))


def markdown(results: dict) -> str:
    """results: column name -> figures dict."""
    cols = list(results)
    lines = ["| figure | " + " | ".join(cols) + " | target |",
             "|---|" + "---:|" * len(cols) + "---|"]
    targets = {k: t for k, _, t in TARGETS}
    for key, label, fmt in ROWS:
        cells = []
        for c in cols:
            v = results[c].get(key, float("nan"))
            cells.append("-" if v is None or (isinstance(v, float) and np.isnan(v))
                         else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {targets.get(key, '')} |")
    for c in cols:     # per style, where more than one style was scored
        if len(results[c].get("styles") or {}) > 1:
            lines += ["", hs.style_markdown(c, results[c]["styles"], results[c])]
    return "\n".join(lines)


def check_targets(fig: dict) -> dict:
    """Target -> met, for the figures this generator has (rules have no window joins)."""
    return {k: bool(test(fig[k])) for k, test, _ in TARGETS
            if k in fig and not np.isnan(fig[k])}


def load_capture(path, log) -> tuple[list, dict | None]:
    """The captured Bandai clips and their reference figures; none if the npz is missing."""
    from ..corpus import bandai

    if not Path(path).is_file():
        log(f"no captured motion at {path}: no jerk-vs-capture or style figures")
        return [], None
    clips = bandai.load_npz_clips(path, skip_content=hs.NOT_SPEECH_CONTENT)
    return clips, hs.capture_reference(clips)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m model_runtime.training.evaluation.gesture_figures",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--model", action="append", default=[],
                   help="weights to score (NAME=PATH or PATH; repeat for several)")
    p.add_argument("--rules", action="store_true", help="also score the rule-based baseline")
    p.add_argument("--expressiveness", action="append", type=float, default=[],
                   help="also score each model through the panel's Expressiveness control "
                        "at this value, in its own rows (repeat for several)")
    p.add_argument("--corpus", help="corpus: held-out voices and the jerk reference")
    p.add_argument("--speech", default=str(DEFAULT_SPEECH), help="the shared speech folder")
    p.add_argument("--motion", default=None,
                   help="Bandai npz: the rules' units, the jerk and style reference "
                        "(default: shared)")
    p.add_argument("--voices", type=int, default=13, help="held-out voice utterances")
    p.add_argument("--takes", type=int, default=8)
    p.add_argument("--styles", default="all", help="'all' or comma-separated style indices")
    p.add_argument("--out", required=True)
    return p.parse_args(argv)


def main(argv=None) -> int:
    from ...weights import load_bundle

    args = parse_args(argv)
    log = lambda m: print(f"[figures] {m}", file=sys.stderr, flush=True)  # noqa: E731
    try:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        sets = {"shared speech": shared_speech(args.speech)}
        corpus = None
        if args.corpus:
            from ..corpus.store import Corpus
            corpus = Corpus(args.corpus)
            sets["held-out voices"] = heldout_voices(corpus, n=args.voices)
        gens = {}
        bundles = {}
        for spec in args.model:
            name, _, path = spec.rpartition("=")
            bundles[name or Path(path).stem] = load_bundle(path)
        for name, b in bundles.items():
            gens[name] = NetworkGenerator(b)
            for e in args.expressiveness:
                gens[f"{name} at Expressiveness {e:g}"] = ShapedGenerator(
                    gens[name], b.mean_dir_vec, e)
        any_bundle = next(iter(bundles.values()), None)
        lengths = np.asarray((any_bundle.skeleton or {}).get("training_bone_lengths_m")
                             or metrics.TED_BONE_LENGTHS, np.float32) if any_bundle else None
        motion = args.motion or str(Path(args.speech).parent / "motion" / DEFAULT_MOTION.name)
        clips, capture = load_capture(motion, log)
        if args.rules:
            from ..corpus import bandai
            if not clips:
                raise S2AGInputError(f"--rules needs the captured motion ({motion})")
            styles = list(any_bundle.speakers) if any_bundle else sorted(
                {c.style_label for c in clips})
            gens["rules"] = RuleGenerator(clips, styles)
            if lengths is None:
                lengths = bandai.bone_lengths(clips)
        if not gens:
            raise S2AGInputError("nothing to score: give --model and/or --rules")
        real = real_motion(corpus, lengths) if corpus else None
        styles = None if args.styles == "all" else [int(x) for x in args.styles.split(",")]
        results = {}
        for set_name, speeches in sets.items():
            for name, gen in gens.items():
                log(f"{name} on {set_name}: {len(speeches)} clips")
                fig = figures(gen, speeches, lengths, args.takes, styles, real, log, capture)
                fig["targets_met"] = check_targets(fig)
                results[f"{name} ({set_name})"] = fig
        (out / "gesture_figures.json").write_text(json.dumps(results, indent=1))
        columns = dict(results)
        if capture:     # a reference column, in a file of its own: it is no generator's
            columns[CAPTURE_COLUMN] = capture_column(clips, capture)
            (out / "captured_figures.json").write_text(
                json.dumps({**columns[CAPTURE_COLUMN], "styles": capture["styles"]}, indent=1))
        table = markdown(columns)
        (out / "gesture_figures.md").write_text(table + "\n")
        print(table)
    except S2AGInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
