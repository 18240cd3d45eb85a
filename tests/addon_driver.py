# SPDX-License-Identifier: GPL-3.0-or-later
"""Drive the installed add-on as a user would, in one bpy session. Run by test_addon_*.py.

    python -I tests/addon_driver.py ZIP WEIGHTS SPEECH_WAV WORKDIR

Installs the built zip, then: adds the mannequin, a sound strip and text strips, detects the
bones, animates (execute path, undo recorded as the UI records it), switches takes, checks the
bone directions against the generated motion, undoes; then an SRT file with Mirror and
Expressiveness; then the worker thread the modal path uses; then bad inputs. Prints one
RESULT: JSON line; the tests assert on it.
"""

import dataclasses
import importlib
import json
import math
import os
import re
import sys
import wave

import numpy as np

REPO = "user_default"
MODULE = f"bl_ext.{REPO}.s2ag"


def _install(bpy, zip_path):
    ret = bpy.ops.extensions.package_install_files(filepath=zip_path, repo=REPO,
                                                   enable_on_install=True)
    assert ret == {'FINISHED'} and MODULE in bpy.context.preferences.addons, ret
    return (importlib.import_module(f"{MODULE}.s2ag_blender.pipeline"),
            importlib.import_module(f"{MODULE}.s2ag_blender.worker"),
            importlib.import_module(f"{MODULE}.model_runtime.skeleton"))


def _call(op, *args, **kw):
    """Run an operator; (result set or None, error message or None)."""
    try:
        return sorted(op(*args, **kw)), None
    except RuntimeError as exc:
        return None, str(exc)


def _fcurves(action, obj):
    from bpy_extras import anim_utils
    slot = action.slots[0]
    bag = anim_utils.action_get_channelbag_for_slot(action, slot)
    return [(fc.data_path, fc.array_index, len(fc.keyframe_points)) for fc in bag.fcurves]


def _quaternion_curves(action):
    """(bone, component, key values) of each rotation_quaternion F-curve of an action."""
    from bpy_extras import anim_utils
    bag = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
    for fc in bag.fcurves:
        if fc.data_path.endswith(".rotation_quaternion"):
            co = np.empty(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", co)
            yield fc.data_path.split('"')[1], fc.array_index, co[1::2]


def _key_difference(action, expected: dict) -> float:
    """Largest difference between an action's quaternion keys and expected {bone: (N, 4)}."""
    worst, seen = 0.0, 0
    for bone, component, values in _quaternion_curves(action):
        want = np.asarray(expected[bone])[:, component]
        worst = max(worst, float(np.abs(values - want).max())) if len(values) == len(want) \
            else float("inf")
        seen += 1
    return worst if seen == 4 * len(expected) else float("inf")


def _bone_dirs(obj, names):
    mw = obj.matrix_world
    out = []
    for name in names:
        pb = obj.pose.bones[name]
        d = np.array(mw @ pb.tail - mw @ pb.head)
        out.append(d / np.linalg.norm(d))
    return np.array(out)


def _expected_world(obj, dir_vec, skeleton):
    """World directions the rig should show: TED -> Blender character frame -> the object's
    rotation (the mannequin is built in Blender's convention, so its frame is the identity)."""
    d = np.asarray(dir_vec, np.float64).reshape(-1, 9, 3)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rot = np.array(obj.matrix_world.to_3x3().normalized())
    return d @ skeleton.TED_TO_BLENDER.astype(np.float64).T @ rot.T


def _nose(body):
    """(accent faces, whether every one of their vertices moves with the head alone)."""
    head = body.vertex_groups["head"].index
    faces = [p for p in body.data.polygons if p.material_index == 1]
    on_head = all(len(body.data.vertices[v].groups) == 1
                  and body.data.vertices[v].groups[0].group == head
                  for p in faces for v in p.vertices)
    return [len(faces), on_head, [tuple(round(c, 2) for c in m.diffuse_color)
                                  for m in body.data.materials]]


def _max_angle_deg(a, b):
    cos = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)).max())


def _direction_error(bpy, scene, obj, mapping, start, expected_dirs, after_s=0.5):
    """Largest angle over sampled scene frames that fall exactly on a 15 fps source frame,
    once the take has eased in from the rig's pose (the default Blend In, 0.5 s)."""
    fps = scene.render.fps / scene.render.fps_base
    slots = list(mapping)
    worst, checked = 0.0, 0
    step = round(fps / math.gcd(int(fps), 15))  # scene frames per common tick (8 at 24 fps)
    src_step = round(step * 15 / fps)
    first = math.ceil(after_s * 15 / src_step)
    for j in range(first, expected_dirs.shape[0] // src_step, 3):
        scene.frame_set(start + j * step)
        got = _bone_dirs(obj, [mapping[s] for s in slots])
        want = expected_dirs[j * src_step][[SLOTS.index(s) for s in slots]]
        worst = max(worst, _max_angle_deg(got, want))
        checked += 1
    return worst, checked


SLOTS = ("spine", "neck", "head", "clavicle.L", "upper_arm.L", "forearm.L",
         "clavicle.R", "upper_arm.R", "forearm.R")


def _write_wav(path, samples, rate=16000):
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes((np.clip(samples, -1, 1) * 32767).astype("<i2").tobytes())


def _srt_time(t):
    ms = int(round(t * 1000))
    return f"{ms // 3600000:02d}:{ms // 60000 % 60:02d}:{ms // 1000 % 60:02d},{ms % 1000:03d}"


def _lines_from_words(words_json, per_line=8):
    words = json.load(open(words_json))["words"]
    groups = [words[i:i + per_line] for i in range(0, len(words), per_line)]
    return [(g[0]["start"], g[-1]["end"], " ".join(w["word"] for w in g)) for g in groups]


def happy_path(bpy, pipeline, skeleton, r, weights, wav, work):
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    settings = scene.s2ag
    bpy.data.objects.new("S2AG Mannequin", None)  # the name is taken: it must not be replaced
    r["add_mannequin"], _ = _call(bpy.ops.s2ag.add_mannequin)
    obj = bpy.context.active_object
    r["mannequin"] = {"name": obj.name, "type": obj.type, "bones": len(obj.data.bones),
                      "children": [c.type for c in obj.children],
                      "deform": [m.type for c in obj.children for m in c.modifiers],
                      "placeholder_kept": bpy.data.objects["S2AG Mannequin"].type == 'EMPTY',
                      "nose": _nose(obj.children[0])}
    # Anywhere, any way up: the rig must still face its own way.
    obj.location = (1.0, 2.0, 0.5)
    obj.rotation_euler = (0.0, 0.0, math.radians(90))
    obj.scale = (1.5, 1.5, 1.5)
    bpy.context.view_layer.update()

    se = scene.sequence_editor_create()
    strip = se.strips.new_sound("austen", wav, 1, 10)
    fps = scene.render.fps
    for i, (t0, t1, text) in enumerate(_lines_from_words(wav.replace(".wav", ".words.json"))):
        ts = se.strips.new_effect(f"line {i}", 'TEXT', 2 + i % 2, 10 + round(t0 * fps),
                                  length=max(1, round((t1 - t0) * fps)))
        ts.text = text
    settings.audio_source, settings.sound_strip, settings.text_source = 'STRIP', "austen", 'STRIPS'
    settings.weights_path, settings.engine = weights, 'numpy'
    settings.bone_map.clear()
    r["detect"], _ = _call(bpy.ops.s2ag.detect_bones)
    mapping = {row.slot: row.bone for row in settings.bone_map if row.bone}
    r["mapping"] = mapping

    bpy.ops.ed.undo_push(message="before S2AG")
    before = sorted(a.name for a in bpy.data.actions)
    r["actions_before"] = before
    # undo=True: record the undo step as pressing the button does (scripts skip it).
    r["animate"], r["animate_error"] = _call(bpy.ops.s2ag.animate, 'EXEC_DEFAULT', True)
    new = [a for a in bpy.data.actions if a.name not in before]
    r["new_actions"] = [a.name for a in new]
    r["assigned"] = obj.animation_data.action.name
    r["frame_range"] = list(new[0].frame_range)
    r["fcurves"] = _fcurves(new[0], obj)
    r["strip_range"] = [strip.frame_final_start, strip.frame_final_end]
    r["rotation_modes"] = {b: obj.pose.bones[b].rotation_mode for b in mapping.values()}
    r["fake_users"] = [a.use_fake_user for a in new]

    # The slider switches takes of this batch; out of range it stops at the last take.
    settings.style_sample = 3
    r["assigned_after_slider"] = obj.animation_data.action.name
    settings.style_sample = 30
    r["slider_clamped"] = [settings.style_sample, obj.animation_data.action.name]
    settings.style_sample = 3

    # Bone directions against the motion the same inputs generate.
    job = pipeline.prepare(bpy.context)
    motion = pipeline.run(job)
    expected = _expected_world(obj, motion.trimmed()[3], skeleton)
    r["direction_error_deg"], r["direction_frames"] = _direction_error(
        bpy, scene, obj, mapping, strip.frame_final_start, expected)
    r["motion_frames"] = int(motion.trimmed().shape[1])

    # One undo removes the whole batch.
    name = obj.name
    r["undo"], r["undo_error"] = _call(bpy.ops.ed.undo)
    obj = bpy.data.objects[name]  # undo replaced every datablock: look them up again
    r["actions_after_undo"] = sorted(a.name for a in bpy.data.actions)
    r["assigned_after_undo"] = (obj.animation_data.action.name
                                if obj.animation_data and obj.animation_data.action else None)
    r["takes_after_undo"] = len(bpy.context.scene.s2ag.takes)
    # A sound offset past the end of its sound: nothing of the strip plays.
    moved = bpy.context.scene.sequence_editor.strips["austen"]
    moved.sound_offset = 600.0
    r["offset_past_end"] = _call(bpy.ops.s2ag.animate, 'EXEC_DEFAULT')
    r["actions_after_offset"] = sorted(a.name for a in bpy.data.actions)
    moved.sound_offset = 0.0
    return obj.name


def srt_mirror_run(bpy, pipeline, skeleton, r, obj_name, wav, work):
    """An .srt file, INVOKE_DEFAULT (falls back to execute headless), Mirror, Expressiveness,
    the playhead as start, 3 samples, and 30 fps."""
    scene = bpy.context.scene
    scene.render.fps = 30
    settings = scene.s2ag
    srt = os.path.join(work, "austen.srt")
    with open(srt, "w") as f:
        for i, (t0, t1, text) in enumerate(_lines_from_words(wav.replace(".wav", ".words.json"))):
            f.write(f"{i + 1}\n{_srt_time(t0)} --> {_srt_time(t1)}\n{text}\n\n")
    settings.text_source, settings.text_file = 'FILE', srt
    settings.mirror, settings.expressiveness, settings.n_samples = True, 1.5, 3
    settings.start_at, settings.style_sample = 'PLAYHEAD', 1
    scene.frame_set(40)
    before = {a.name for a in bpy.data.actions}
    r["srt_animate"], r["srt_error"] = _call(bpy.ops.s2ag.animate, 'INVOKE_DEFAULT')
    obj = bpy.data.objects[obj_name]
    new = sorted(a.name for a in bpy.data.actions if a.name not in before)
    r["srt_new_actions"] = new
    r["srt_frame_range"] = list(bpy.data.actions[new[0]].frame_range)
    r["srt_assigned"] = obj.animation_data.action.name
    job = pipeline.prepare(bpy.context)
    motion = pipeline.run(job)
    mean = np.asarray(job.bundle.mean_dir_vec, np.float64).reshape(9, 3)
    d = motion.trimmed()[1].astype(np.float64).reshape(-1, 9, 3)
    d = mean + 1.5 * (d - mean)
    d = skeleton.mirror_dir_vec(d / np.linalg.norm(d, axis=-1, keepdims=True))
    mapping = {row.slot: row.bone for row in settings.bone_map if row.bone}
    r["srt_direction_error_deg"], _ = _direction_error(
        bpy, scene, obj, mapping, 40, _expected_world(obj, d, skeleton))
    # Keys from the playhead, text from the text strips: the strips are still timed against
    # the sound strip, not the playhead.
    settings.text_source = 'STRIPS'
    at_playhead = pipeline.prepare(bpy.context).request.text.lines
    settings.start_at = 'STRIP'
    at_strip = pipeline.prepare(bpy.context).request.text.lines
    r["strip_text_follows_the_sound"] = [bool(at_strip), at_playhead == at_strip]
    settings.mirror, settings.expressiveness, settings.n_samples = False, 1.0, 8
    settings.start_at, settings.text_source = 'STRIP', 'STRIPS'
    scene.render.fps = 24


class _CheckedLayout:
    """Stands in for a UILayout headless; every call must exist in Blender's UILayout API with
    those keyword names, and every property and operator drawn must exist."""

    def __init__(self, bpy, calls):
        self._bpy, self._calls = bpy, calls

    def __getattr__(self, name):
        functions = self._bpy.types.UILayout.bl_rna.functions
        if name not in functions:
            raise AttributeError(f"UILayout has no {name}()")
        params = set(functions[name].parameters.keys())

        def call(*args, **kw):
            unknown = set(kw) - params
            if unknown:
                raise TypeError(f"UILayout.{name}() has no parameter(s) {sorted(unknown)}")
            if name in ("prop", "prop_search"):
                data, prop = args[0], args[1]
                if prop not in data.bl_rna.properties:
                    raise AttributeError(f"{type(data).__name__} has no property {prop}")
                if name == "prop_search" and args[3] not in args[2].bl_rna.properties:
                    raise AttributeError(f"{type(args[2]).__name__} has no {args[3]}")
                self._calls.append((name, prop))
            elif name == "operator":
                group, op = args[0].split(".")
                getattr(getattr(self._bpy.ops, group), op).get_rna_type()  # must exist
                self._calls.append((name, args[0]))
            else:
                self._calls.append((name, kw.get("text", "")))
            return _CheckedLayout(self._bpy, self._calls)
        return call


def panel_draws(bpy, r):
    """The panel and the mapping list draw without errors, idle and while a run is shown."""
    panel_mod = importlib.import_module(f"{MODULE}.s2ag_blender.panel")
    panel_cls = panel_mod.S2AG_PT_main
    methods = {k: v for k, v in vars(panel_cls).items() if callable(v)}
    settings = bpy.context.scene.s2ag
    state = bpy.context.window_manager.s2ag_job
    out = {}
    for running in (False, True):
        state.running = running
        calls = []
        proxy = type("PanelProxy", (), methods)()
        proxy.layout = _CheckedLayout(bpy, calls)
        panel_cls.draw(proxy, bpy.context)
        out["running" if running else "idle"] = calls
    state.running = False
    calls = []
    panel_mod.S2AG_UL_bone_map.draw_item(None, bpy.context, _CheckedLayout(bpy, calls), settings,
                                         settings.bone_map[0], 0, settings, "bone_map_index")
    out["list_row"] = calls
    r["panel"] = out
    properties = importlib.import_module(f"{MODULE}.s2ag_blender.properties")
    r["style_items"] = [item[1] for item in properties._style_items(settings, bpy.context)]
    r["job_state"] = [round(state.progress, 3), state.status]


class _Event:
    def __init__(self, type_, value='NOTHING'):
        self.type, self.value = type_, value


def modal_path(bpy, r):
    """The modal operator's loop, fed timer and Esc events by hand: background mode has no
    event loop, so Blender's own dispatch (and its undo push on FINISHED) is not exercised."""
    import time
    import types
    ops = importlib.import_module(f"{MODULE}.s2ag_blender.operators")
    pipeline = importlib.import_module(f"{MODULE}.s2ag_blender.pipeline")
    cls = ops.S2AG_OT_animate
    # The keys the synchronous path solves for the same inputs (the worker solves them too).
    job = pipeline.prepare(bpy.context)
    expected = dict(pipeline.solved_takes(job, pipeline.run(job)))
    # The operator's own methods (plain, static and class methods) and constants such as its
    # starting status; Blender's RNA members (bl_*, dunders) stay on the registered class.
    methods = {k: v for k, v in vars(cls).items()
               if not k.startswith(("__", "bl_"))
               and isinstance(v, (types.FunctionType, staticmethod, classmethod, str))}
    state = bpy.context.window_manager.s2ag_job
    # Every status the operator sets, in order: a poll may drain several worker messages.
    set_statuses = []
    original_set_state = ops._set_state

    def recording_set_state(context, running, progress, status):
        set_statuses.append(status)
        original_set_state(context, running, progress, status)
    ops._set_state = recording_set_state
    out = {}
    for case in ("finish", "escape"):
        set_statuses.clear()
        reports = []
        op = type("AnimateProxy", (), methods)()
        op.report = lambda kind, msg, reports=reports: reports.append([min(kind), msg])
        before = {a.name for a in bpy.data.actions}
        op._start(bpy.context, op._prepare(bpy.context))
        seen = [(state.running, state.status)]
        result = {'RUNNING_MODAL'}
        # While it runs, the rest of the UI keeps working: other events pass through.
        passes = sorted(op.modal(bpy.context, _Event('MOUSEMOVE')))
        if case == "escape":
            result = op.modal(bpy.context, _Event('ESC', 'PRESS'))
            seen.append((state.running, state.status))
        for _ in range(600):
            if result != {'RUNNING_MODAL'}:
                break
            time.sleep(0.02)
            result = op.modal(bpy.context, _Event('TIMER'))
            seen.append((state.running, state.status))
        new = [a for a in bpy.data.actions if a.name not in before]
        # a take named like an earlier one got Blender's ".001"-style suffix
        take_of = {a.name: re.sub(r"\.\d{3}$", "", a.name) for a in new}
        out[case] = {"result": sorted(result), "reports": reports, "new": len(new),
                     "keys_vs_sync": max((_key_difference(a, expected[take_of[a.name]])
                                          for a in new if take_of[a.name] in expected),
                                         default=None),
                     "keyed_takes_checked": sum(take_of[a.name] in expected for a in new),
                     "statuses": sorted({s for _, s in seen}),
                     "set_statuses": list(set_statuses),
                     "running_after": state.running, "worker_left": "worker" in ops._running,
                     "passes_other_events": passes}
    ops._set_state = original_set_state
    r["modal"] = out


def worker_runs(bpy, pipeline, worker_mod, r):
    """The modal path's worker thread, polled here as the modal timer would poll it."""
    import time
    job = pipeline.prepare(bpy.context)
    before = len(bpy.data.actions)
    w = worker_mod.Worker(lambda progress, cancelled: pipeline.run(job, progress, cancelled))
    w.start().join(60)
    kinds = [m[0] for m in w.messages()]
    r["worker_kinds"] = [kinds.count("progress"), kinds[-1]]
    w = worker_mod.Worker(lambda progress, cancelled: pipeline.run(job, progress, cancelled))
    w.cancel()
    w.start().join(60)
    r["worker_cancelled"] = [m[0] for m in w.messages()]
    r["worker_wrote_nothing"] = len(bpy.data.actions) == before

    def boom(progress, cancelled):
        time.sleep(0.01)
        raise ValueError("a bug")
    w = worker_mod.Worker(boom)
    w.start().join(10)
    r["worker_error"] = w.messages()


def style_choice(bpy, r):
    """The picked style names the takes; one sample with variation 0 is that style's mean."""
    settings = bpy.context.scene.s2ag
    settings.style, settings.n_samples, settings.variation = "2", 1, 0.0
    before = {a.name for a in bpy.data.actions}
    r["style_animate"], r["style_error"] = _call(bpy.ops.s2ag.animate)
    r["style_new_actions"] = sorted(a.name for a in bpy.data.actions if a.name not in before)
    settings.style, settings.n_samples, settings.variation = "0", 8, 1.0


def _quaternion_keys(action) -> np.ndarray:
    """Every quaternion key of an action, in bone and component order."""
    curves = sorted(_quaternion_curves(action), key=lambda c: c[:2])
    return np.concatenate([values for _, _, values in curves])


def bundled_models(bpy, r, weights):
    """With no Weights file the Model picks a bundled model: each one animates the rig, and
    differently."""
    settings = bpy.context.scene.s2ag
    generate = importlib.import_module(f"{MODULE}.model_runtime.generate")
    r["bundled_installed"] = all(p.is_file() for p in generate.BUNDLED_WEIGHTS.values())
    if not r["bundled_installed"]:
        return
    settings.weights_path = ""
    settings.style, settings.n_samples, settings.variation = "0", 1, 0.0
    keys = {}
    models = importlib.import_module(f"{MODULE}.model_runtime.bundled")
    for model in models.NAMES:
        settings.model = model
        before = {a.name for a in bpy.data.actions}
        result, error = _call(bpy.ops.s2ag.animate)
        new = [a for a in bpy.data.actions if a.name not in before]
        r[f"model_{model}"] = [result, error, len(new)]
        if new:
            keys[model] = _quaternion_keys(new[0])
    first, second = (keys.get(m) for m in models.NAMES[:2])
    if first is not None and second is not None and first.shape == second.shape:
        r["models_key_difference"] = float(np.abs(first - second).max())
    settings.model, settings.weights_path = models.DEFAULT_MODEL, weights
    settings.style, settings.n_samples, settings.variation = "0", 8, 1.0


def other_sources(bpy, r, wav, work):
    """Each text source and the audio-file source, one sample each."""
    scene = bpy.context.scene
    settings = scene.s2ag
    settings.n_samples = 1
    srt = open(os.path.join(work, "austen.srt")).read()
    block = bpy.data.texts.new("austen.srt")
    block.write(srt)
    runs = {}

    def attempt(name):
        before = {a.name for a in bpy.data.actions}
        result, error = _call(bpy.ops.s2ag.animate)
        new = sorted(a.name for a in bpy.data.actions if a.name not in before)
        runs[name] = {"result": result, "error": error, "new": new,
                      "range": list(bpy.data.actions[new[0]].frame_range) if new else None}

    settings.text_source, settings.text_block = 'TEXT_BLOCK', block
    attempt("text_block_srt")
    settings.text_source = 'FILE'
    settings.text_file = wav.replace(".wav", ".txt")
    attempt("txt_untimed")
    settings.text_file = wav.replace(".wav", ".words.json")
    attempt("words_json")
    settings.audio_source, settings.audio_file = 'FILE', wav
    scene.frame_set(100)
    attempt("audio_file_at_playhead")
    settings.audio_source, settings.text_source, settings.n_samples = 'STRIP', 'STRIPS', 8
    r["sources"] = runs


def failed_write_restores(bpy, pipeline, r, obj_name):
    """A failure half-way through writing the takes puts everything back."""
    obj = bpy.data.objects[obj_name]
    settings = bpy.context.scene.s2ag
    settings.n_samples, settings.push_to_nla = 4, True
    obj.pose.bones["forearm.R"].rotation_mode = 'XYZ'
    before = sorted(a.name for a in bpy.data.actions)
    assigned = obj.animation_data.action.name
    tracks = [t.name for t in obj.animation_data.nla_tracks]
    batch = [t.action.name for t in settings.takes]
    real = pipeline.keyframes.write_take
    calls = []

    def flaky(*args, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise pipeline.S2AGInputError("the disk is full (a simulated failure)")
        return real(*args, **kw)

    pipeline.keyframes.write_take = flaky
    try:
        result, error = _call(bpy.ops.s2ag.animate)
    finally:
        pipeline.keyframes.write_take = real
    r["failed_write"] = {
        "result": result, "error": error, "calls": len(calls),
        "actions_unchanged": sorted(a.name for a in bpy.data.actions) == before,
        "assigned_unchanged": obj.animation_data.action.name == assigned,
        "tracks_unchanged": [t.name for t in obj.animation_data.nla_tracks] == tracks,
        "batch_unchanged": [t.action.name for t in settings.takes] == batch and bool(batch),
        "rotation_mode": obj.pose.bones["forearm.R"].rotation_mode}
    # The NLA option, for real this time: one new track per take.
    _call(bpy.ops.s2ag.animate)
    r["nla_tracks_added"] = [t.name for t in obj.animation_data.nla_tracks
                             if t.name not in tracks]
    # pipeline.write keys and assigns the takes, and leaves the panel to the operator: the
    # command line keeps no panel state.
    def panel():
        return ([t.action.name for t in settings.takes], settings.takes_object,
                settings.style_sample, [(row.slot, row.bone) for row in settings.bone_map])
    shown = panel()
    job = pipeline.prepare(bpy.context)
    written = pipeline.write(job, pipeline.run(job))
    r["write_leaves_the_panel"] = [panel() == shown,
                                   obj.animation_data.action == written[job.chosen_sample]]
    settings.n_samples, settings.push_to_nla = 8, False


def start_pose_check(bpy, pipeline, r, obj_name):
    """A take starts in the rig's pose at the start frame (the strip's, 10; not the playhead's,
    77, posed differently), eases into the motion over Blend In and, asked to, back to that
    pose at the end; from the model's talking pose it starts as generated. The model itself
    starts in its own talking pose (no seed from the rig), and the playhead is put back."""
    from mathutils import Quaternion
    scene = bpy.context.scene
    settings = scene.s2ag
    obj = bpy.data.objects[obj_name]
    obj.animation_data_clear()
    pb = obj.pose.bones["upper_arm.L"]
    pb.rotation_mode = 'QUATERNION'
    for frame, degrees in ((10, 60), (77, -30)):
        pb.rotation_quaternion = Quaternion((1, 0, 0), math.radians(degrees))
        pb.keyframe_insert("rotation_quaternion", frame=frame)
    at_start = np.array(Quaternion((1, 0, 0), math.radians(60)))
    scene.frame_set(77)
    rate = scene.render.fps / scene.render.fps_base

    settings.start_from, settings.blend_in = 'CURRENT', 0.5
    settings.return_to_start, settings.blend_out = True, 0.5
    job = pipeline.prepare(bpy.context)
    r["frame_after_prepare"] = scene.frame_current
    r["seed_pose"] = job.request.seed_pose
    r["shaping"] = [job.shaping.blend_in_s, job.shaping.blend_out_s]
    motion = pipeline.run(job)

    def first_take(shaping):
        solved = pipeline.solved_takes(dataclasses.replace(job, shaping=shaping), motion)
        return next(iter(solved))[1]["upper_arm.L"]

    eased = first_take(job.shaping)
    plain = first_take(dataclasses.replace(job.shaping, blend_in_s=0.0, blend_out_s=None))

    def degrees_apart(q, p):   # atan2 keeps its precision near 0 (arccos of a dot does not)
        q, p = np.asarray(q, np.float64), np.asarray(p, np.float64) * np.sign(np.dot(q, p))
        return float(np.degrees(4 * np.arctan2(np.linalg.norm(q - p), np.linalg.norm(q + p))))

    settle = int(round(0.5 * rate))
    r["start_pose_deg"] = [degrees_apart(eased[0], at_start), degrees_apart(eased[-1], at_start)]
    r["after_blend_in_deg"] = max(degrees_apart(eased[f], plain[f])
                                  for f in range(settle, len(plain) - settle))
    r["neutral_first_vs_start_deg"] = degrees_apart(plain[0], at_start)
    settings.start_from = 'NEUTRAL'
    r["neutral_shaping"] = [pipeline.prepare(bpy.context).shaping.blend_in_s]
    settings.start_from, settings.return_to_start = 'CURRENT', False
    obj.animation_data_clear()
    pb.rotation_quaternion = (1, 0, 0, 0)


def vrm_detect(bpy, r):
    """A rig with meaningless bone names but a VRM humanoid map in a custom property."""
    names = {"upperChest": "b_chest", "neck": "b_neck", "head": "b_head",
             "leftShoulder": "b_l1", "leftUpperArm": "b_l2", "leftLowerArm": "b_l3",
             "rightShoulder": "b_r1", "rightUpperArm": "b_r2", "rightLowerArm": "b_r3"}
    arm = bpy.data.objects.new("VRM rig", bpy.data.armatures.new("VRM rig"))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode='EDIT')
    parent = None
    for i, bone_name in enumerate(["b_hips", *names.values()]):
        eb = arm.data.edit_bones.new(bone_name)
        eb.head, eb.tail = (0, 0, i * 0.1), (0, 0, i * 0.1 + 0.1)
        eb.parent, parent = parent, eb
    bpy.ops.object.mode_set(mode='OBJECT')
    arm.data["vrm_humanoid"] = names
    settings = bpy.context.scene.s2ag
    target = settings.target
    settings.target = arm
    r["vrm_detect"], _ = _call(bpy.ops.s2ag.detect_bones)
    r["vrm_mapping"] = {row.slot: row.bone for row in settings.bone_map}
    settings.target = target
    bpy.ops.s2ag.detect_bones()
    bpy.data.objects.remove(arm)


def bad_inputs(bpy, r, obj_name, weights, work):
    """Each must fail with a message and leave the actions and the rig's animation alone."""
    scene = bpy.context.scene
    settings = scene.s2ag
    se = scene.sequence_editor
    obj = bpy.data.objects[obj_name]
    cases = {}

    def attempt(name):
        before = sorted(a.name for a in bpy.data.actions)
        assigned = obj.animation_data.action if obj.animation_data else None
        result, error = _call(bpy.ops.s2ag.animate)
        cases[name] = {"result": result, "error": error,
                       "unchanged": (sorted(a.name for a in bpy.data.actions) == before and
                                     (obj.animation_data.action if obj.animation_data
                                      else None) == assigned)}

    # No text: the text strips are muted, in a build without pocketsphinx (with it, Animate
    # recognises the words instead: tests/test_addon_transcribe.py).
    for s in se.strips_all:
        if s.type == 'TEXT':
            s.mute = True
    sphinx_align = importlib.import_module(f"{MODULE}.model_runtime.sphinx_align")
    installed = sys.modules.get("pocketsphinx")
    sys.modules["pocketsphinx"] = None   # import pocketsphinx raises ImportError
    sphinx_align.load_error.cache_clear()
    try:
        attempt("no_text")
    finally:
        if installed is None:
            del sys.modules["pocketsphinx"]
        else:
            sys.modules["pocketsphinx"] = installed
        sphinx_align.load_error.cache_clear()
    late = se.strips.new_effect("late", 'TEXT', 5, 10 + 24 * 9, length=24)
    late.text = "words after the speech"
    attempt("text_after_audio")
    se.strips.remove(late)
    for s in se.strips_all:
        if s.type == 'TEXT':
            s.mute = False

    silent = os.path.join(work, "silent.wav")
    _write_wav(silent, np.zeros(16000 * 3))
    strip = se.strips.new_sound("silence", silent, 6, 10)
    settings.sound_strip = "silence"
    attempt("silent_audio")
    se.strips.remove(strip)
    settings.audio_source, settings.audio_file = 'FILE', os.path.join(work, "missing.wav")
    attempt("missing_audio")
    corrupt = os.path.join(work, "corrupt.wav")
    with open(corrupt, "wb") as f:
        f.write(b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk")
    settings.audio_file = corrupt
    attempt("corrupt_audio")
    settings.audio_source, settings.sound_strip = 'STRIP', "austen"

    broken = os.path.join(work, "broken.safetensors")
    with open(broken, "wb") as f:
        f.write(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    settings.weights_path = broken
    attempt("broken_weights")
    generate = importlib.import_module(f"{MODULE}.model_runtime.generate")
    r["default_weights_exist"] = generate.DEFAULT_WEIGHTS.is_file()
    # A build without bundled weights: hide the installed copy's file (never the source tree's).
    hidden = generate.DEFAULT_WEIGHTS.with_name(generate.DEFAULT_WEIGHTS.name + ".hidden")
    if r["default_weights_exist"]:
        generate.DEFAULT_WEIGHTS.rename(hidden)
    try:
        settings.weights_path = ""
        attempt("no_weights_chosen")
    finally:
        if r["default_weights_exist"]:
            hidden.rename(generate.DEFAULT_WEIGHTS)
    settings.weights_path = weights

    cube = bpy.data.objects.new("Cube", bpy.data.meshes.new("Cube"))
    scene.collection.objects.link(cube)
    settings.target = None
    bpy.context.view_layer.objects.active = cube
    attempt("not_an_armature")

    # A linked rig: write the armature to a library .blend and link it back.
    lib_path = os.path.join(work, "rig_library.blend")
    bpy.data.libraries.write(lib_path, {obj}, fake_user=True)
    with bpy.data.libraries.load(lib_path, link=True) as (src, dst):
        dst.objects = [obj_name]
    linked = dst.objects[0]
    scene.collection.objects.link(linked)
    settings.target = linked
    attempt("linked_rig")
    settings.target = obj
    bpy.context.view_layer.objects.active = obj

    # Missing slots: the left arm is unmapped -> animate the rest, with a warning.
    for row in settings.bone_map:
        if row.slot.endswith(".L"):
            row.bone = ""
    before = {a.name for a in bpy.data.actions}
    result, error = _call(bpy.ops.s2ag.animate)
    new = [a for a in bpy.data.actions if a.name not in before]
    cases["missing_slots"] = {"result": result, "error": error, "takes": len(new),
                              "bones": sorted({p.split('"')[1] for p, _, _ in
                                               _fcurves(new[0], obj)}) if new else []}
    r["bad"] = cases


def mapping_presets(bpy, r, work):
    settings = bpy.context.scene.s2ag
    path = os.path.join(work, "mapping.json")
    saved = {row.slot: row.bone for row in settings.bone_map}
    r["save_mapping"], _ = _call(bpy.ops.s2ag.save_mapping, filepath=path)
    r["save_again"], r["save_again_error"] = _call(bpy.ops.s2ag.save_mapping, filepath=path)
    for row in settings.bone_map:
        row.bone = ""
    r["load_mapping"], _ = _call(bpy.ops.s2ag.load_mapping, filepath=path)
    r["mapping_round_trip"] = {row.slot: row.bone for row in settings.bone_map} == saved


def main(zip_path, weights, wav, work):
    import bpy
    r = {}
    pipeline, worker_mod, skeleton = _install(bpy, zip_path)
    r["panel_registered"] = hasattr(bpy.types, "S2AG_PT_main")
    obj_name = happy_path(bpy, pipeline, skeleton, r, weights, wav, work)
    srt_mirror_run(bpy, pipeline, skeleton, r, obj_name, wav, work)
    panel_draws(bpy, r)
    style_choice(bpy, r)
    bundled_models(bpy, r, weights)
    worker_runs(bpy, pipeline, worker_mod, r)
    modal_path(bpy, r)
    other_sources(bpy, r, wav, work)
    failed_write_restores(bpy, pipeline, r, obj_name)
    start_pose_check(bpy, pipeline, r, obj_name)
    vrm_detect(bpy, r)
    bad_inputs(bpy, r, obj_name, weights, work)
    mapping_presets(bpy, r, work)
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
