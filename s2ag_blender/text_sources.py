# SPDX-License-Identifier: GPL-3.0-or-later
"""The words spoken, from the scene (text strips, a text block) or a file.

The parsing is bpy-free (`model_runtime.subtitles`); this module only collects what Blender
holds. Text strips become subtitle lines timed from the speech's first frame.
"""

from __future__ import annotations

import json

import bpy

from ..model_runtime import sphinx_align, subtitles
from ..model_runtime.errors import S2AGInputError
from .audio_source import scene_fps, sequencer_strips

MAX_CHANNEL = 128


class NoText(S2AGInputError):
    """The text source holds no words: Animate recognises the speech instead."""


def text_strip_lines(scene, speech_start_frame: int, channel: int = 0) -> list:
    """[(start_s, end_s, text)] of the unmuted text strips (of one channel, or all when 0),
    in seconds from the speech's first frame."""
    fps = scene_fps(scene)
    lines = []
    for strip in sequencer_strips(scene):
        if strip.type != 'TEXT' or strip.mute or (channel and strip.channel != channel):
            continue
        start = (strip.frame_final_start - speech_start_frame) / fps
        end = (strip.frame_final_end - speech_start_frame) / fps
        if end > 0:  # strips wholly before the speech are titles, not its words
            lines.append((max(start, 0.0), end, strip.text))
    return lines


def gather(scene, settings, speech_start_frame: int) -> subtitles.TextTrack:
    source = settings.text_source
    if source == 'STRIPS':
        channel = settings.text_channel
        where = f"the text strips of channel {channel}" if channel else "the scene's text strips"
        lines = text_strip_lines(scene, speech_start_frame, channel)
        if not lines:
            raise NoText(
                f"there is no text: {where} hold no words over the speech; add text strips "
                "with the spoken words (Add > Text in the Video Sequencer) or choose a "
                "transcript or subtitle file in the S2AG panel")
        return subtitles.lines_track(lines, where)
    if source == 'TEXT_BLOCK':
        block = settings.text_block
        if block is None:
            raise NoText("there is no text: no text block is chosen; pick the Blender "
                                 "text that holds the transcript in the S2AG panel")
        content = block.as_string()
        if not content.strip():
            raise NoText(f"there is no text: the text block '{block.name}' is empty; "
                                 "type or paste the transcript into it")
        return subtitles.parse_text_source(content, block.name)
    path = bpy.path.abspath(settings.text_file)
    if not settings.text_file:
        raise NoText("there is no text: no transcript or subtitle file is chosen; pick "
                             f"{subtitles.described_formats()} in the S2AG panel")
    return subtitles.read_text_file(path)


def write_words(scene, settings, words, speech_start_frame: int, name: str) -> str:
    """Recognised words into the scene as text strips, a line each, on a free channel above
    the others (timed from the speech's first frame), and the panel's text source set to
    them; a Text block of word timings where the scene has no room for strips. Returns where
    they went, for the report."""
    lines = sphinx_align.word_lines(words)
    fps = scene_fps(scene)
    used = [s.channel for s in sequencer_strips(scene)]
    channel = max(used, default=0) + 1
    if channel <= MAX_CHANNEL:
        se = scene.sequence_editor or scene.sequence_editor_create()
        strips = se.strips if hasattr(se, "strips") else se.sequences
        for i, (start, end, line) in enumerate(lines):
            first = speech_start_frame + round(start * fps)
            length = max(1, speech_start_frame + round(end * fps) - first)
            try:
                strip = strips.new_effect(f"{name} words {i}", 'TEXT', channel, first,
                                          length=length)
            except TypeError:   # Blender 4.2-4.5 take the end frame instead
                strip = strips.new_effect(f"{name} words {i}", 'TEXT', channel, first,
                                          frame_end=first + length)
            strip.text = line
        settings.text_source, settings.text_channel = 'STRIPS', channel
        return f"text strips on channel {channel}"
    block = bpy.data.texts.new(f"{name} words")
    block.from_string(json.dumps(sphinx_align.words_json(words), indent=1))
    settings.text_source, settings.text_block = 'TEXT_BLOCK', block
    return f"the Text block '{block.name}'"
