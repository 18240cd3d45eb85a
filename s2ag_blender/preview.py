# SPDX-License-Identifier: GPL-3.0-or-later
"""Preview videos: Workbench, H.264 MP4 with the scene's speech, a camera that frames the
upper body by itself, optionally several style samples side by side.

`stage` changes the open scene (copies of the rig, a camera, render settings), so the command
line calls it after the .blend is saved; `render_mp4` writes the video.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..model_runtime import retarget
from . import keyframes, mannequin, rig

CAMERA_NAME = "S2AG Preview Camera"
MARGIN = 1.12          # room around the motion's extent
FRAME_SAMPLES = 24     # frames sampled to measure how far the arms reach
CHAR_WIDTH = 0.6       # Blender's default font: a character's mean width, in font sizes
LINE_SPACING = 1.2     # and the distance between two lines of a label


def _upper_body_bones(obj, mapping) -> list[str]:
    """The mapped bones and everything below them (hands, fingers, head tips): not the legs,
    which hang from the hips."""
    mapped = set(mapping.values())
    out = []
    for bone in obj.data.bones:
        b = bone
        while b is not None and b.name not in mapped:
            b = b.parent
        if b is not None:
            out.append(bone.name)
    return out


def _points(objs, bones_of, frames) -> np.ndarray:
    """World positions of the bones' heads and tails over the sampled frames."""
    scene = bpy.context.scene
    here = scene.frame_current
    pts = []
    try:
        for f in frames:
            scene.frame_set(int(f))
            for obj in objs:
                mw = obj.matrix_world
                for name in bones_of[obj.name]:
                    pb = obj.pose.bones[name]
                    pts.append(tuple(mw @ pb.head))
                    pts.append(tuple(mw @ pb.tail))
    finally:
        scene.frame_set(here)
    return np.array(pts)


def _deformed_meshes(obj) -> list:
    """The meshes the rig moves: children, and meshes whose Armature modifier uses it."""
    return [o for o in bpy.data.objects if o.type == 'MESH' and (
        o.parent == obj or any(m.type == 'ARMATURE' and m.object == obj for m in o.modifiers))]


def _stick_figure(obj, mapping, collection):
    """A box around each deforming bone, for a rig without a mesh of its own: Workbench
    renders meshes only, and a preview of nothing helps nobody. A nose on the head shows
    which way it faces, and a forearm that ends the chain gets a hand. Preview scene only."""
    bones = [b for b in obj.data.bones if b.use_deform] or list(obj.data.bones)
    boxes = [(b.name, b.head_local, b.tail_local, (0.18 * b.length,) * 2)
             for b in bones if b.length > 1e-6]
    rest = rig.rest(obj, mapping)
    forward = -Vector(retarget.armature_character_axes(rest, mapping)[:, 1].tolist())
    head = obj.data.bones.get(mapping.get("head") or "")
    if head is not None and head.length > 1e-6:
        centre, size = (head.head_local + head.tail_local) / 2, head.length
        boxes.append((head.name, centre + forward * (0.3 * size), centre + forward * (0.7 * size),
                      (0.1 * size, 0.1 * size), True))
    for slot in ("forearm.L", "forearm.R"):
        arm = obj.data.bones.get(mapping.get(slot) or "")
        if arm is not None and not arm.children and arm.length > 1e-6:
            tip = arm.tail_local + (arm.tail_local - arm.head_local) * 0.35
            boxes.append((arm.name, arm.tail_local, tip, (0.12 * arm.length, 0.05 * arm.length)))
    return mannequin.box_body(collection, obj, f"{obj.name} S2AG preview body", boxes,
                              ((0.95, 0.6, 0.3, 1.0), mannequin.ACCENT_COLOUR))


def _duplicate(obj, action, offset: Vector, collection):
    """A copy of the rig and of the meshes it deforms, playing `action`, moved by `offset`."""
    twin = obj.copy()
    twin.animation_data_clear()
    collection.objects.link(twin)
    twin.matrix_world = Matrix.Translation(offset) @ obj.matrix_world
    keyframes.assign_take(twin, action)
    for mesh in _deformed_meshes(obj):
        copy = mesh.copy()
        collection.objects.link(copy)
        if mesh.parent == obj:
            copy.parent = twin
            copy.matrix_parent_inverse = mesh.matrix_parent_inverse.copy()
        else:
            copy.matrix_world = Matrix.Translation(offset) @ mesh.matrix_world
        for mod in copy.modifiers:
            if mod.type == 'ARMATURE' and mod.object == obj:
                mod.object = twin
    return twin


def _label_takes(scene, texts: list, x0: float, width: float, size: float, bottom: float,
                 front: float, axes) -> None:
    """Each figure's label ("take i", or its style's name) under it, on the image's bottom
    edge, facing the camera; a long one is made smaller to keep within its figure's width."""
    left, up, back = (Vector(a.tolist()) for a in axes)
    facing = Matrix((tuple(left), tuple(up), tuple(-back))).transposed().to_4x4()
    longest = max(len(line) for text in texts for line in text.split("\n"))
    size = min(size, 0.95 * width / (CHAR_WIDTH * longest))
    for i, text in enumerate(texts):
        curve = bpy.data.curves.new(f"S2AG preview take {i}", 'FONT')
        curve.body = text
        curve.align_x = 'CENTER'
        curve.align_y = 'BOTTOM_BASELINE'   # the last line on the edge, the others above it
        curve.size = size
        amber = bpy.data.materials.new(curve.name)   # on the dark backdrop: readable
        amber.diffuse_color = (1.0, 0.8, 0.2, 1.0)
        curve.materials.append(amber)
        label = bpy.data.objects.new(curve.name, curve)
        scene.collection.objects.link(label)
        where = left * (x0 + width * i) + up * (bottom + 0.5 * size) + back * front
        label.matrix_world = Matrix.Translation(where) @ facing


def stage(scene, obj, mapping, actions, frame_range, resolution=(480, 270),
          side_by_side: int = 1, labels: list | None = None):
    """Set the scene up to render the preview: copies of the rig for extra takes, a camera
    framing them all, Workbench and video settings. Returns the camera object. `labels`: the
    side-by-side figures' labels (default "take 0", "take 1", ...)."""
    first, last = frame_range
    frame = retarget.character_frame(rig.rest(obj, mapping), mapping)
    left, back, up = (Vector(frame[:, i]) for i in range(3))
    if not _deformed_meshes(obj):
        _stick_figure(obj, mapping, scene.collection)
    rigs, width, span = [obj], 0.0, np.zeros((0, 3))
    if side_by_side > 1:
        keyframes.assign_take(obj, actions[0])
        span = _points([obj], {obj.name: _upper_body_bones(obj, mapping)},
                       np.linspace(first, last, 6))
        width = float(np.ptp(span @ np.array(left), axis=0)) * 1.15 if len(span) else 1.0
        collection = scene.collection
        for i, action in enumerate(actions[1:side_by_side], start=1):
            # Sample 0 at the image's left; the character's left is the image's right.
            rigs.append(_duplicate(obj, action, left * (width * i), collection))
    bones_of = {r.name: _upper_body_bones(r, mapping) for r in rigs}
    pts = _points(rigs, bones_of, np.linspace(first, last, FRAME_SAMPLES))
    # Extents and centre along the character's own axes (it need not face a world axis).
    axes = np.stack([np.array(left), np.array(up), np.array(back)])      # rows, orthonormal
    proj = pts @ axes.T
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    label = 0.0
    # A name's parenthesis ("Angry (performer B)") goes on a second line: larger letters.
    texts = [t.replace(" (", "\n(") for t in labels or []][:len(rigs)] or [
        f"take {i}" for i in range(len(rigs))]
    if len(rigs) > 1:   # room for the labels, readable at the row's width
        label = max(0.07 * float(hi[1] - lo[1]), 0.035 * float(hi[0] - lo[0]))
        lo[1] -= (1.8 + LINE_SPACING * max(t.count("\n") for t in texts)) * label
    centre = Vector((((lo + hi) / 2) @ axes).tolist())
    extent_x, extent_y, depth = (float(v) for v in hi - lo)

    cam = _camera(scene, centre, (extent_x, extent_y, depth), axes, resolution)
    if label:
        half_height = cam.data.ortho_scale / 2 / max(resolution[0] / resolution[1], 1.0)
        x0 = span @ axes[0]
        _label_takes(scene, texts, float(x0.min() + x0.max()) / 2, width, label,
                     float((lo[1] + hi[1]) / 2) - half_height, float(lo[2]), axes)
    _render_settings(scene, resolution, frame_range)
    return cam


def _camera(scene, centre: Vector, extents, axes, resolution):
    """An orthographic camera in front of the character, looking at `centre` along its
    facing, framing `extents` (left, up, back) with MARGIN; the scene's camera."""
    extent_x, extent_y, depth = extents
    left, up, back = (Vector(a.tolist()) for a in axes)
    rx, ry = resolution
    cam_data = bpy.data.cameras.new(CAMERA_NAME)
    cam_data.type = 'ORTHO'
    cam_data.sensor_fit = 'AUTO'   # ortho_scale spans the wider side of the image
    aspect = rx / ry
    wide = max(extent_x, extent_y * aspect) if aspect >= 1 else max(extent_y, extent_x / aspect)
    cam_data.ortho_scale = max(wide, 1e-3) * MARGIN
    distance = depth + cam_data.ortho_scale * 2
    cam_data.clip_start = distance * 1e-3   # scaled with the figure: tiny rigs are not clipped
    cam_data.clip_end = distance * 4
    cam = bpy.data.objects.new(CAMERA_NAME, cam_data)
    scene.collection.objects.link(cam)
    # The camera looks down its -Z with +Y up, from in front of the character; facing it, the
    # character's left is the image's right.
    forward = -back
    rot = Matrix((tuple(left), tuple(up), tuple(forward))).transposed()
    cam.matrix_world = Matrix.Translation(centre + forward * distance) @ rot.to_4x4()
    scene.camera = cam
    return cam


def _render_settings(scene, resolution, frame_range) -> None:
    """Workbench, H.264 + AAC in an MP4, the preview's frame range."""
    rx, ry = resolution
    first, last = frame_range
    render = scene.render
    render.engine = 'BLENDER_WORKBENCH'
    render.resolution_x, render.resolution_y, render.resolution_percentage = rx, ry, 100
    if scene.world is None:                # no world renders black: a dark slate backdrop
        scene.world = bpy.data.worlds.new("S2AG Preview")
        scene.world.color = (0.04, 0.045, 0.055)
    scene.display.render_aa = 'OFF'        # previews: speed over smooth edges
    # AgX's tone mapping costs about 5 ms a frame at 480x270 and the sequencer pass 2 ms;
    # a preview of flat colours needs neither (40 -> 56 frames a second measured). The sound
    # strips are still mixed into the video: that is the encoder's, not the sequencer pass.
    scene.view_settings.view_transform = 'Standard'
    render.use_sequencer = False
    scene.display.shading.light = 'STUDIO'
    scene.display.shading.color_type = 'MATERIAL'   # the meshes' own viewport colours
    render.use_compositing = False
    render.film_transparent = False
    image = render.image_settings
    if hasattr(image, "media_type"):       # 5.0: pick video before the file format
        image.media_type = 'VIDEO'
    image.file_format = 'FFMPEG'
    ff = render.ffmpeg
    ff.format, ff.codec, ff.audio_codec = 'MPEG4', 'H264', 'AAC'
    ff.constant_rate_factor = 'MEDIUM'
    # x264's fastest preset: the same quality target in a somewhat larger file, and
    # 50 -> 58 frames a second at 480x270 here (medians of 3, interleaved)
    ff.ffmpeg_preset = 'REALTIME'
    ff.audio_channels = 'MONO'
    ff.audio_mixrate = 48000
    scene.frame_start, scene.frame_end = int(first), int(last)


def render_mp4(scene, path, on_frame=None) -> None:
    """Render the scene's frame range to `path` (an .mp4) with its sound strips muxed in."""
    scene.render.filepath = str(path)
    scene.render.use_file_extension = False

    def written(_scene, *_args):
        if on_frame is not None:
            on_frame(_scene.frame_current)

    bpy.app.handlers.render_write.append(written)
    try:
        bpy.ops.render.render(animation=True, scene=scene.name)
    finally:
        bpy.app.handlers.render_write.remove(written)
