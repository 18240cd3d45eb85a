# SPDX-License-Identifier: GPL-3.0-or-later
"""A small upper-body character to try the add-on on without a rig of one's own.

Blender's character convention: it faces -Y, its left side is at +X, Z is up. The arms hang
in an A-pose. Each bone gets a box of mesh weighted fully to it (an Armature modifier deforms
it), so the motion reads clearly in the viewport.
"""

from __future__ import annotations

import bmesh
import bpy
from mathutils import Vector

NAME = "S2AG Mannequin"

_S = 0.7071  # cos 45 degrees: the A-pose arm slope

# name: (head, tail, parent, connected, box half-sizes across the bone (a, b))
_CENTRE = {
    "hips": ((0, 0, 0.95), (0, 0, 1.05), None, False, (0.15, 0.10)),
    "spine": ((0, 0, 1.05), (0, 0, 1.22), "hips", True, (0.14, 0.09)),
    "chest": ((0, 0, 1.22), (0, 0, 1.42), "spine", True, (0.17, 0.10)),
    "neck": ((0, 0, 1.42), (0, -0.01, 1.53), "chest", True, (0.045, 0.045)),
    "head": ((0, -0.01, 1.53), (0, -0.01, 1.75), "neck", True, (0.09, 0.11)),
}


def _side(sign: int, suffix: str) -> dict:
    """One arm; sign +1 is the character's left (+X)."""
    sx = sign
    shoulder = (sx * 0.17, 0.0, 1.40)
    elbow = (sx * (0.17 + 0.28 * _S), 0.0, 1.40 - 0.28 * _S)
    wrist = (sx * (0.17 + 0.54 * _S), -0.02, 1.40 - 0.54 * _S)
    hand = (sx * (0.17 + 0.62 * _S), -0.02, 1.40 - 0.62 * _S)
    return {
        f"clavicle{suffix}": ((sx * 0.02, 0.0, 1.39), shoulder, "chest", False, (0.045, 0.045)),
        f"upper_arm{suffix}": (shoulder, elbow, f"clavicle{suffix}", True, (0.05, 0.05)),
        f"forearm{suffix}": (elbow, wrist, f"upper_arm{suffix}", True, (0.04, 0.04)),
        f"hand{suffix}": (wrist, hand, f"forearm{suffix}", True, (0.045, 0.02)),
    }


BONES = {**_CENTRE, **_side(+1, ".L"), **_side(-1, ".R")}


def _box(head: Vector, tail: Vector, half: tuple) -> list:
    """The 8 corners of a box around the bone, in the bone's own frame."""
    axis = (tail - head).normalized()
    ref = Vector((0, 1, 0)) if abs(axis.y) < 0.9 else Vector((1, 0, 0))
    u = axis.cross(ref).normalized()
    v = u.cross(axis)
    a, b = half
    return [end + u * (su * a) + v * (sv * b)
            for end in (head, tail) for su in (-1, 1) for sv in (-1, 1)]


# Quads of a box whose corners are ordered as in _box (head ring 0-3, tail ring 4-7).
_BOX_FACES = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
              (1, 5, 7, 3))


def _build_bones(arm_obj) -> None:
    bones = arm_obj.data.edit_bones
    for name, (head, tail, parent, connected, _) in BONES.items():
        bone = bones.new(name)
        bone.head, bone.tail = head, tail
        bone.roll = 0.0
        if parent:
            bone.parent = bones[parent]
            bone.use_connect = connected


BODY_COLOUR = (0.8, 0.8, 0.8, 1.0)
ACCENT_COLOUR = (0.12, 0.1, 0.1, 1.0)   # the nose: dark, so the head's turn shows


def box_body(collection, arm_obj, name: str, boxes, colours=(BODY_COLOUR, ACCENT_COLOUR)):
    """A mesh of boxes, each fully weighted to its bone and deformed by `arm_obj`.

    boxes: (bone name, head, tail, (a, b) half-sizes across the bone[, accent]), in armature
    space; accent boxes get the second of `colours` (materials the viewport and Workbench
    show), the others the first.
    """
    verts, faces, groups, accents = [], [], {}, []
    for bone, head, tail, half, *accent in boxes:
        first = len(verts)
        verts.extend(_box(Vector(head), Vector(tail), half))
        faces.extend(tuple(first + i for i in face) for face in _BOX_FACES)
        groups.setdefault(bone, []).extend(range(first, first + 8))
        accents.extend([bool(accent and accent[0])] * len(_BOX_FACES))
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    for part, colour in zip(("", " Accent"), colours):
        material = bpy.data.materials.new(name + part)
        material.diffuse_color = colour
        mesh.materials.append(material)
    mesh.polygons.foreach_set("material_index", [int(a) for a in accents])
    bm = bmesh.new()  # boxes of any orientation: let Blender point every face outward
    bm.from_mesh(mesh)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
    bm.to_mesh(mesh)
    bm.free()
    body = bpy.data.objects.new(name, mesh)
    collection.objects.link(body)
    for bone, indices in groups.items():
        body.vertex_groups.new(name=bone).add(indices, 1.0, 'REPLACE')
    body.parent = arm_obj       # mesh space = armature space: the boxes sit on the rest bones
    body.modifiers.new("Armature", 'ARMATURE').object = arm_obj
    return body


# A nose on the head's front (the character faces -Y): which way the head turns, at a glance.
NOSE = ("head", (0, -0.11, 1.63), (0, -0.16, 1.62), (0.022, 0.02), True)


def _build_body(collection, arm_obj):
    return box_body(collection, arm_obj, f"{NAME} Body",
                    [(name, head, tail, half)
                     for name, (head, tail, _, _, half) in BONES.items()] + [NOSE])


def build(context):
    """Add the mannequin at the 3D cursor; returns the armature object (made active).

    A new object never replaces an existing one of the same name: Blender suffixes it.
    """
    if context.object is not None and context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    collection = context.collection or context.scene.collection
    arm_obj = bpy.data.objects.new(NAME, bpy.data.armatures.new(NAME))
    arm_obj.location = context.scene.cursor.location
    collection.objects.link(arm_obj)
    arm_obj.show_in_front = True
    for obj in context.view_layer.objects:
        obj.select_set(False)
    context.view_layer.objects.active = arm_obj
    arm_obj.select_set(True)
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        _build_bones(arm_obj)
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    _build_body(collection, arm_obj)
    for pose_bone in arm_obj.pose.bones:
        pose_bone.rotation_mode = 'QUATERNION'
    return arm_obj
