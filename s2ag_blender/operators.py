# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's operators. Each one reports bad input and changes nothing.

`s2ag.animate` generates in a worker thread when run from the UI (a modal timer polls it, Esc
cancels); from scripts and in background mode (no event loop, timers never fire) `execute()`
runs the same pipeline synchronously.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..model_runtime import bone_map, sphinx_align
from ..model_runtime.errors import S2AGInputError, failure_message
from . import mannequin, pipeline, rig, takes, text_sources
from .worker import GENERATION_FAILED, Worker

TIMER_S = 0.1
_running: dict = {}  # "worker": the Worker of the run in progress (one at a time)


def cancel_running() -> None:
    """Stop a run in progress (the add-on is being disabled)."""
    worker = _running.pop("worker", None)
    if worker is not None:
        worker.cancel()


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


def _set_state(context, running: bool, progress: float, status: str) -> None:
    state = context.window_manager.s2ag_job
    state.running, state.progress, state.status = running, progress, status


def _progress_text(done: int, total: int) -> str:
    return f"Generating: window {done} of {total}"


class S2AG_OT_animate(bpy.types.Operator):
    """Generate co-speech gestures for the speech and write them to the rig as takes"""

    bl_idname = "s2ag.animate"
    bl_label = "Animate"
    bl_options = {'REGISTER', 'UNDO'}
    starting = "Generating..."

    @staticmethod
    def _task(job, progress, cancelled):
        """The worker's job (bpy-free): (motion, solved takes), or None when cancelled."""
        return pipeline.run_and_solve(job, progress, cancelled)

    @classmethod
    def poll(cls, context):
        return not context.window_manager.s2ag_job.running

    # --- shared
    def _prepare(self, context):
        try:
            return pipeline.prepare(context)
        except Exception as exc:  # bad input, or a rig we did not foresee: report, change nothing
            self.report({'ERROR'}, failure_message(
                exc, "S2AG could not read its inputs ({}); nothing was changed"))
        return None

    def _fail(self, context, message: str) -> set:
        _set_state(context, False, 0.0, "Failed: nothing was changed")
        self.report({'ERROR'}, message)
        return {'CANCELLED'}

    def _finish(self, context, job, motion, solved=None) -> set:
        try:
            written = pipeline.write(job, motion, solved)
        except Exception as exc:  # the takes were removed again; say what happened
            return self._fail(context, failure_message(
                exc, "writing the takes failed ({}); nothing was changed"))
        _record_in_panel(context.scene.s2ag, job, written)
        for warning in job.warnings:
            self.report({'WARNING'}, warning)
        first, last = job.frame_start, job.frame_start + _length(written[0]) - 1
        message = (f"S2AG: {len(written)} takes on '{job.obj_name}', frames {first}-{last}; "
                   f"playing take {context.scene.s2ag.style_sample}; {_words_line(context, job)}")
        _set_state(context, False, 1.0, message)
        self.report({'INFO'}, message)
        return {'FINISHED'}

    # --- synchronous: scripts, background mode, redo
    def execute(self, context):
        job = self._prepare(context)
        if job is None:
            return {'CANCELLED'}
        state = context.window_manager.s2ag_job

        def progress(done, total, label=None):
            state.progress = done / total
            state.status = label or _progress_text(done, total)

        try:
            motion = pipeline.run(job, progress=progress)
        except Exception as exc:  # reported as the worker reports it
            return self._fail(context, failure_message(exc, GENERATION_FAILED))
        return self._finish(context, job, motion)

    # --- interactive: worker thread + modal timer
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        job = self._prepare(context)
        if job is None:
            return {'CANCELLED'}
        self._start(context, job)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _start(self, context, job) -> None:
        """Start the worker and the timer that polls it (the modal loop's set-up)."""
        self._job = job
        self._worker = Worker(lambda progress, cancelled:
                              self._task(job, progress, cancelled)).start()
        _running["worker"] = self._worker
        self._timer = context.window_manager.event_timer_add(TIMER_S, window=context.window)
        _set_state(context, True, 0.0, self.starting)
        _redraw(context)

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self._worker.cancel()  # it stops after the window it is on; nothing is written
            _set_state(context, True, context.window_manager.s2ag_job.progress, "Cancelling...")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        for message in self._worker.messages():
            kind = message[0]
            if kind == 'progress':
                _set_state(context, True, message[1] / message[2],
                           message[3] or _progress_text(message[1], message[2]))
            elif kind == 'done':
                self._stop(context)
                return self._finish(context, self._job, *message[1])   # the task's result
            elif kind == 'error':
                self._stop(context)
                return self._fail(context, message[1])
            elif kind == 'cancelled':
                self._stop(context, "Cancelled: nothing was changed")
                self.report({'INFO'}, "S2AG: cancelled; nothing was changed")
                return {'CANCELLED'}
        _redraw(context)
        return {'RUNNING_MODAL'}

    def cancel(self, context):  # Blender ends the modal (file load, quit): stop the worker
        self._worker.cancel()
        self._stop(context, "Cancelled")

    def _stop(self, context, status: str = "") -> None:
        context.window_manager.event_timer_remove(self._timer)
        _running.pop("worker", None)
        _set_state(context, False, 0.0, status)
        _redraw(context)


def _record_in_panel(settings, job, written: list) -> None:
    """What the panel shows of a run that wrote its takes: the batch the Style Sample slider
    switches among, the take playing, and the mapping detected when none was given."""
    takes.record_batch(settings, bpy.data.objects[job.obj_name], written)
    if job.detected_mapping:
        rig.fill_settings(settings, job.detected_mapping)
    settings.style_sample = job.chosen_sample  # its update assigns the take (already playing)


def _words_line(context, job) -> str:
    """How the words got their times; recognised words are written into the scene as text
    strips (or a Text block) to correct and animate again."""
    if not job.recognise:
        return job.alignment.describe()
    where = text_sources.write_words(context.scene, context.scene.s2ag, job.recognised,
                                     job.text_frame, "S2AG")
    return f"{len(job.recognised)} words recognised by pocketsphinx, written as {where}"


def _length(action) -> int:
    start, end = action.frame_range
    return int(round(end - start)) + 1


class S2AG_OT_transcribe(bpy.types.Operator):
    """Recognise the words of the speech and write them as timed text strips (or a Text
    block) to correct; Animate then uses them"""

    bl_idname = "s2ag.transcribe"
    bl_label = "Transcribe"
    bl_options = {'REGISTER', 'UNDO'}
    starting = "Recognising speech..."
    # Animate's worker, timer and Esc handling (borrowed: a registered operator class cannot
    # be subclassed by another).
    poll = S2AG_OT_animate.__dict__["poll"]
    invoke, modal, cancel = S2AG_OT_animate.invoke, S2AG_OT_animate.modal, S2AG_OT_animate.cancel
    _start, _stop, _fail = S2AG_OT_animate._start, S2AG_OT_animate._stop, S2AG_OT_animate._fail

    def _prepare(self, context):
        try:
            return pipeline.transcription(context)
        except S2AGInputError as exc:
            self.report({'ERROR'}, str(exc))
        return None

    @staticmethod
    def _task(job, progress, cancelled):
        try:
            return (pipeline.recognise(job, progress, cancelled),)
        except sphinx_align.Cancelled:
            return None

    def execute(self, context):
        job = self._prepare(context)
        if job is None:
            return {'CANCELLED'}
        try:
            words = pipeline.recognise(job)
        except S2AGInputError as exc:
            return self._fail(context, str(exc))
        return self._finish(context, job, words)

    def _finish(self, context, job, words, _solved=None) -> set:
        if not words:
            return {'CANCELLED'}
        where = text_sources.write_words(context.scene, context.scene.s2ag, words,
                                         job.text_frame, "S2AG")
        message = (f"S2AG: {len(words)} words recognised by pocketsphinx, written as {where}: "
                   "correct them, then Animate")
        _set_state(context, False, 1.0, message)
        self.report({'INFO'}, message)
        return {'FINISHED'}


class S2AG_OT_cancel(bpy.types.Operator):
    """Stop the generation in progress; nothing is written"""

    bl_idname = "s2ag.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return "worker" in _running

    def execute(self, context):
        _running["worker"].cancel()
        return {'FINISHED'}


class S2AG_OT_detect_bones(bpy.types.Operator):
    """Fill the bone mapping from the armature's bone names (and its VRM data)"""

    bl_idname = "s2ag.detect_bones"
    bl_label = "Detect Bones"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        settings = context.scene.s2ag
        try:
            obj = rig.target_armature(context, settings)
            mapping = rig.detect_mapping(obj)
        except S2AGInputError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        if settings.target is None:
            settings.target = obj
        rig.fill_settings(settings, mapping)
        missing = bone_map.missing_slots(mapping)
        if len(missing) == len(bone_map.SLOTS):
            self.report({'WARNING'}, f"no bone of '{obj.name}' was recognised: pick the bones "
                        "in the mapping list by hand")
        elif missing:
            self.report({'WARNING'}, f"'{obj.name}': no bone found for {', '.join(missing)}; "
                        "pick them in the mapping list or leave them unanimated")
        else:
            self.report({'INFO'}, f"'{obj.name}': all {len(mapping)} joints mapped")
        return {'FINISHED'}


def _panel_mapping(context) -> dict:
    return {row.slot: row.bone or None for row in context.scene.s2ag.bone_map
            if row.slot in bone_map.SLOTS}


class S2AG_OT_save_mapping(bpy.types.Operator, ExportHelper):
    """Save the bone mapping as a JSON preset"""

    bl_idname = "s2ag.save_mapping"
    bl_label = "Save Mapping Preset"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    overwrite: BoolProperty(name="Overwrite", default=False,
                            description="Replace an existing preset file")

    def invoke(self, context, event):
        self.overwrite = True  # the file browser itself asks before replacing a file
        return ExportHelper.invoke(self, context, event)

    def execute(self, context):
        settings = context.scene.s2ag
        rig_name = settings.target.name if settings.target else ""
        try:
            path = bone_map.save_preset(self.filepath, _panel_mapping(context), rig_name,
                                        overwrite=self.overwrite)
        except S2AGInputError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"saved the bone mapping to {path}")
        return {'FINISHED'}


class S2AG_OT_load_mapping(bpy.types.Operator, ImportHelper):
    """Load a bone mapping preset (JSON)"""

    bl_idname = "s2ag.load_mapping"
    bl_label = "Load Mapping Preset"
    bl_options = {'REGISTER', 'UNDO'}
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})

    def execute(self, context):
        settings = context.scene.s2ag
        try:
            mapping = bone_map.load_preset(self.filepath)
        except S2AGInputError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        rig.fill_settings(settings, mapping)
        target = settings.target
        absent = [b for b in mapping.values() if b and target and b not in target.data.bones]
        if absent:
            self.report({'WARNING'}, f"'{target.name}' has no bones named "
                        f"{', '.join(absent)}; those rows are ignored until you fix them")
        return {'FINISHED'}


class S2AG_OT_set_style_sample(bpy.types.Operator):
    """Play another take of the latest batch"""

    bl_idname = "s2ag.set_style_sample"
    bl_label = "Set Style Sample"
    bl_options = {'REGISTER', 'UNDO'}
    index: bpy.props.IntProperty(name="Take", min=0)

    def execute(self, context):
        settings = context.scene.s2ag
        count = len(takes.batch_actions(settings))
        if not count or settings.takes_object is None:
            self.report({'ERROR'}, "there are no takes yet: press Animate first")
            return {'CANCELLED'}
        if self.index >= count:
            self.report({'ERROR'}, f"the latest batch has takes 0 to {count - 1}; pick one "
                        "of those")
            return {'CANCELLED'}
        settings.style_sample = self.index  # its update assigns the take
        return {'FINISHED'}


class S2AG_OT_add_mannequin(bpy.types.Operator):
    """Add a simple upper-body character (armature + mesh) to try S2AG on"""

    bl_idname = "s2ag.add_mannequin"
    bl_label = "Add S2AG Mannequin"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        obj = mannequin.build(context)
        settings = context.scene.s2ag
        settings.target = obj
        rig.fill_settings(settings, rig.detect_mapping(obj))
        self.report({'INFO'}, f"added '{obj.name}' and mapped its bones")
        return {'FINISHED'}


classes = (S2AG_OT_animate, S2AG_OT_transcribe, S2AG_OT_cancel, S2AG_OT_detect_bones, S2AG_OT_save_mapping,
           S2AG_OT_load_mapping, S2AG_OT_set_style_sample, S2AG_OT_add_mannequin)
