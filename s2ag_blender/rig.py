# SPDX-License-Identifier: GPL-3.0-or-later
"""What the bpy-free retargeting needs to know about an armature, read on the main thread."""

from __future__ import annotations

import numpy as np

from ..model_runtime import bone_map
from ..model_runtime.errors import S2AGInputError


def target_armature(context, settings):
    """The rig to animate: the panel's target, else the active object; refused when it cannot
    be animated here."""
    obj = settings.target or context.active_object
    if obj is None:
        raise S2AGInputError("no armature is chosen: select the rig (or pick it as the target "
                             "in the S2AG panel); Add S2AG Mannequin makes one to try")
    if obj.type != 'ARMATURE':
        raise S2AGInputError(f"'{obj.name}' is a {obj.type.lower()}, not an armature: select "
                             "the character's armature or pick it as the target in the S2AG "
                             "panel")
    if obj.library is not None or obj.data.library is not None:
        lib = (obj.library or obj.data.library).filepath
        raise S2AGInputError(f"the armature '{obj.name}' is linked from {lib} and cannot be "
                             "animated here: make it local (Object > Relations > Make Local) or "
                             "make a library override (Object > Library Override > Make)")
    return obj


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


def mapping_from_settings(obj, settings) -> tuple[dict, list]:
    """({slot: bone or None}, [notes]) from the panel's list; bones the rig lacks are dropped
    with a note. An empty list means: detect."""
    if not len(settings.bone_map):
        return detect_mapping(obj), []
    mapping = {slot: None for slot in bone_map.SLOTS}
    notes = []
    for row in settings.bone_map:
        if row.slot not in mapping or not row.bone:
            continue
        if row.bone in obj.data.bones:
            mapping[row.slot] = row.bone
        else:
            notes.append(f"{row.slot} -> '{row.bone}' (no such bone)")
    return mapping, notes


def fill_settings(settings, mapping: dict) -> None:
    """One row per slot, in the model's order."""
    settings.bone_map.clear()
    for slot in bone_map.SLOTS:
        row = settings.bone_map.add()
        row.slot = slot
        row.bone = mapping.get(slot) or ""


def bone_world_directions(obj, bone_names) -> np.ndarray:
    """(n, 3) unit world directions (head -> tail) of the posed bones, as evaluated now."""
    mw = obj.matrix_world
    out = np.zeros((len(bone_names), 3))
    for i, name in enumerate(bone_names):
        pb = obj.pose.bones[name]
        d = np.array(mw @ pb.tail - mw @ pb.head)
        out[i] = d / max(np.linalg.norm(d), 1e-12)
    return out
