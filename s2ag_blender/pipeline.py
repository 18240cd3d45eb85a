# SPDX-License-Identifier: GPL-3.0-or-later
"""The animate pipeline in three steps, so the modal, the synchronous and the command-line
paths share it.

    prepare(context)        main thread: read and check every input -> Job (nothing changes);
                            from the panel's settings, or the command line's own `Choices`
    run(job, ...)           any thread, no bpy: speech + text -> Motion
    solved_takes(job, m)    any thread, no bpy: Motion -> each take's keys (take_keys;
                            run_and_solve: both)
    write(job, m)           main thread: K takes as actions, the chosen one assigned; on
                            failure the file is restored. The panel's record of the batch
                            is the operator's; the command line keeps none
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..model_runtime import (backend, blas_kernels, bvh, memory_budget, retarget, subtitles,
                             take_keys, weights)
from ..model_runtime.bone_map import SLOTS
from ..model_runtime.defaults import DEFAULTS
from ..model_runtime.errors import S2AGInputError, listed
from ..model_runtime import sphinx_align
from ..model_runtime.generate import Request, aligned_words, generate, quiet_speech_warning
from ..model_runtime.synthesis import Motion, Style
from ..model_runtime.timing import SAMPLE_RATE
from . import audio_source, keyframes, rig, text_sources, weights_cache


@dataclass
class Job:
    request: Request
    bundle: object
    bundle_key: tuple
    engine_choice: str
    obj_name: str
    probed: retarget.RigRest       # the mapped bones as Blender evaluates them (constraints too)
    mapping: dict                  # slot -> bone, mapped slots only
    frame: np.ndarray              # (3, 3) the rig's character frame in world space
    base_quats: dict               # bone -> (4,) the rig's rotations at the start frame
    frame_start: int
    fps: tuple                     # (scene fps, fps_base)
    take_names: list
    shaping: take_keys.Shaping     # expressiveness, mirror, easing from and to the start pose
    nla: bool
    chosen_sample: int
    style_name: str = ""
    take_styles: tuple = ()        # each take's style, an index into bundle.speakers
    warnings: list = field(default_factory=list)
    detected_mapping: dict | None = None   # the operator puts it in the panel on success
    alignment: object = None       # sphinx_align.Alignment once run() has timed the words
    recognise: bool = False        # no text was given: run() recognises the speech
    recognised: list = field(default_factory=list)   # the words it recognised
    text_frame: int = 0            # where recognised words go as text strips


@dataclass(frozen=True)
class Choices:
    """What to animate and how: the panel's settings (`choices_from_settings`) or the command
    line's options, one typed path into `prepare`, which reads no panel setting. Unset
    fields are `DEFAULTS`'."""

    obj: object                    # the armature
    speech: audio_source.Speech    # 16 kHz samples, name, the frame the keys start at
    track: subtitles.TextTrack
    fps: tuple = (24, 1.0)         # the scene's (fps, fps_base): the keys' rate
    bone_map: tuple = ()           # ((slot, bone), ...); empty: detected on the rig
    weights_path: str = ""         # "" : the bundled `model`
    model: str = DEFAULTS.model    # a name in bundled.MODELS
    engine: str = DEFAULTS.engine
    style: object = None           # a style of the weights by index or name; None: the default
    styles: tuple = ()             # several styles, one take each (then n_samples is unused)
    n_samples: int = DEFAULTS.n_samples
    seed: int = DEFAULTS.seed
    variation: float = DEFAULTS.variation
    shaping: take_keys.Shaping = take_keys.Shaping()
    seed_bvh: tuple | None = None  # (path, frame): condition the model on that pose
    nla: bool = False
    chosen_sample: int = DEFAULTS.sample   # the take the rig plays
    text_frame: int = 0            # the frame text strips are timed from (the speech's)


def choices_from_settings(context) -> Choices:
    """The panel's settings as Choices; reads the speech and the text, changes nothing."""
    scene = context.scene
    settings = scene.s2ag
    obj = rig.target_armature(context, settings)
    speech = audio_source.gather(scene, settings)
    # text strips are timed against the sound strip; the keys may start at the playhead
    try:
        track = text_sources.gather(scene, settings, speech.start_frame)
    except text_sources.NoText as exc:
        if (reason := sphinx_align.load_error()) is not None:   # a build without pocketsphinx
            raise S2AGInputError(f"{exc}; the speech cannot be recognised instead: "
                                 f"{reason}") from None
        track = None   # no words given: run() recognises them in the speech
    speech_frame = speech.start_frame
    if not (settings.start_at == 'STRIP' and settings.audio_source == 'STRIP'):
        speech = dataclasses.replace(speech, start_frame=scene.frame_current)
    if settings.style == "":   # the stored choice is not in these weights' list
        raise S2AGInputError("the style chosen in the S2AG panel is not in these weights: "
                             "pick one of theirs")
    return Choices(
        obj=obj, speech=speech, track=track, fps=(scene.render.fps, scene.render.fps_base),
        bone_map=rig.mapping_rows(settings),
        weights_path=bpy.path.abspath(settings.weights_path) if settings.weights_path else "",
        model=settings.model,
        engine=settings.engine, style=settings.style, n_samples=int(settings.n_samples),
        seed=int(settings.seed), variation=float(settings.variation),
        shaping=take_keys.Shaping.of_options(
            settings.expressiveness, settings.mirror, settings.start_from == 'CURRENT',
            settings.blend_in, settings.return_to_start, settings.blend_out),
        seed_bvh=((bpy.path.abspath(settings.seed_bvh), int(settings.seed_bvh_frame))
                  if settings.seed_bvh else None),
        nla=bool(settings.push_to_nla), chosen_sample=int(settings.style_sample),
        text_frame=speech_frame)


def take_name(audio_name: str, style_name: str, index: int) -> str:
    return f"{audio_name} S2AG style {style_name} take {index}"


def _probe_at(scene, obj, mapping, frame: int):
    """The rig as evaluated at `frame` (rig.probe); the playhead is put back."""
    here, sub = scene.frame_current, scene.frame_subframe
    if here != frame:
        scene.frame_set(frame)
    try:
        return rig.probe(obj, mapping)
    finally:
        if here != frame:
            scene.frame_set(here, subframe=sub)


def _mapping(obj, rows) -> tuple[dict, list, dict | None]:
    """(mapped slots, warnings, the detected mapping when no rows were given)."""
    detected = None if rows else rig.detect_mapping(obj)
    full, notes = (detected, []) if detected else rig.mapping_from_rows(obj, rows)
    mapped = {s: b for s, b in full.items() if b}
    missing = [s for s in SLOTS if s not in mapped]
    if not mapped:
        raise S2AGInputError(f"none of the model's joints is mapped to a bone of "
                             f"'{obj.name}': use Detect Bones or pick the bones in the S2AG "
                             "panel's mapping list (the command line uses the mapping saved "
                             "in the --blend file)")
    warnings = []
    if missing:
        warnings.append(f"'{obj.name}' has no bone mapped for {', '.join(missing)}: those "
                        "joints are not animated (map them in the S2AG panel to add them; "
                        "the command line uses the mapping saved in the --blend file)")
    if notes:
        warnings.append("ignored mapping rows: " + "; ".join(notes))
    return mapped, warnings, detected


def prepare(context, saving: bool = False, choices: Choices | None = None) -> Job:
    """Read and check everything on the main thread; raises S2AGInputError, changes nothing.
    `choices`: the command line's (default: the panel's settings). `saving`: a .blend will be
    saved with the takes (the memory check counts the save)."""
    # Before any worker starts: a BLAS kernel switch that register() had to leave (other
    # Python threads were running then) goes ahead now if it can; a no-op once done.
    blas_kernels.use_cpu_kernels()
    scene = context.scene
    c = choices or choices_from_settings(context)
    rig.check_armature(c.obj)
    mapping, warnings, detected = _mapping(c.obj, c.bone_map)
    key, bundle = weights_cache.bundle_for(weights_cache.weights_file(c.weights_path, c.model))
    backend.engine_name(c.engine)  # a missing torch fails now; it loads in run()
    speakers = [weights.style_index(bundle, x) for x in (c.styles or [c.style])]
    speech = c.speech
    recognise = c.track is None
    track = c.track or subtitles.TextTrack(text="", source="the recognised words")
    warnings = [*speech.warnings, *track.notes, *warnings]
    if note := quiet_speech_warning(bundle, speech.samples):
        warnings.append(note)
    if not recognise:
        track = subtitles.check_against_audio(track, speech.duration_s)
    frame = retarget.character_frame(rig.rest(c.obj, mapping), mapping)
    # Probing measures how the mapped bones really follow each other (constraints, drivers):
    # the keys are turns from the rig as Blender shows it at the start frame. The model starts
    # in its own talking pose (a rig's T-pose as its seed takes seconds to wear off); the
    # take eases from the rig's pose into it instead.
    probed, base = _probe_at(scene, c.obj, mapping, speech.start_frame)
    seed = None if c.seed_bvh is None else bvh.seed_pose_from_bvh(*c.seed_bvh,
                                                                  bundle.mean_dir_vec)
    k = len(speakers) if c.styles else c.n_samples
    rate = c.fps[0] / c.fps[1]
    need = memory_budget.estimate(speech.duration_s, rate, k,
                                  len({b for b in mapping.values() if b}), saving)
    if note := memory_budget.check(need, speech.duration_s, rate, k):
        warnings = [*warnings, note]
    style = Style(speaker=tuple(speakers) if c.styles else speakers[0], variation=c.variation,
                  seed=c.seed)
    request = Request(speech=speech.samples, text=track, sample_rate=SAMPLE_RATE, n_samples=k,
                      style=style, seed_pose=seed)
    take_styles = tuple(speakers) * (k // len(speakers))
    labels = [bundle.speakers[s] for s in take_styles]
    style_name = ", ".join(labels) if c.styles else labels[0]
    return Job(request=request, bundle=bundle, bundle_key=key, engine_choice=c.engine,
               obj_name=c.obj.name, probed=probed, mapping=mapping, frame=frame,
               base_quats=base, frame_start=speech.start_frame,
               fps=tuple(c.fps),
               take_names=[take_name(speech.name, labels[i], i) for i in range(k)],
               shaping=c.shaping, nla=c.nla, chosen_sample=min(c.chosen_sample, k - 1),
               style_name=style_name, take_styles=take_styles, warnings=warnings,
               detected_mapping=detected, recognise=recognise, text_frame=c.text_frame)


def run(job: Job, progress=None, cancelled=None) -> Motion | None:
    """Generation proper: bpy-free, so the modal operator runs it in a worker thread.
    Untimed text is aligned first; `job.alignment` then says how (and its notes join the
    warnings)."""
    req = job.request
    try:
        if job.recognise:
            job.recognised = recognise(job, progress, cancelled)
            req = dataclasses.replace(req, text=job.recognised)
        words, job.alignment = aligned_words(req.text, req.speech, cancelled=cancelled)
    except sphinx_align.Cancelled:
        return None
    job.warnings.extend(job.alignment.notes)
    engine = weights_cache.engine_for(job.bundle_key, job.bundle, job.engine_choice)
    return generate(job.bundle, dataclasses.replace(req, text=words), engine=engine,
                    progress=progress, cancelled=cancelled)


@dataclass
class Transcription:
    """What the Transcribe button recognises: the speech, and the frame strips start at."""

    request: Request
    text_frame: int


def transcription(context) -> Transcription:
    """The panel's speech, read on the main thread for `recognise`; changes nothing."""
    speech = audio_source.gather(context.scene, context.scene.s2ag)
    return Transcription(Request(speech=speech.samples), speech.start_frame)


def recognise(job, progress=None, cancelled=None) -> list:
    """The words in the job's speech (sphinx_align.recognise), with a progress label; bpy-free.
    S2AGInputError when none are heard: nothing is keyed or written."""
    hearing = None if progress is None else (
        lambda d, t: progress(d, t, f"Recognising speech: {d / SAMPLE_RATE / 2:.0f} of "
                                    f"{t / SAMPLE_RATE / 2:.0f} s"))
    return sphinx_align.recognise(job.request.speech, hearing, cancelled)


class _Snapshot:
    """What writing takes may change, to put back when it fails half-way."""

    def __init__(self, obj):
        self.actions = set(bpy.data.actions)
        self.fake_users = {a.name: a.use_fake_user for a in bpy.data.actions}
        ad = obj.animation_data
        self.had_anim = ad is not None
        self.action = ad.action if ad else None
        self.slot = getattr(ad, "action_slot", None) if ad else None
        self.tracks = set(t.name for t in ad.nla_tracks) if ad else set()
        self.modes = {pb.name: pb.rotation_mode for pb in obj.pose.bones}

    def restore(self, obj) -> None:
        for action in [a for a in bpy.data.actions if a not in self.actions]:
            bpy.data.actions.remove(action)
        for action in bpy.data.actions:
            action.use_fake_user = self.fake_users.get(action.name, action.use_fake_user)
        ad = obj.animation_data
        if ad is not None:
            for track in [t for t in ad.nla_tracks if t.name not in self.tracks]:
                ad.nla_tracks.remove(track)
            if not self.had_anim:
                obj.animation_data_clear()
            else:
                ad.action = self.action
                if self.slot is not None and hasattr(ad, "action_slot"):
                    ad.action_slot = self.slot
        for pb in obj.pose.bones:
            pb.rotation_mode = self.modes.get(pb.name, pb.rotation_mode)


def solved_takes(job: Job, motion: Motion):
    """(take name, {bone: (N, 4) float32 keys at the scene rate}) for each take; bpy-free."""
    rate = job.fps[0] / job.fps[1]
    for i, keys in take_keys.solve_takes(job.probed, job.mapping, job.frame, job.base_quats,
                                         motion.trimmed(), job.bundle.mean_dir_vec,
                                         job.shaping, rate, motion.fps):
        yield job.take_names[i], keys


def run_and_solve(job: Job, progress=None, cancelled=None):
    """`run`, then every take solved: the modal operator's worker does both, so the main
    thread is left only Blender's own key writing. (Motion, solved takes), or None."""
    motion = run(job, progress=progress, cancelled=cancelled)
    if motion is None or (cancelled is not None and cancelled()):
        return None
    return motion, list(solved_takes(job, motion))


def write(job: Job, motion: Motion, solved=None) -> list:
    """Write all K takes, assign the chosen one; all or nothing. `solved`: the takes from
    `run_and_solve`; without it they are solved here, a group at a time. No panel setting
    changes (the operator records the batch in the panel)."""
    obj = bpy.data.objects.get(job.obj_name)
    if obj is None or obj.type != 'ARMATURE':
        raise S2AGInputError(f"the armature '{job.obj_name}' was removed or renamed while the "
                             "motion was generated; run Animate again")
    # Rigify limbs default to IK: key their switches to FK so the keyed FK controls move.
    switches = keyframes.rigify_fk_switches(obj, job.mapping.values())
    snapshot = _Snapshot(obj)
    written = []
    try:
        for name, take in (solved_takes(job, motion) if solved is None else solved):
            written.append(keyframes.write_take(obj, name, take, job.frame_start, *job.fps,
                                                nla=job.nla, constants=switches))
        keyframes.assign_take(obj, written[job.chosen_sample])
    except BaseException:
        snapshot.restore(obj)
        raise
    switched = sorted({n for a in written for n in a.get(keyframes.ROTATION_MODE_CHANGED, ())})
    if switched:
        job.warnings.append(f"{len(switched)} bones of '{obj.name}' were switched to "
                            f"quaternion rotation to take the keys ({listed(switched, 6)}); "
                            "a driver or key on their Euler or axis-angle rotation no longer "
                            "moves them "
                            "(Undo switches them back)")
    return written
