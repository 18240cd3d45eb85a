# SPDX-License-Identifier: GPL-3.0-or-later
"""Build rigs in bpy, retarget motions onto them, write takes, and measure. Run by
test_keyframes_bpy.py as ``python -I tests/keyframes_bpy_helper.py REPO MOTIONS.npz``.

BLENDER_USER_* point at temporary folders (no real profile is touched). The repository is
imported as the package "s2ag" the way Blender imports the extension, but only
`s2ag_blender.keyframes` is loaded, not the add-on's registration. Prints one RESULT: JSON line.
"""

import importlib
import json
import math
import sys
import time
import traceback
import types
from pathlib import Path

import bpy
import numpy as np


def load_package(repo: Path):
    root = types.ModuleType("s2ag")
    root.__path__ = [str(repo)]
    sys.modules["s2ag"] = root
    layer = types.ModuleType("s2ag.s2ag_blender")   # its __init__ (the UI) is not run
    layer.__path__ = [str(repo / "s2ag_blender")]
    sys.modules["s2ag.s2ag_blender"] = layer
    keyframes = importlib.import_module("s2ag.s2ag_blender.keyframes")
    return (keyframes, importlib.import_module("s2ag.s2ag_blender.rig"),
            importlib.import_module("s2ag.model_runtime.retarget"),
            importlib.import_module("s2ag.model_runtime.bone_map"),
            importlib.import_module("s2ag.model_runtime.errors").S2AGInputError)


# --- rigs, built with edit bones in Blender's character convention unless said otherwise ------

def make_armature(name, bones, data_rot=None, location=(0, 0, 0), rotation=(0, 0, 0),
                  scale=(1, 1, 1)):
    """bones: [(name, parent, head, tail, connected)] in character coordinates (faces -Y,
    left +X, Z up, metres); data_rot (3x3) turns them into the armature's data axes."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    rot = np.eye(3) if data_rot is None else np.asarray(data_rot)
    for bname, parent, head, tail, connected in bones:
        eb = arm.edit_bones.new(bname)
        eb.head, eb.tail = rot @ np.asarray(head, float), rot @ np.asarray(tail, float)
        if parent:
            eb.parent = arm.edit_bones[parent]
            eb.use_connect = connected
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.location, obj.rotation_euler, obj.scale = location, rotation, scale
    bpy.context.view_layer.update()
    return obj


def arm_points(side, drop_deg, shoulder=(0.18, 0.02, 1.47), upper=0.28, lower=0.26):
    sx = 1.0 if side == "L" else -1.0
    c, s = math.cos(math.radians(drop_deg)), math.sin(math.radians(drop_deg))
    sh = np.array([sx * shoulder[0], shoulder[1], shoulder[2]])
    el = sh + upper * np.array([sx * c, 0.0, -s])
    wr = el + lower * np.array([sx * c, -0.04, -s])
    return sh, el, wr, wr + 0.08 * np.array([sx * c, 0, -s])


def rigify_style():
    """Metarig naming, A-pose (arms 45 degrees down), a few extra bones."""
    b = [("spine", None, (0, 0.03, 1.0), (0, 0.02, 1.1), False),
         ("spine.001", "spine", (0, 0.02, 1.1), (0, 0.01, 1.22), True),
         ("spine.002", "spine.001", (0, 0.01, 1.22), (0, 0.0, 1.34), True),
         ("spine.003", "spine.002", (0, 0.0, 1.34), (0, 0.01, 1.5), True),
         ("spine.004", "spine.003", (0, 0.01, 1.5), (0, -0.01, 1.58), True),
         ("spine.005", "spine.004", (0, -0.01, 1.58), (0, -0.02, 1.65), True),
         ("spine.006", "spine.005", (0, -0.02, 1.65), (0, -0.02, 1.85), True),
         ("breast.L", "spine.003", (0.1, -0.05, 1.4), (0.1, -0.15, 1.4), False),
         ("breast.R", "spine.003", (-0.1, -0.05, 1.4), (-0.1, -0.15, 1.4), False),
         ("pelvis.L", "spine", (0, 0.03, 1.0), (0.15, -0.05, 1.05), False),
         ("thigh.L", "spine", (0.1, 0.0, 1.0), (0.1, -0.02, 0.55), False)]
    for side in "LR":
        sh, el, wr, tip = arm_points(side, 45)
        sx = 1 if side == "L" else -1
        b += [(f"shoulder.{side}", "spine.003", (sx * 0.02, -0.03, 1.46), sh, False),
              (f"upper_arm.{side}", f"shoulder.{side}", sh, el, False),
              (f"forearm.{side}", f"upper_arm.{side}", el, wr, True),
              (f"hand.{side}", f"forearm.{side}", wr, tip, True)]
    return make_armature("metarig", b, location=(0.5, -1.0, 0.0), rotation=(0, 0, 0.2))


MIXAMO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])   # character -> Y-up FBX data


def mixamo_style():
    """mixamorig: names, T-pose, in centimetres with Y-up data under a 90-degree X rotation and
    a 0.01 scale, the way Blender imports Mixamo's FBX files."""
    p = "mixamorig:"
    cm = 100.0
    b = [(p + "Hips", None, (0, 0, 1.0), (0, 0, 1.1), False),
         (p + "Spine", p + "Hips", (0, 0, 1.1), (0, 0.0, 1.22), True),
         (p + "Spine1", p + "Spine", (0, 0.0, 1.22), (0, 0.0, 1.34), True),
         (p + "Spine2", p + "Spine1", (0, 0.0, 1.34), (0, 0.0, 1.5), True),
         (p + "Neck", p + "Spine2", (0, 0.0, 1.5), (0, -0.01, 1.62), True),
         (p + "Head", p + "Neck", (0, -0.01, 1.62), (0, -0.01, 1.8), True),
         (p + "HeadTop_End", p + "Head", (0, -0.01, 1.8), (0, -0.01, 1.85), True),
         (p + "LeftUpLeg", p + "Hips", (0.1, 0, 1.0), (0.1, 0, 0.55), False)]
    for side, word in (("L", "Left"), ("R", "Right")):
        sh, el, wr, tip = arm_points(side, 0)
        sx = 1 if side == "L" else -1
        b += [(p + f"{word}Shoulder", p + "Spine2", (sx * 0.05, 0.0, 1.45), sh, False),
              (p + f"{word}Arm", p + f"{word}Shoulder", sh, el, True),
              (p + f"{word}ForeArm", p + f"{word}Arm", el, wr, True),
              (p + f"{word}Hand", p + f"{word}ForeArm", wr, tip, True)]
    b = [(n, par, tuple(cm * np.asarray(h)), tuple(cm * np.asarray(t)), c)
         for n, par, h, t, c in b]
    return make_armature("Armature", b, data_rot=MIXAMO_Y_UP, location=(2.0, 0, 0),
                         rotation=(math.pi / 2, 0, 0), scale=(0.01, 0.01, 0.01))


UE_FACING_PLUS_Y = np.array([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]])   # turned 180 about Z


def ue_style():
    """UE mannequin names with twist bones; data facing +Y, the object turned about Z."""
    b = [("root", None, (0, 0, 0), (0, 0.25, 0), False),
         ("pelvis", "root", (0, 0, 1.0), (0, 0, 1.08), False),
         ("spine_01", "pelvis", (0, 0, 1.08), (0, 0.01, 1.2), False),
         ("spine_02", "spine_01", (0, 0.01, 1.2), (0, 0.01, 1.33), True),
         ("spine_03", "spine_02", (0, 0.01, 1.33), (0, 0.0, 1.48), True),
         ("neck_01", "spine_03", (0, 0.0, 1.5), (0, -0.02, 1.6), False),
         ("head", "neck_01", (0, -0.02, 1.6), (0, -0.02, 1.8), True),
         ("thigh_l", "pelvis", (0.1, 0, 1.0), (0.1, 0, 0.55), False),
         ("ik_hand_root", "root", (0, 0, 0), (0, 0.1, 0), False)]
    for side in "lr":
        sh, el, wr, tip = arm_points(side.upper(), 10)
        sx = 1 if side == "l" else -1
        b += [(f"clavicle_{side}", "spine_03", (sx * 0.03, -0.02, 1.45), sh, False),
              (f"upperarm_{side}", f"clavicle_{side}", sh, el, True),
              (f"upperarm_twist_01_{side}", f"upperarm_{side}", (sh + el) / 2, el, False),
              (f"lowerarm_{side}", f"upperarm_{side}", el, wr, True),
              (f"lowerarm_twist_01_{side}", f"lowerarm_{side}", (el + wr) / 2, wr, False),
              (f"hand_{side}", f"lowerarm_{side}", wr, tip, True)]
    return make_armature("SK_Mannequin", b, data_rot=UE_FACING_PLUS_Y, location=(-2, 1, 0),
                         rotation=(0, 0, math.radians(30)))


def mixamo_fbx():
    """The Mixamo-style rig as Blender's FBX importer leaves a file whose joints' axes are not
    Blender's: written by the FBX add-on with each joint's X axis along its bone, read back
    with the importer's defaults, so every bone's Y axis (head -> tail) is off its limb. The
    object then carries Mixamo's 90-degree X rotation and 0.01 scale over Y-up centimetres."""
    import addon_utils
    addon_utils.enable("io_scene_fbx", default_set=True)
    obj = mixamo_style()
    obj.location, obj.rotation_euler, obj.scale = (0, 0, 0), (0, 0, 0), (1, 1, 1)
    path = str(Path(bpy.app.tempdir) / "mixamo_joint_x.fbx")
    bpy.ops.export_scene.fbx(filepath=path, object_types={"ARMATURE"}, axis_up="Z",
                             axis_forward="-Y", apply_scale_options="FBX_SCALE_NONE",
                             add_leaf_bones=False, bake_anim=False, primary_bone_axis="X",
                             secondary_bone_axis="Y")
    bpy.data.objects.remove(obj)
    bpy.ops.import_scene.fbx(filepath=path)
    obj = next(o for o in bpy.context.selected_objects if o.type == "ARMATURE")
    obj.location, obj.rotation_euler, obj.scale = (2.0, 0, 0), (math.pi / 2, 0, 0), (0.01,) * 3
    bpy.context.view_layer.update()
    return obj


# what the mesh follows on mixamo_fbx: each bone's limb, from its head to this bone's head
MIXAMO_LIMB_END = {"mixamorig:" + b: "mixamorig:" + e for b, e in (
    ("Spine2", "Neck"), ("Neck", "Head"), ("Head", "HeadTop_End"),
    ("LeftShoulder", "LeftArm"), ("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
    ("RightShoulder", "RightArm"), ("RightArm", "RightForeArm"),
    ("RightForeArm", "RightHand"))}


def ue_parented():
    """The UE-style rig parented to an empty that is turned, tilted and scaled by 1.5."""
    obj = ue_style()
    empty = bpy.data.objects.new("RigRoot", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.location, empty.rotation_euler, empty.scale = (1, 2, 0.5), (0.3, 0, 0.8), (1.5,) * 3
    obj.parent = empty
    bpy.context.view_layer.update()
    return obj


def rigify_mirrored():
    """The metarig-style rig mirrored by a negative X scale."""
    obj = rigify_style()
    obj.scale = (-1, 1, 1)
    bpy.context.view_layer.update()
    return obj


def mixamo_stretched():
    """The Mixamo-style rig under a non-uniform object scale."""
    obj = mixamo_style()
    obj.scale = (0.01, 0.013, 0.008)
    bpy.context.view_layer.update()
    return obj


def rigify_generated():
    """A real Rigify rig: the basic human metarig generated by the bundled Rigify add-on."""
    import addon_utils
    addon_utils.enable("rigify", default_set=True)   # into the temporary profile
    bpy.ops.object.armature_basic_human_metarig_add()
    metarig = bpy.context.active_object
    bpy.ops.pose.rigify_generate()
    rig = bpy.context.active_object
    bpy.data.objects.remove(metarig)
    return rig


HIPS = {"rigify": "spine", "mixamo": "mixamorig:Hips", "ue": "pelvis",
        "rigify_generated": "torso"}
# the rigs built from another one: same bones, other object transforms or bone axes
DERIVED = {"mixamo_fbx": "mixamo", "ue_parented": "ue", "rigify_mirrored": "rigify",
           "mixamo_stretched": "mixamo"}
ONE_RATE = {"rigify_generated", *DERIVED}   # one scene rate is enough for these
# What deforms the mesh on the generated rig: DEF bones follow the keyed FK controls through
# ORG/MCH constraints. (DEF-spine.004 is only the lower half of the neck the control spans.)
DEFORM = {"rigify_generated": {
    "spine": "DEF-spine.003", "head": "DEF-spine.006", "clavicle.L": "DEF-shoulder.L",
    "upper_arm.L": "DEF-upper_arm.L", "forearm.L": "DEF-forearm.L",
    "clavicle.R": "DEF-shoulder.R", "upper_arm.R": "DEF-upper_arm.R",
    "forearm.R": "DEF-forearm.R"}}

EXPECTED = {
    "rigify_generated": {"spine": "spine_fk.003", "neck": "neck", "head": "head",
                         "clavicle.L": "shoulder.L", "upper_arm.L": "upper_arm_fk.L",
                         "forearm.L": "forearm_fk.L", "clavicle.R": "shoulder.R",
                         "upper_arm.R": "upper_arm_fk.R", "forearm.R": "forearm_fk.R"},
    "rigify": {"spine": "spine.003", "neck": "spine.004", "head": "spine.006",
               "clavicle.L": "shoulder.L", "upper_arm.L": "upper_arm.L",
               "forearm.L": "forearm.L", "clavicle.R": "shoulder.R",
               "upper_arm.R": "upper_arm.R", "forearm.R": "forearm.R"},
    "mixamo": {s: "mixamorig:" + n for s, n in (
        ("spine", "Spine2"), ("neck", "Neck"), ("head", "Head"), ("clavicle.L", "LeftShoulder"),
        ("upper_arm.L", "LeftArm"), ("forearm.L", "LeftForeArm"),
        ("clavicle.R", "RightShoulder"), ("upper_arm.R", "RightArm"),
        ("forearm.R", "RightForeArm"))},
    "ue": {"spine": "spine_03", "neck": "neck_01", "head": "head", "clavicle.L": "clavicle_l",
           "upper_arm.L": "upperarm_l", "forearm.L": "lowerarm_l", "clavicle.R": "clavicle_r",
           "upper_arm.R": "upperarm_r", "forearm.R": "lowerarm_r"},
}
# Where each rig's character faces in its armature data; the world facing follows from the
# object's world matrix (parents, rotation, scale and mirroring included).
DATA_FACING = {"rigify": (0, -1.0, 0), "mixamo": (0, 0, 1.0), "ue": (0, 1.0, 0),
               "rigify_generated": (0, -1.0, 0)}
RATES = {"24": (24, 1.0), "23.976": (24, 1.001), "60": (60, 1.0)}


def pre_existing_action(obj, hips, arm, with_strip):
    """A user's action on the rig: keys on the hips' location and on an arm's rotation (so the
    probe runs on an animated bone), and maybe an NLA strip."""
    pb = obj.pose.bones[hips]
    for f, z in ((1, 0.0), (20, 0.1)):
        pb.location = (0, 0, z)
        pb.keyframe_insert("location", frame=f)
    pb.location = (0, 0, 0)
    pb = obj.pose.bones[arm]
    for f, angle in ((1, 0.0), (30, 0.5)):
        pb.rotation_quaternion = (math.cos(angle / 2), math.sin(angle / 2), 0, 0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    old = obj.animation_data.action
    old.name = "UserAction"   # "UserAction.001" on the second rig: compared by reference
    if with_strip:
        track = obj.animation_data.nla_tracks.new()
        track.name = "UserTrack"
        track.strips.new("UserStrip", 100, old)
    return old


def snapshot(obj, action):
    """Everything about the user's action and NLA that must stay as it was."""
    from bpy_extras import anim_utils
    bag = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
    curves = sorted((fc.data_path, fc.array_index, [tuple(k.co) for k in fc.keyframe_points])
                    for fc in bag.fcurves)
    tracks = [(t.name, [(s.name, s.frame_start, s.frame_end, s.action.name)
                        for s in t.strips]) for t in obj.animation_data.nla_tracks]
    return {"name": action.name, "curves": curves, "tracks": tracks}


def take_channels(action):
    from bpy_extras import anim_utils
    bag = anim_utils.action_get_channelbag_for_slot(action, action.slots[0])
    return [(fc.data_path, fc.array_index, fc.group.name if fc.group else "",
             len(fc.keyframe_points), fc.keyframe_points[0].interpolation)
            for fc in bag.fcurves]


def world_facing(obj, label):
    f = np.array(obj.matrix_world)[:3, :3] @ np.array(DATA_FACING[DERIVED.get(label, label)])
    return f / np.linalg.norm(f)


def measure(obj, mapping, expected_world, frame_start, n_frames, limb_end=None):
    """Max angle (degrees) between each mapped bone's evaluated world direction and its
    target: its Y axis, or for bones in `limb_end` the line from its head to that bone's."""
    scene = bpy.context.scene
    limb_end = limb_end or {}
    slots = [k for k, s in enumerate(retarget.SLOTS) if mapping.get(s)]
    bones = [obj.pose.bones[mapping[retarget.SLOTS[k]]] for k in slots]

    def direction(pb):
        if pb.name in limb_end:
            return np.array(obj.pose.bones[limb_end[pb.name]].head) - np.array(pb.head)
        return np.array(pb.matrix)[:3, 1]

    got = np.empty((n_frames, len(bones), 3))
    for k in range(n_frames):
        scene.frame_set(int(frame_start) + k)
        m3 = np.array(obj.matrix_world)[:3, :3]
        got[k] = [m3 @ direction(pb) for pb in bones]
    want = expected_world[:n_frames, slots]
    # atan2 of |cross| and dot: acos loses all precision near 0 degrees
    err = np.arctan2(np.linalg.norm(np.cross(got, want), axis=-1), np.sum(got * want, -1))
    return float(np.degrees(err.max()))


def retarget_object(obj, mapping, ted, frame, scene_rate=None, model_fps=15):
    """The add-on's solve: the rig as Blender evaluates it, turns composed on its pose."""
    probed, current = rig.probe(obj, mapping)
    turns = retarget.retarget_ted(probed, mapping, ted, None, frame, model_fps, scene_rate)
    return retarget.compose_on_current(current, turns)


def slerped(bone_quats, src_fps, rate) -> dict:
    """Per bone (F, 4) quaternions at src_fps -> (N, 4) at the scene rate, slerped and
    sign-continuous (the keyframe test's comparison; the add-on solves at the scene rate)."""
    out = {}
    for bone, q in bone_quats.items():
        q = retarget.qnormalize(np.asarray(q, np.float64))
        i0, i1, a = retarget.resample_positions(len(q), src_fps, rate)
        out[bone] = retarget.make_continuous(retarget.slerp(q[i0], q[i1], a), q[0])
    return out


def current_pose_quats(obj) -> dict:
    """Each pose bone's current rotation as a quaternion, whatever its rotation mode."""
    return {pb.name: np.array(pb.matrix_basis.to_quaternion(), np.float64)
            for pb in obj.pose.bones}


def run_rig(label, obj, motions, result):
    names = [b.name for b in obj.data.bones]
    parents = {b.name: (b.parent.name if b.parent else None) for b in obj.data.bones}
    mapping = bone_map.detect(names, parents)
    base = DERIVED.get(label, label)
    result[f"{label}_mapping_ok"] = mapping == EXPECTED[base]
    user_action = pre_existing_action(obj, HIPS[base], mapping["upper_arm.L"],
                                      with_strip=label == "rigify")
    before = snapshot(obj, user_action)
    rest = rig.rest(obj, mapping)
    frame = retarget.character_frame(rest, mapping)
    result[f"{label}_facing_error_deg"] = math.degrees(math.acos(np.clip(
        np.dot(frame @ np.array([0, -1.0, 0]), world_facing(obj, label)), -1, 1)))
    constants = keyframes.rigify_fk_switches(obj, mapping.values())
    result[f"{label}_fk_switches"] = sorted(constants)
    checks = [("mapped", mapping)] + ([("deform", DEFORM[label])] if label in DEFORM else [])
    t0 = time.perf_counter()
    errors, ranges, names_seen = {}, {}, []
    frame_start = 11
    scene = bpy.context.scene
    for motion_name, ted in motions.items():
        targets = retarget.ted_to_world(ted, frame)
        for rate_name, (num, den) in RATES.items():
            if label in ONE_RATE and rate_name != "24":
                continue   # one rate is enough here (6 ms a frame_set on the generated rig)
            scene.render.fps, scene.render.fps_base = num, den
            rate = num / den
            n = retarget.scene_frame_count(len(ted), 15, rate)
            want = retarget.resample_directions(targets, 15, rate)
            scene.frame_set(frame_start)   # the current pose at the start frame
            # "scene": directions slerped to the scene rate and solved there (the add-on's
            # path); "quat15": solved at 15 fps, the quaternions slerped to the scene rate.
            paths = {"scene": retarget_object(obj, mapping, ted, frame, rate),
                     "quat15": slerped(retarget_object(obj, mapping, ted, frame), 15, rate)}
            if rate_name == "24" and label != "rigify_generated":
                # The bpy-free rest-pose model alone (no probe): exact on constraint-free rigs.
                base = current_pose_quats(obj)
                paths["plain"] = retarget.retarget_ted(rest, mapping, ted, base, frame, 15,
                                                       scene_rate=rate)
            for path, quats in paths.items():
                take = keyframes.write_take(obj, f"{label} take", quats, frame_start, num, den,
                                            constants=constants)
                keyframes.assign_take(obj, take)
                for check, slots in checks:
                    key = f"{motion_name}@{rate_name}/{path}" + ("" if check == "mapped"
                                                                 else "/deform")
                    errors[key] = measure(obj, slots, want, frame_start, n,
                                          MIXAMO_LIMB_END if label == "mixamo_fbx" else None)
                ranges[key] = [list(take.frame_range), [frame_start, frame_start + n - 1],
                               len(ted)]
                names_seen.append(take.name)
                channels = take_channels(take)
    result[f"{label}_errors_deg"] = errors
    result[f"{label}_rates"] = ["24"] if label in ONE_RATE else list(RATES)
    result[f"{label}_seconds"] = time.perf_counter() - t0
    result[f"{label}_ranges"] = ranges
    result[f"{label}_take_names"] = names_seen
    rotations = [c for c in channels if c[0].endswith(".rotation_quaternion")]
    result[f"{label}_channels"] = sorted(set((p.split('"')[1], p.rsplit(".", 1)[1], i, g, interp)
                                             for p, i, g, _, interp in rotations))
    result[f"{label}_other_channels"] = sorted(c[0] for c in channels if c not in rotations)
    result[f"{label}_rotation_modes"] = sorted({obj.pose.bones[b].rotation_mode
                                                for b in mapping.values() if b})
    after = snapshot(obj, user_action)
    result[f"{label}_user_action_untouched"] = after == before
    result[f"{label}_user_action_users"] = [user_action.users, user_action.use_fake_user]
    return mapping, quats


def nla_and_modes(obj, mapping, quats, result):
    """NLA push on a rig with a user strip; Euler bones switched (or not) as documented."""
    before = [(t.name, [(s.name, s.frame_start) for s in t.strips])
              for t in obj.animation_data.nla_tracks]
    pb = obj.pose.bones[mapping["forearm.L"]]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.3, 0.2, 0.1)
    pose_before = np.array(pb.matrix_basis)
    # the keyed bones that quaternion keys would not move (write_take switches them)
    result["not_quaternion_listed"] = keyframes.bones_not_in_quaternion_mode(obj, quats)
    result["mode_after_refusal"] = pb.rotation_mode
    take = keyframes.write_take(obj, "nla take", quats, 5, 24, 1.0, nla=True)
    result["mode_changed_listed"] = list(take[keyframes.ROTATION_MODE_CHANGED])
    result["mode_after_switch"] = pb.rotation_mode
    result["pose_kept_on_switch"] = bool(np.allclose(np.array(pb.matrix_basis), pose_before,
                                                     atol=1e-6))
    tracks = [(t.name, [(s.name, s.frame_start) for s in t.strips])
              for t in obj.animation_data.nla_tracks]
    result["nla_old_tracks_untouched"] = tracks[:len(before)] == before
    result["nla_new_track"] = tracks[len(before):]


def bad_input(obj, quats, result, tmp):
    errors = {}

    def expect_error(key, fn):
        try:
            fn()
            errors[key] = None
        except S2AGInputError as ex:
            errors[key] = str(ex)

    mesh = bpy.data.objects.new("NotARig", bpy.data.meshes.new("m"))
    n_actions = len(bpy.data.actions)
    expect_error("mesh", lambda: keyframes.write_take(mesh, "x", quats, 1, 24))
    expect_error("missing_bone", lambda: keyframes.write_take(
        obj, "x", {"no_such_bone": next(iter(quats.values()))}, 1, 24))
    expect_error("nan", lambda: keyframes.write_take(
        obj, "x", {b: np.full_like(q, np.nan) for b, q in quats.items()}, 1, 24))
    expect_error("fps", lambda: keyframes.write_take(obj, "x", quats, 1, 0))
    result["no_partial_actions"] = len(bpy.data.actions) == n_actions
    # A rig linked from another file.
    path = str(Path(tmp) / "lib.blend")
    bpy.data.libraries.write(path, {obj})
    with bpy.data.libraries.load(path, link=True) as (src, dst):
        dst.objects = [obj.name]
    linked = dst.objects[0]
    expect_error("linked", lambda: keyframes.write_take(linked, "x", quats, 1, 24))
    result["errors"] = errors


def main(repo, motions_path, tmp):
    global keyframes, rig, retarget, bone_map, S2AGInputError
    keyframes, rig, retarget, bone_map, S2AGInputError = load_package(Path(repo))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    data = np.load(motions_path)
    motions = {k: data[k] for k in data.files}
    result = {"blender": list(bpy.app.version)}
    builders = {"rigify": rigify_style, "mixamo": mixamo_style, "ue": ue_style,
                "rigify_generated": rigify_generated, "mixamo_fbx": mixamo_fbx,
                "ue_parented": ue_parented, "rigify_mirrored": rigify_mirrored,
                "mixamo_stretched": mixamo_stretched}
    for label, build in builders.items():
        obj = build()
        mapping, quats = run_rig(label, obj, motions, result)
        if label == "rigify":
            nla_and_modes(obj, mapping, quats, result)
            bad_input(obj, quats, result, tmp)
        bpy.data.objects.remove(obj)   # frame_set evaluates every object: keep one rig
    print("RESULT:" + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(*sys.argv[1:4]))
    except Exception:
        traceback.print_exc()
        sys.exit(1)
