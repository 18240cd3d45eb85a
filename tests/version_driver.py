# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's main path on one Blender version, as a user drives it. Run by
test_blender_versions.py with that version's Python (bpy 4.2, 4.5, 5.2; 5.0 runs the full
tests/addon_driver.py):

    python -I tests/version_driver.py ZIP SPEECH_WAV

Installs and enables the built zip, adds the mannequin, the speech (a sound strip, or the
audio file where this Blender has no audio library) and its transcript, detects the bones,
animates with the bundled weights (undo recorded as the UI records it), checks the keys and
the bone directions against the generated motion, moves the style slider, undoes. Prints one
RESULT: JSON line; bpy needs no torch here.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from addon_driver import (SLOTS, _call, _direction_error,  # noqa: E402
                          _expected_world, _install)


def _fcurve_paths(action, obj):
    """(data path, index) of an action's F-curves: layered actions (4.4+) or legacy ones."""
    if hasattr(action, "slots") and len(action.slots):
        from bpy_extras import anim_utils
        curves = anim_utils.action_get_channelbag_for_slot(action, action.slots[0]).fcurves
    else:
        curves = action.fcurves
    return sorted((fc.data_path, fc.array_index, len(fc.keyframe_points)) for fc in curves)


def _add_speech(bpy, scene, wav):
    """A sound strip at frame 10; None where this Blender cannot make one (no Audaspace)."""
    se = scene.sequence_editor_create()
    strips = se.strips if hasattr(se, "strips") else se.sequences
    try:
        return strips.new_sound("speech", wav, 1, 10)
    except RuntimeError as exc:
        if "Audaspace" not in str(exc):
            raise
        return None


def main(zip_path, wav):
    import bpy
    r = {"blender": list(bpy.app.version)}
    pipeline, _, skeleton = _install(bpy, zip_path)
    r["panel_registered"] = hasattr(bpy.types, "S2AG_PT_main")
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    settings = scene.s2ag
    r["add_mannequin"], _ = _call(bpy.ops.s2ag.add_mannequin)
    obj = bpy.context.active_object
    strip = _add_speech(bpy, scene, wav)
    r["sound_strip"] = strip is not None
    if strip is None:
        settings.audio_source, settings.audio_file = 'FILE', wav
        scene.frame_current = 10
    else:
        settings.audio_source, settings.sound_strip = 'STRIP', strip.name
    settings.text_source, settings.text_file = 'FILE', wav[:-4] + ".txt"
    settings.engine, settings.n_samples = 'numpy', 3
    r["detect"], _ = _call(bpy.ops.s2ag.detect_bones)
    mapping = {row.slot: row.bone for row in settings.bone_map if row.bone}
    r["mapped"] = sorted(mapping) == sorted(SLOTS)

    bpy.ops.ed.undo_push(message="before S2AG")
    before = {a.name for a in bpy.data.actions}
    r["animate"], r["animate_error"] = _call(bpy.ops.s2ag.animate, 'EXEC_DEFAULT', True)
    new = sorted((a for a in bpy.data.actions if a.name not in before), key=lambda a: a.name)
    r["takes"] = [a.name for a in new]
    r["frame_range"] = list(new[0].frame_range) if new else []
    curves = _fcurve_paths(new[0], obj) if new else []
    r["keyed_bones"] = sorted({p.split('"')[1] for p, _, _ in curves})
    r["channels"] = sorted({(p.rsplit(".", 1)[1], i) for p, i, _ in curves})
    r["assigned"] = obj.animation_data.action.name

    settings.style_sample = 2
    r["assigned_after_slider"] = obj.animation_data.action.name
    settings.style_sample = 0
    job = pipeline.prepare(bpy.context)
    motion = pipeline.run(job)
    expected = _expected_world(obj, motion.trimmed()[0], skeleton)
    r["direction_error_deg"], r["direction_frames"] = _direction_error(
        bpy, scene, obj, mapping, 10, expected)

    name = obj.name
    r["undo"], r["undo_error"] = _call(bpy.ops.ed.undo)
    obj = bpy.data.objects[name]
    r["actions_after_undo"] = sorted(a.name for a in bpy.data.actions) == sorted(before)
    r["assigned_after_undo"] = (obj.animation_data.action.name
                                if obj.animation_data and obj.animation_data.action else None)
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
