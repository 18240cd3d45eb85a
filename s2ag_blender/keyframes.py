# SPDX-License-Identifier: GPL-3.0-or-later
"""Takes as Blender Actions: quaternion keys written with bulk F-Curve calls.

Per batch of K style samples, with keys solved by `model_runtime.take_keys` on the rig as
`rig.probe` reads it:

    switches = rigify_fk_switches(obj, mapping.values())    # {} on non-Rigify rigs
    for k in range(K):
        take = write_take(obj, name_k, keys_k, start, fps, fps_base, constants=switches)
    assign_take(obj, chosen_take)                            # or nla=True / push_to_nla

- A take is always a new Action (its name may gain .001); existing actions and their keys are
  never touched. Takes get a fake user so that the K style samples not assigned to the rig
  survive saving; delete the ones you do not want.
- Time: key k sits at frame_start + k. The keys are solved at the scene's rate
  (`take_keys.solve_takes`) and written as they are.
- Rotation mode is not animated data: quaternion keys do nothing on a bone left in an Euler or
  axis-angle mode. `write_take` switches the keyed bones to 'QUATERNION'; Blender converts the
  current value, so the pose does not jump. The bones it switched are listed in the take's
  custom property "s2ag_rotation_mode_changed". An Action created on an Euler bone by the user
  keeps its keys, but plays only while that bone is back in its Euler mode.
- Version branches, by `bpy.app.version`: 5.0+ slots and channelbags; 4.4/4.5 a slot plus the
  legacy `Action.fcurves` collection, which writes into the first slot (ours; Blender's
  `fcurve_ensure_for_datablock` needs the action already assigned to the object, which would
  change the rig before the take is complete); 4.2/4.3 `Action.fcurves.new(action_group=)`.
"""

from __future__ import annotations

import re

import bpy
import numpy as np

from ..model_runtime import retarget
from ..model_runtime.errors import S2AGInputError
from .rig import check_armature

ROTATION_MODE_CHANGED = "s2ag_rotation_mode_changed"


def _enum_value(struct, prop: str, identifier: str) -> int:
    return struct.bl_rna.properties[prop].enum_items[identifier].value


def quaternion_path(bone: str) -> str:
    return f'pose.bones["{bpy.utils.escape_identifier(bone)}"].rotation_quaternion'


def bones_not_in_quaternion_mode(obj, bone_names) -> list[str]:
    return [n for n in bone_names if obj.pose.bones[n].rotation_mode != "QUATERNION"]


def _check_scene_rate(fps_num, fps_base) -> None:
    if not (fps_num and fps_base and fps_num > 0 and fps_base > 0):
        raise S2AGInputError(f"the scene frame rate {fps_num}/{fps_base} is not positive: set "
                             "Output Properties > Frame Rate")


def _validated(obj, bone_quats) -> dict[str, np.ndarray]:
    """(F, 4) takes per bone -> unit, sign-continuous (F, 4) float32, checked against the rig."""
    if not bone_quats:
        raise S2AGInputError("there is nothing to key: no bone has a rotation in the take")
    missing = [b for b in bone_quats if b not in obj.pose.bones]
    if missing:
        raise S2AGInputError(f"the rig '{obj.name}' has no bone(s) {missing}: detect the bones "
                             "again or fix the mapping")
    lengths = set()
    out = {}
    for bone, q in bone_quats.items():
        q = np.asarray(q, np.float64)
        if q.ndim != 2 or q.shape[1] != 4 or len(q) == 0 or not np.isfinite(q).all():
            raise S2AGInputError(f"bone '{bone}': the take must be (frames, 4) finite "
                                 f"quaternions; got shape {q.shape}")
        lengths.add(len(q))
        q = retarget.qnormalize(q)
        out[bone] = retarget.make_continuous(q, q[0])
    if len(lengths) != 1:
        raise S2AGInputError(f"the bones' takes have different lengths {sorted(lengths)}")
    return {b: q.astype(np.float32) for b, q in out.items()}


def _fcurve_maker(action, obj):
    """fn(data_path, index, group) -> a new F-Curve of `action` for `obj`, per Blender version."""
    if bpy.app.version >= (5, 0, 0):
        from bpy_extras import anim_utils
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        bag = anim_utils.action_ensure_channelbag_for_slot(action, slot)
        return lambda path, i, group: bag.fcurves.new(path, index=i, group_name=group)
    if bpy.app.version >= (4, 4, 0):
        action.slots.new(id_type="OBJECT", name=obj.name)
        return lambda path, i, group: action.fcurves.new(path, index=i, action_group=group)
    action.id_root = "OBJECT"
    return lambda path, i, group: action.fcurves.new(path, index=i, action_group=group)


def _key_settings() -> tuple[int | None, int | None]:
    """Enum values for foreach_set: BEZIER interpolation and AUTO_CLAMPED handles, each None
    when it is already what new keys get (the user preferences): that saves bulk writes."""
    edit = bpy.context.preferences.edit
    interpolation = None
    if edit.keyframe_new_interpolation_type != "BEZIER":
        interpolation = _enum_value(bpy.types.Keyframe, "interpolation", "BEZIER")
    handles = None
    if edit.keyframe_new_handle_type != "AUTO_CLAMPED":
        handles = _enum_value(bpy.types.Keyframe, "handle_left_type", "AUTO_CLAMPED")
    return interpolation, handles


def _write_keys(fcurve, frames: np.ndarray, values: np.ndarray, settings) -> None:
    n = len(frames)
    points = fcurve.keyframe_points
    points.add(n)
    co = np.empty(2 * n, np.float32)
    co[0::2], co[1::2] = frames, values
    points.foreach_set("co", co)
    interpolation, handles = settings
    if interpolation is not None:
        points.foreach_set("interpolation", np.full(n, interpolation, np.int32))
    if handles is not None:
        types = np.full(n, handles, np.int32)
        points.foreach_set("handle_left_type", types)
        points.foreach_set("handle_right_type", types)
    fcurve.update()   # sorts and computes the auto handles


def write_take(obj, action_name: str, bone_quats, frame_start: float, scene_fps_num: float,
               scene_fps_base: float = 1.0, nla: bool = False, constants=None):
    """A new Action keying bone_quats (bone -> (F, 4) at the scene rate) from frame_start on.

    constants: data path -> value keyed once at frame_start (e.g. `rigify_fk_switches`).
    nla: also push the take onto a new NLA track (`push_to_nla`). The take is not assigned to
    the rig; `assign_take` does that. Returns the Action (its name may have gained .001).
    """
    check_armature(obj)
    _check_scene_rate(scene_fps_num, scene_fps_base)
    keys = _validated(obj, bone_quats)
    n = len(next(iter(keys.values())))
    frames = float(frame_start) + np.arange(n, dtype=np.float64)
    settings = _key_settings()
    action = bpy.data.actions.new(str(action_name))
    try:
        new_fcurve = _fcurve_maker(action, obj)
        for bone, q in keys.items():
            for i in range(4):
                _write_keys(new_fcurve(quaternion_path(bone), i, bone), frames, q[:, i],
                            settings)
        for path, value in (constants or {}).items():
            _write_keys(new_fcurve(path, 0, ""), frames[:1], np.array([value], np.float32),
                        settings)
    except Exception:
        bpy.data.actions.remove(action)   # never leave half a take behind
        raise
    action.use_fake_user = True
    changed = bones_not_in_quaternion_mode(obj, keys)
    for name in changed:   # the RNA setter converts the value: the pose does not jump
        obj.pose.bones[name].rotation_mode = "QUATERNION"
    action[ROTATION_MODE_CHANGED] = changed
    if nla:
        push_to_nla(obj, action, frame_start)
    return action


def _animation_data(obj):
    check_armature(obj)
    ad = obj.animation_data or obj.animation_data_create()
    if ad.use_tweak_mode:
        raise S2AGInputError(f"the rig '{obj.name}' is in NLA tweak mode: leave tweak mode "
                             "(Tab in the NLA editor) and try again")
    return ad


def assign_take(obj, action):
    """Make `action` the rig's active action (and slot). Returns the action it replaces.

    The replaced action gets a fake user if nothing else used it, so it is not lost on save.
    """
    ad = _animation_data(obj)
    previous = ad.action
    if previous is not None and previous != action and not previous.use_fake_user \
            and previous.users <= 1:
        previous.use_fake_user = True
    ad.action = action
    if hasattr(ad, "action_slot") and len(action.slots):
        ad.action_slot = action.slots[0]
    return previous


def push_to_nla(obj, action, frame_start: float | None = None):
    """Put the take on a new NLA track, above the others; existing tracks are not touched."""
    ad = _animation_data(obj)
    track = ad.nla_tracks.new()
    track.name = action.name
    start = action.frame_range[0] if frame_start is None else frame_start
    strip = track.strips.new(action.name, int(round(start)), action)
    if hasattr(strip, "action_slot") and len(action.slots):
        strip.action_slot = action.slots[0]
    return strip


def rigify_fk_switches(obj, bone_names) -> dict[str, float]:
    """Rigify's IK/FK switches to set to FK (1.0) so that keys on *_fk controls take effect.

    A generated Rigify limb holds its switch as the custom property "IK_FK" on
    "<limb>_parent.<side>" and defaults to IK (0.0). Pass the result as write_take(constants=).
    """
    out = {}
    for name in bone_names:
        m = re.fullmatch(r"(.+)_fk(\..+)?", name or "")
        if not m:
            continue
        holder = obj.pose.bones.get(f"{m.group(1)}_parent{m.group(2) or ''}")
        if holder is not None and "IK_FK" in holder.keys():
            out[f'pose.bones["{bpy.utils.escape_identifier(holder.name)}"]["IK_FK"]'] = 1.0
    return out
