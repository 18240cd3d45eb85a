# SPDX-License-Identifier: GPL-3.0-or-later
"""What the bpy-free runtime needs to know about an armature, read on the main thread: the
one check that it can be animated, its bones and mapping, its rest pose (`rest`) and the
pose Blender evaluates (`probe`)."""

from __future__ import annotations

import bpy
import numpy as np

from ..model_runtime import bone_map, retarget
from ..model_runtime.errors import S2AGInputError


def target_armature(context, settings):
    """The rig to animate: the panel's target, else the active object."""
    obj = settings.target or context.active_object
    check_armature(obj)
    return obj


def check_armature(obj) -> None:
    """Raise S2AGInputError unless obj is an armature object that can take keys here."""
    if obj is None:
        raise S2AGInputError("no armature is chosen: select the rig (or pick it as the target "
                             "in the S2AG panel); Add S2AG Mannequin makes one to try")
    if obj.type != 'ARMATURE':
        raise S2AGInputError(f"'{obj.name}' is a {obj.type.lower()}, not an armature: select "
                             "the character's armature or pick it as the target in the S2AG "
                             "panel")
    # The keys go on the object: linked armature data under a local object is fine.
    if obj.library is not None:
        raise S2AGInputError(f"the armature '{obj.name}' is linked from {obj.library.filepath} "
                             "and cannot be animated here: make it local (Object > Relations > "
                             "Make Local) or make a library override (Object > Library Override "
                             "> Make)")


def rest(obj, mapping=None) -> retarget.RigRest:
    """The armature's rest pose and world matrix as plain data for `model_runtime.retarget`;
    with a mapping, its bones whose Y axis is off their limb are aimed along it."""
    check_armature(obj)
    bones = {b.name: (b.parent.name if b.parent else None, np.array(b.matrix_local, np.float64),
                      b.length) for b in obj.data.bones}
    ends = {b: np.array(obj.data.bones[e].head_local, np.float64)
            for b, e in limb_ends(obj, mapping).items()}
    return retarget.RigRest.build(bones, np.array(obj.matrix_world, np.float64), ends)


def limb_ends(obj, mapping) -> dict[str, str]:
    """Mapped bone -> the bone at the end of its limb, where its Y axis is not along it."""
    if not mapping:
        return {}
    rest = {b.name: (b.parent.name if b.parent else None, np.array(b.head_local, np.float64),
                     np.array(b.matrix_local, np.float64)[:3, 1]) for b in obj.data.bones}
    return retarget.limb_ends(rest, mapping)


# --- the rig as Blender evaluates it (constraints, drivers, inherit options) -----------------

PROBE_AXIS = tuple(np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0))   # no bone's axis in particular
PROBE_ANGLE = 0.4              # radians


def _pose_values(pb) -> tuple:
    return (pb.rotation_mode, tuple(pb.rotation_quaternion), tuple(pb.rotation_euler),
            tuple(pb.rotation_axis_angle), tuple(pb.location), tuple(pb.scale))


def _restore_pose_values(pb, values) -> None:
    (pb.rotation_mode, pb.rotation_quaternion, pb.rotation_euler, pb.rotation_axis_angle,
     pb.location, pb.scale) = values


def _evaluated(obj, names) -> dict[str, np.ndarray]:
    bpy.context.view_layer.update()
    return {n: np.array(obj.pose.bones[n].matrix, np.float64) for n in names}


def _rotation_of(m4: np.ndarray) -> np.ndarray:
    """The rotation part of (..., 4, 4) matrices, scale dropped (Rigify's copy-scale helpers)."""
    u, _, vt = np.linalg.svd(m4[..., :3, :3])
    return u @ vt


def probe(obj, mapping) -> tuple[retarget.RigRest, dict[str, np.ndarray]]:
    """The mapped bones as Blender evaluates them now, for `model_runtime.retarget`.

    Returns a RigRest of the mapped bones alone: their "rest" is their evaluated current pose
    (so constraints, drivers and inherit options are included), their parents the mapped bones
    they really follow, with how much (found by turning each bone a little and watching the
    others: on a generated Rigify rig the FK arm follows shoulder.L through ORG/MCH bones, the
    neck follows the chest by neck_follow, the head none). Also each bone's current local
    rotation. The pose is put back exactly afterwards.
    """
    check_armature(obj)
    bones = [b for b in dict.fromkeys(mapping.values()) if b]
    missing = [b for b in bones if b not in obj.pose.bones]
    if missing:
        raise S2AGInputError(f"the rig '{obj.name}' has no bone(s) {missing}: detect the bones "
                             "again or fix the mapping")
    saved = {b: _pose_values(obj.pose.bones[b]) for b in bones}
    current = {b: np.array(obj.pose.bones[b].matrix_basis.to_quaternion(), np.float64)
               for b in bones}
    from mathutils import Matrix
    turn = Matrix.Rotation(PROBE_ANGLE, 4, PROBE_AXIS)
    weights = {}
    # Armature.transform() (scripts, importers) moves the bones but leaves the evaluated pose
    # on the old ones until the armature is tagged: the pose read here must match the rest.
    obj.data.update_tag()
    try:
        before = _evaluated(obj, bones)
        rot0 = dict(zip(bones, _rotation_of(np.stack([before[b] for b in bones]))))
        rot0_t = np.stack([rot0[b].T for b in bones])
        for k, a in enumerate(bones):
            pb = obj.pose.bones[a]
            pb.matrix_basis = pb.matrix_basis @ turn
            after = _evaluated(obj, bones)
            _restore_pose_values(pb, saved[a])
            turns = _rotation_of(np.stack([after[b] for b in bones])) @ rot0_t
            for b, w in zip(bones, retarget.follow_weights(turns[k], turns)):
                if b != a:
                    weights[b, a] = float(w)
    finally:
        for b, values in saved.items():
            _restore_pose_values(obj.pose.bones[b], values)
        bpy.context.view_layer.update()
    parents = _followed_parents(bones, weights)
    ends = {b: np.array(obj.pose.bones[e].head, np.float64)
            for b, e in limb_ends(obj, mapping).items()}
    rest = {}
    for b in bones:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rot0[b], before[b][:3, 3]
        parent, w = parents[b]
        rest[b] = (parent, m, obj.data.bones[b].length, w)
    return retarget.RigRest.build(rest, np.array(obj.matrix_world, np.float64), ends), current


def _followed_parents(bones, weights) -> dict[str, tuple[str | None, float]]:
    """Per bone, the mapped bone it follows most closely: the rigidly followed one that itself
    follows the most others (the nearest in the chain), else the most-followed partial one."""
    def followed(b, rigid):
        return [a for a in bones if a != b and weights[b, a] > (0.99 if rigid else 0.05)
                and weights[a, b] < 0.05]   # mutual following would make a loop
    out = {}
    for b in bones:
        rigid = followed(b, True)
        if rigid:
            a = max(rigid, key=lambda a: (len(followed(a, True)), weights[b, a]))
            out[b] = (a, 1.0)
            continue
        partial = followed(b, False)
        a = max(partial, key=lambda a: weights[b, a]) if partial else None
        out[b] = (a, weights[b, a] if a else 1.0)
    return out


# --- bones and mapping -------------------------------------------------------------------------

def bone_parents(obj) -> dict:
    return {b.name: (b.parent.name if b.parent else None) for b in obj.data.bones}


def _as_name_map(value) -> dict | None:
    """A {humanoid bone: rig bone} dict from whatever shape the data has, else None."""
    try:
        items = dict(value).items()
    except (TypeError, ValueError):
        return None
    out = {str(k): str(v) for k, v in items if isinstance(v, str) and v}
    return out or None


def _vrm_addon_humanoid(data) -> dict | None:
    """The VRM Add-on for Blender stores the humanoid map on the armature data."""
    ext = getattr(data, "vrm_addon_extension", None)
    if ext is None:
        return None
    found = {}
    vrm0 = getattr(getattr(ext, "vrm0", None), "humanoid", None)
    for human_bone in getattr(vrm0, "human_bones", ()) or ():
        name = getattr(getattr(human_bone, "node", None), "bone_name", "")
        if getattr(human_bone, "bone", "") and name:
            found[human_bone.bone] = name
    vrm1 = getattr(getattr(ext, "vrm1", None), "humanoid", None)
    bones1 = getattr(vrm1, "human_bones", None)
    for prop in getattr(getattr(bones1, "bl_rna", None), "properties", ()) or ():
        node = getattr(getattr(bones1, prop.identifier, None), "node", None)
        name = getattr(node, "bone_name", "")
        if name:
            found[_camel(prop.identifier)] = name
    return found or None


def _camel(snake: str) -> str:
    head, *rest = snake.split("_")
    return head + "".join(part.title() for part in rest)


def vrm_humanoid(obj) -> dict | None:
    """The rig's VRM humanoid bone map when it has one (VRM add-on data, or a custom property
    such as the glTF importer keeps), else None. Read defensively: any add-on version."""
    try:
        found = _vrm_addon_humanoid(obj.data)
    except Exception:  # another add-on's data: never let it break ours
        found = None
    if found:
        return found
    for holder in (obj.data, obj):
        for key in holder.keys():
            if "humanoid" in key.lower():
                value = holder[key]
                mapping = _as_name_map(value.to_dict() if hasattr(value, "to_dict") else value)
                if mapping:
                    return mapping
    return None


def detect_mapping(obj) -> dict:
    names = [b.name for b in obj.data.bones]
    return bone_map.detect(names, parents=bone_parents(obj), vrm_humanoid=vrm_humanoid(obj))


def mapping_rows(settings) -> tuple:
    """The panel's mapping list as ((slot, bone), ...); empty: detect."""
    return tuple((row.slot, row.bone) for row in settings.bone_map)


def mapping_from_rows(obj, rows) -> tuple[dict, list]:
    """({slot: bone or None}, [notes]) from (slot, bone) rows; bones the rig lacks are
    dropped with a note. No rows means: detect."""
    if not rows:
        return detect_mapping(obj), []
    mapping = {slot: None for slot in bone_map.SLOTS}
    notes = []
    for slot, bone in rows:
        if slot not in mapping or not bone:
            continue
        if bone in obj.data.bones:
            mapping[slot] = bone
        else:
            notes.append(f"{slot} -> '{bone}' (no such bone)")
    return mapping, notes


def fill_settings(settings, mapping: dict) -> None:
    """One row per slot, in the model's order."""
    settings.bone_map.clear()
    for slot in bone_map.SLOTS:
        row = settings.bone_map.add()
        row.slot = slot
        row.bone = mapping.get(slot) or ""
