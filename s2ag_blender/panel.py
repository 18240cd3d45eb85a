# SPDX-License-Identifier: GPL-3.0-or-later
"""The S2AG tab in the 3D Viewport's sidebar: speech, text, rig and mapping, style, Animate."""

from __future__ import annotations

import bpy

from ..model_runtime import sphinx_align
from . import takes, weights_cache


class S2AG_UL_bone_map(bpy.types.UIList):
    """One row per model joint: the slot, and the rig bone that follows it."""

    def draw_item(self, context, layout, _data, item, _icon, _active_data, _active_prop,
                  _index=0, _flt_flag=0):
        row = layout.row(align=True)
        split = row.split(factor=0.38)
        split.label(text=item.slot)
        target = context.scene.s2ag.target
        if target is not None and target.type == 'ARMATURE':
            split.prop_search(item, "bone", target.data, "bones", text="", icon='BONE_DATA')
        else:
            split.prop(item, "bone", text="")


def _strips_collection(scene):
    se = scene.sequence_editor
    if se is None:
        return None, None
    return se, ("strips_all" if hasattr(se, "strips_all") else "sequences_all")


class S2AG_PT_main(bpy.types.Panel):
    bl_label = "S2AG Gestures"
    bl_idname = "S2AG_PT_main"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = 'S2AG'

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        settings = scene.s2ag
        layout.use_property_split = True
        layout.use_property_decorate = False
        self._speech(layout, scene, settings)
        self._text(layout, context, settings)
        self._rig(layout, settings)
        self._style(layout, settings)
        self._run(layout, context, settings)

    def _speech(self, layout, scene, settings):
        box = layout.box()
        box.label(text="Speech", icon='SOUND')
        box.prop(settings, "audio_source", expand=True)
        if settings.audio_source == 'STRIP':
            se, coll = _strips_collection(scene)
            if se is None:
                box.label(text="No sequencer strips in this scene", icon='INFO')
            else:
                box.prop_search(settings, "sound_strip", se, coll, text="Strip")
            box.prop(settings, "start_at")
        else:
            box.prop(settings, "audio_file", text="File")

    def _text(self, layout, context, settings):
        box = layout.box()
        box.label(text="Text", icon='FONT_DATA')
        box.prop(settings, "text_source", text="Source")
        if settings.text_source == 'STRIPS':
            box.prop(settings, "text_channel")
        elif settings.text_source == 'FILE':
            box.prop(settings, "text_file", text="File")
        else:
            box.prop(settings, "text_block")
        row = box.row()
        row.enabled = not context.window_manager.s2ag_job.running
        row.operator("s2ag.transcribe", icon='REC')
        if not sphinx_align.available():
            box.label(text="No pocketsphinx: words placed by loudness, no Transcribe",
                      icon='INFO')

    def _rig(self, layout, settings):
        box = layout.box()
        box.label(text="Rig", icon='ARMATURE_DATA')
        box.prop(settings, "target")
        row = box.row(align=True)
        row.operator("s2ag.detect_bones", icon='VIEWZOOM')
        row.operator("s2ag.load_mapping", text="", icon='FILEBROWSER')
        row.operator("s2ag.save_mapping", text="", icon='FILE_TICK')
        box.template_list("S2AG_UL_bone_map", "", settings, "bone_map", settings,
                          "bone_map_index", rows=3)
        box.operator("s2ag.add_mannequin", icon='OUTLINER_OB_ARMATURE')

    def _style(self, layout, settings):
        box = layout.box()
        box.label(text="Style", icon='POSE_HLT')
        if not settings.weights_path and not weights_cache.bundled_weights_installed(
                settings.model):
            box.label(text=weights_cache.NO_MODEL_LINE, icon='ERROR')
        box.prop(settings, "style")
        box.prop(settings, "n_samples")
        box.prop(settings, "seed")
        box.prop(settings, "variation")
        box.prop(settings, "expressiveness")
        box.prop(settings, "mirror")
        box.prop(settings, "start_from")
        if settings.start_from == 'CURRENT':
            box.prop(settings, "blend_in")
        row = box.row(align=True)
        row.prop(settings, "return_to_start")
        if settings.return_to_start:
            row.prop(settings, "blend_out", text="")
        row = box.row(align=True)
        row.prop(settings, "seed_bvh")
        if settings.seed_bvh:
            row.prop(settings, "seed_bvh_frame")
        count = len(takes.batch_actions(settings))
        if count:
            row = box.row()
            row.prop(settings, "style_sample", slider=True)
            row.label(text=f"of {count}")
        sub = box.column()
        row = sub.row()
        row.active = not settings.weights_path   # a chosen file replaces the bundled model
        row.prop(settings, "model")
        sub.prop(settings, "weights_path")
        sub.prop(settings, "engine")
        sub.prop(settings, "push_to_nla")

    def _run(self, layout, context, settings):
        state = context.window_manager.s2ag_job
        col = layout.column()
        if state.running:
            col.progress(factor=state.progress, type='BAR', text=state.status or "Generating")
            col.operator("s2ag.cancel", icon='CANCEL')
            col.label(text="Esc also cancels")
        else:
            col.scale_y = 1.5
            col.operator("s2ag.animate", icon='PLAY')
            if state.status:
                layout.label(text=state.status)


classes = (S2AG_UL_bone_map, S2AG_PT_main)
