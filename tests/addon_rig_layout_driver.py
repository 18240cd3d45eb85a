# SPDX-License-Identifier: GPL-3.0-or-later
"""One rig, many layouts: the installed add-on animates each with the same speech. Run by
test_addon_rig_layouts.py.

    python -I tests/addon_rig_layout_driver.py ZIP WEIGHTS SPEECH_WAV WORKDIR CASES_JSON

Adds the mannequin (Z up, metres, facing -Y, A-pose) and animates it; then, for each case,
a copy whose armature data is changed rigidly by Armature.transform (a turn by +-90 or 180
degrees about an axis, a uniform scale, maybe a mirror) after its bones were maybe rolled and
its arms raised into a T-pose, under an object transform that puts it back where it was;
then the mannequin in Mixamo's layout through Blender's FBX exporter (Y up, centimetres) and
importer (its defaults, and with Automatic Bone Orientation). Each is animated
through the operator and its bones' world directions after Blend In are compared with the
mannequin's. Prints one RESULT: JSON line.
"""

import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))   # -I leaves it out
from addon_driver import _bone_dirs, _call, _install, _max_angle_deg  # noqa: E402

BLEND_IN_S = 0.5
SLOTS = ("spine", "neck", "head", "clavicle.L", "upper_arm.L", "forearm.L",
         "clavicle.R", "upper_arm.R", "forearm.R")
# Mixamo's FBX layout: Y up, centimetres; the importer turns and scales the object back.
MIXAMO_LAYOUT = {"axis": "X", "angle": -90.0, "scale": 100.0, "mirror": False}
MIXAMO_EXPORT = {"axis_up": "Y", "axis_forward": "Z", "apply_unit_scale": True,
                 "apply_scale_options": "FBX_SCALE_NONE", "global_scale": 1.0,
                 "add_leaf_bones": False, "bake_anim": False, "object_types": {"ARMATURE"}}


def animate_and_measure(bpy, obj, start):
    """Animate obj through the operator; (world directions (frames, slots, 3), error)."""
    scene, settings = bpy.context.scene, bpy.context.scene.s2ag
    settings.target = obj
    settings.bone_map.clear()           # detect on this rig
    bpy.context.view_layer.objects.active = obj
    result, error = _call(bpy.ops.s2ag.animate, 'EXEC_DEFAULT')
    if result != ["FINISHED"]:
        return None, error
    mapping = {row.slot: row.bone for row in settings.bone_map if row.bone}
    if sorted(mapping) != sorted(SLOTS):
        return None, f"mapping {mapping}"
    first, last = (int(f) for f in obj.animation_data.action.frame_range)
    fps = scene.render.fps / scene.render.fps_base
    frames = range(first + math.ceil(BLEND_IN_S * fps), last + 1, 5)
    dirs = []
    for f in frames:
        scene.frame_set(f)
        dirs.append(_bone_dirs(obj, [mapping[s] for s in SLOTS]))
    scene.frame_set(start)
    return np.array(dirs), None


def copy_rig(bpy, obj):
    new = obj.copy()
    new.data = obj.data.copy()
    new.animation_data_clear()
    bpy.context.scene.collection.objects.link(new)
    bpy.context.view_layer.update()     # evaluated, as a rig in a user's scene is
    return new


def edit_bones(bpy, obj, case):
    """Bone rolls and a T-pose, edited as in Edit Mode (armature data, character axes)."""
    if not case["roll"] and not case["t_pose"]:
        return
    from mathutils import Matrix, Vector
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    bones = obj.data.edit_bones
    if case["t_pose"]:   # the A-pose arms (45 degrees down) raised about the forward axis
        for side, sign in (("L", -1.0), ("R", 1.0)):
            chain = [bones[f"{b}.{side}"] for b in ("upper_arm", "forearm", "hand")]
            pivot = chain[0].head.copy()
            turn = Matrix.Rotation(sign * math.pi / 4, 3, "Y")
            ends = [(pivot + turn @ (b.head - pivot), pivot + turn @ (b.tail - pivot))
                    for b in chain]
            for b, (head, tail) in zip(chain, ends):
                b.head, b.tail = Vector(head), Vector(tail)
    if case["roll"]:
        rng = np.random.default_rng(case["seed"])
        for b in bones:
            b.roll = float(rng.uniform(-math.pi, math.pi))
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()


def data_change(case):
    """The rigid change of the armature data, a 4x4 mathutils Matrix."""
    from mathutils import Matrix
    m = Matrix.Scale(case["scale"], 4) @ Matrix.Rotation(math.radians(case["angle"]), 4,
                                                         case["axis"])
    return m @ Matrix.Scale(-1.0, 4, (1.0, 0.0, 0.0)) if case["mirror"] else m


def layouts(bpy, original, reference, cases, start):
    out = []
    for case in cases:
        obj = copy_rig(bpy, original)
        edit_bones(bpy, obj, case)
        m = data_change(case)
        obj.data.transform(m)               # as the reproduction does
        obj.matrix_world = original.matrix_world @ m.inverted()
        bpy.context.view_layer.update()
        dirs, error = animate_and_measure(bpy, obj, start)
        out.append({"case": case, "error": error,
                    "deg": None if dirs is None else _max_angle_deg(dirs, reference),
                    "world": [list(row) for row in obj.matrix_world]})
        bpy.data.objects.remove(obj)
    return out


def fbx_round_trip(bpy, original, reference, work, start):
    """The mannequin in Mixamo's layout written by the FBX exporter (Y up, so the file's root
    carries no turn) and read back by the importer, which leaves that layout again."""
    import addon_utils
    addon_utils.enable("io_scene_fbx", default_set=True)
    path = os.path.join(work, "mannequin_mixamo_layout.fbx")
    source = copy_rig(bpy, original)
    m = data_change(MIXAMO_LAYOUT)
    source.data.transform(m)
    source.data.update_tag()   # the exporter writes the evaluated pose, stale until tagged
    source.matrix_world = original.matrix_world @ m.inverted()
    bpy.context.view_layer.update()
    bpy.ops.object.select_all(action="DESELECT")
    source.select_set(True)
    bpy.ops.export_scene.fbx(filepath=path, use_selection=True, **MIXAMO_EXPORT)
    bpy.data.objects.remove(source)
    out = {}
    for label, options in (("defaults", {}),
                           ("automatic_bone_orientation", {"automatic_bone_orientation": True})):
        before = set(bpy.data.objects)
        bpy.ops.import_scene.fbx(filepath=path, **options)
        new = [o for o in bpy.data.objects if o not in before]
        obj = next(o for o in new if o.type == "ARMATURE")
        dirs, error = animate_and_measure(bpy, obj, start)
        out[label] = {"error": error,
                      "deg": None if dirs is None else _max_angle_deg(dirs, reference),
                      "rotation": [round(math.degrees(a), 3) for a in obj.rotation_euler],
                      "scale": list(obj.scale),
                      "data_up": list(obj.data.bones["head"].matrix_local.col[1][:3])}
        for o in new:
            bpy.data.objects.remove(o)
    return out


def main(zip_path, weights, wav, work, cases_path):
    import bpy
    t0 = time.perf_counter()
    _install(bpy, zip_path)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    settings = scene.s2ag
    start = 10
    se = scene.sequence_editor_create()
    se.strips.new_sound("speech", wav, 1, start)
    settings.audio_source, settings.sound_strip = 'STRIP', "speech"
    settings.text_source, settings.text_file = 'FILE', wav.replace(".wav", ".txt")
    settings.weights_path, settings.engine, settings.n_samples = weights, 'numpy', 1
    _call(bpy.ops.s2ag.add_mannequin)
    original = bpy.context.active_object
    reference, error = animate_and_measure(bpy, original, start)
    r = {"reference_error": error, "reference_frames": len(reference)}
    original.animation_data_clear()
    with open(cases_path) as f:
        cases = json.load(f)
    r["layouts"] = layouts(bpy, original, reference, cases, start)
    r["fbx"] = fbx_round_trip(bpy, original, reference, work, start)
    r["seconds"] = time.perf_counter() - t0
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:6]))
