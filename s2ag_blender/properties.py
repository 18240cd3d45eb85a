# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's settings (`scene.s2ag`) and its run state (`window_manager.s2ag_job`).

Settings live on the scene, so they are saved with the file and undone with it. The run
state (progress bar, status line) lives on the window manager: it is neither saved nor part
of an undo step, so watching a run never changes the file.
"""

from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, PointerProperty, StringProperty)

from ..model_runtime import bundled, styles
from ..model_runtime.defaults import DEFAULTS as D
from ..model_runtime.generate import BUNDLED_DEFAULT_STYLE
from ..model_runtime.subtitles import described_formats
from ..model_runtime.synthesis import MAX_SAMPLES
from ..model_runtime.take_keys import MAX_BLEND_S
from . import takes, weights_cache


# Blender keeps no reference to the strings an items callback returns: without this list
# the picker shows garbage once Python frees them.
_style_items_alive: list = []
INFERRED = (" (the performers are groups inferred from the capture files; the dataset names "
            "none)")


def _style_items(settings, _context):
    """The weights' styles by their display names. The identifier is the style's index and
    the stored value too (as in files saved before), except that weights with fewer styles
    than BUNDLED_DEFAULT_STYLE + 1 give that value, the property's default, to their own
    default style: an unset choice is always a neutral style of the weights at hand."""
    labels = weights_cache.speaker_names(bpy.path.abspath(settings.weights_path)
                                         if settings.weights_path else "", settings.model)
    if labels:
        values = list(range(len(labels)))
        if len(labels) <= BUNDLED_DEFAULT_STYLE:
            values[styles.default_style(labels)] = BUNDLED_DEFAULT_STYLE
        items = [(str(i), name, f"Style {i} of the weights, {label}"
                  + (INFERRED if name != label else ""), values[i])
                 for i, (name, label) in enumerate(zip(styles.display_names(labels), labels))]
    else:
        items = [("0", "Style 0", "The styles are listed once the weights can be read",
                  BUNDLED_DEFAULT_STYLE)]
    _style_items_alive[:] = items
    return _style_items_alive


def _is_armature(_settings, obj) -> bool:
    return obj.type == 'ARMATURE'


def _style_sample_changed(settings, _context):
    count = len(takes.batch_actions(settings))
    if count and settings.style_sample >= count:
        settings.style_sample = count - 1  # only the takes of the latest batch exist
        return
    takes.show_sample(settings, settings.style_sample)


class S2AG_BoneSlot(bpy.types.PropertyGroup):
    """One row of the mapping: a joint slot of the model and the rig bone that follows it."""

    slot: StringProperty(name="Slot", description="The model's joint this bone follows")
    bone: StringProperty(name="Bone", description="The armature bone driven by this slot "
                         "(empty: leave it alone)")


class S2AG_Take(bpy.types.PropertyGroup):
    """One take of the latest batch; the pointer keeps unassigned takes alive."""

    action: PointerProperty(type=bpy.types.Action)


class S2AG_Settings(bpy.types.PropertyGroup):
    # --- speech
    audio_source: EnumProperty(
        name="Audio", default='STRIP',
        items=(('STRIP', "Sound Strip", "A sound strip of this scene's sequencer"),
               ('FILE', "File", "A sound file on disk (keys start at the playhead)")))
    sound_strip: StringProperty(name="Sound Strip", description="The sound strip to animate "
                                "(empty: the scene's only sound strip)")
    audio_file: StringProperty(name="Audio File", subtype='FILE_PATH',
                               description="A sound file Blender can play")
    start_at: EnumProperty(
        name="Start", default='STRIP',
        items=(('STRIP', "Strip Start", "Keys start at the sound strip's first frame"),
               ('PLAYHEAD', "Playhead", "Keys start at the current frame")))

    # --- text
    text_source: EnumProperty(
        name="Text", default='STRIPS',
        items=(('STRIPS', "Text Strips", "The scene's text strips, timed as they lie"),
               ('FILE', "File", f"{described_formats().capitalize()}; untimed text is "
                "aligned automatically"),
               ('TEXT_BLOCK', "Text Block", "A text in the Text Editor: "
                f"{described_formats()}, recognised by what it holds")))
    text_channel: IntProperty(name="Channel", min=0, max=128, default=0,
                              description="Only text strips in this channel (0: all channels)")
    text_file: StringProperty(name="Text File", subtype='FILE_PATH')
    text_block: PointerProperty(name="Text Block", type=bpy.types.Text)

    # --- rig
    target: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                            description="The rig to animate (empty: the active object)")
    bone_map: CollectionProperty(type=S2AG_BoneSlot)
    bone_map_index: IntProperty(name="Active Slot")

    # --- style
    n_samples: IntProperty(name="Style Samples", default=D.n_samples, min=1, max=MAX_SAMPLES,
                           description="How many takes one run makes (one batched pass)")
    style_sample: IntProperty(name="Style Sample", default=D.sample, min=0, max=MAX_SAMPLES - 1,
                              update=_style_sample_changed,
                              description="Which take of the latest run the rig plays")
    seed: IntProperty(name="Seed", default=D.seed, min=0,
                      description="The same seed gives the same takes")
    variation: FloatProperty(name="Variation", default=D.variation, min=0.0, soft_max=2.0,
                             description="How far the takes stray from the style "
                             "(0: the style's mean)")
    style: EnumProperty(name="Style", items=_style_items, default=BUNDLED_DEFAULT_STYLE,
                        description="A style stored in the weights (default: a neutral one)")
    expressiveness: FloatProperty(name="Expressiveness", default=D.expressiveness, min=0.0, soft_max=2.0,
                                  description="Scales the motion around the mean pose "
                                  "(1: as generated)")
    mirror: BoolProperty(name="Mirror", default=D.mirror,
                         description="Swap the character's left and right")
    start_from: EnumProperty(
        name="Start From", default='CURRENT' if D.start_from_current else 'NEUTRAL',
        items=(('CURRENT', "Current Pose", "The take starts in the rig's pose at the start "
                "frame and eases into talking over Blend In"),
               ('NEUTRAL', "Talking Pose", "The take starts in the model's own talking pose")),
        description="Where the take starts")
    blend_in: FloatProperty(name="Blend In (s)", default=D.blend_in_s, min=0.0, max=MAX_BLEND_S,
                            description="Seconds to ease from the current pose into talking")
    return_to_start: BoolProperty(name="Return to Start Pose", default=D.return_to_start,
                                  description="Ease back to the starting pose at the end of "
                                  "the speech")
    blend_out: FloatProperty(name="Blend Out (s)", default=D.blend_out_s, min=0.0, max=MAX_BLEND_S,
                              description="Seconds to ease back to the starting pose")
    seed_bvh: StringProperty(name="Seed BVH", subtype='FILE_PATH',
                             description="Condition the model on a pose in this BVH file "
                             "(empty: the model's own talking pose)")
    seed_bvh_frame: IntProperty(name="Frame", default=0, min=0,
                                description="The BVH frame (from 0) whose pose starts the motion")

    # --- model and output
    model: EnumProperty(
        name="Model", default=D.model,
        items=tuple((m.name, m.label, m.description[0].upper() + m.description[1:])
                    for m in bundled.MODELS),
        description="The bundled model, used when no Weights file is chosen")
    weights_path: StringProperty(name="Weights", subtype='FILE_PATH',
                                 description="A .safetensors weights file or the authors' "
                                 "checkpoint (empty: the bundled Model)")
    engine: EnumProperty(
        name="Engine", default=D.engine,
        items=(('auto', "Auto", "torch when installed, else numpy"),
               ('numpy', "NumPy", "Runs everywhere, no extra packages"),
               ('torch', "PyTorch", "Needs torch installed in Blender's Python")))
    push_to_nla: BoolProperty(name="Push to NLA", default=False,
                              description="Also put each take on its own NLA strip")

    # --- the latest batch
    takes: CollectionProperty(type=S2AG_Take)
    takes_object: PointerProperty(type=bpy.types.Object,
                                  description="The rig the latest batch was made for")


class S2AG_JobState(bpy.types.PropertyGroup):
    running: BoolProperty(default=False)
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype='FACTOR')
    status: StringProperty(default="")


classes = (S2AG_BoneSlot, S2AG_Take, S2AG_Settings, S2AG_JobState)


def register_props():
    bpy.types.Scene.s2ag = PointerProperty(type=S2AG_Settings)
    bpy.types.WindowManager.s2ag_job = PointerProperty(type=S2AG_JobState)


def unregister_props():
    del bpy.types.WindowManager.s2ag_job
    del bpy.types.Scene.s2ag
