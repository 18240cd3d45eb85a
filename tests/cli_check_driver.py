# SPDX-License-Identifier: GPL-3.0-or-later
"""Read the command line's outputs back in bpy (test_cli.py): the keyed .blend, the
10-joint BVH and the rig's BVH through Blender's own BVH importer.

    python -I tests/cli_check_driver.py BLEND BVH RIG_BVH

Prints one RESULT: JSON line: the rig's mapped bone directions per scene frame, the arm
speed per scene frame, the imported 10-joint skeleton's joint positions per BVH frame, and
the largest gap between the rig and its re-imported BVH.
"""

import json
import os
import sys

import numpy as np

JOINT_BONES = (("Spine", "head"), ("Neck", "head"), ("Head", "head"), ("Head", "tail"),
               ("LeftUpperArm", "head"), ("LeftForeArm", "head"), ("LeftForeArm", "tail"),
               ("RightUpperArm", "head"), ("RightForeArm", "head"), ("RightForeArm", "tail"))


def _world(obj, name, end):
    pb = obj.pose.bones[name]
    return np.array(obj.matrix_world @ (pb.head if end == "head" else pb.tail))


def _dirs(obj, names):
    out = []
    for n in names:
        d = _world(obj, n, "tail") - _world(obj, n, "head")
        out.append(d / np.linalg.norm(d))
    return np.array(out)


def _imported(bpy, before):
    new = [o for o in bpy.data.objects if o.name not in before and o.type == 'ARMATURE']
    assert len(new) == 1, [o.name for o in new]
    return new[0]


def main(blend, ten_bvh, rig_bvh):
    import bpy
    import addon_utils  # noqa: I001 (only importable once bpy is)

    bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
    addon_utils.enable("io_anim_bvh", default_set=False)
    scene = bpy.context.scene
    rig = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    # The demo mannequin's bones (the add-on is not installed in this process).
    mapping = {"spine": "chest", "neck": "neck", "head": "head",
               **{f"{part}.{side}": f"{part}.{side}" for side in "LR"
                  for part in ("clavicle", "upper_arm", "forearm")}}
    slots = list(mapping)
    first, last = scene.frame_start, scene.frame_end
    rate = scene.render.fps / scene.render.fps_base
    result = {"first": first, "last": last, "rate": rate, "slots": slots,
              "action": rig.animation_data.action.name,
              "n_actions": len(bpy.data.actions),
              "sound_strips": [os.path.normpath(bpy.path.abspath(s.sound.filepath))
                               for s in scene.sequence_editor.strips_all if s.type == 'SOUND']}

    speed, rig_dirs = [], []
    prev = None
    for f in range(first, last + 1):
        scene.frame_set(f)
        d = _dirs(rig, [mapping[s] for s in slots])
        rig_dirs.append(d.tolist())
        arms = [i for i, s in enumerate(slots) if "arm" in s]
        if prev is not None:
            cos = np.clip(np.sum(d[arms] * prev[arms], -1), -1, 1)
            speed.append(float(np.degrees(np.arccos(cos)).sum()))
        prev = d
    result["arm_speed"] = speed
    result["rig_dirs"] = rig_dirs

    before = {o.name for o in bpy.data.objects}
    bpy.ops.import_anim.bvh(filepath=ten_bvh, global_scale=0.01, frame_start=first,
                            use_fps_scale=False, update_scene_fps=False,
                            update_scene_duration=False)
    ten = _imported(bpy, before)
    n = int(max(fc.keyframe_points[-1].co[0] for fc in _fcurves(ten.animation_data.action))
            - first + 1)
    joints = []
    for i in range(n):
        scene.frame_set(first + i)
        joints.append([_world(ten, b, e).tolist() for b, e in JOINT_BONES])
    result["ten_joints"] = joints

    before = {o.name for o in bpy.data.objects}
    bpy.ops.import_anim.bvh(filepath=rig_bvh, global_scale=1.0, frame_start=first,
                            use_fps_scale=False, update_scene_fps=False,
                            update_scene_duration=False, axis_forward='Y', axis_up='Z')
    back = _imported(bpy, before)
    leaves = [b.name for b in rig.data.bones if not b.children]
    worst, checked = 0.0, 0
    for f in range(first, last + 1, 3):
        scene.frame_set(f)
        for b in rig.data.bones:
            ends = ("head", "tail") if b.name in leaves else ("head",)
            for e in ends:
                worst = max(worst, float(np.linalg.norm(_world(rig, b.name, e)
                                                        - _world(back, b.name, e))))
        checked += 1
    result["rig_bvh_max_gap"] = worst
    result["rig_bvh_frames_checked"] = checked
    result["rig_bvh_bones"] = sorted(b.name for b in back.data.bones)
    result["rig_bones"] = sorted(b.name for b in rig.data.bones)
    print("RESULT:" + json.dumps(result), flush=True)
    return 0


def _fcurves(action):
    from bpy_extras import anim_utils
    bag = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
    return bag.fcurves


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
