# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's speech-only paths in one bpy session (test_addon_transcribe.py):

    python -I tests/transcribe_driver.py ZIP SPEECH_WAV NOISE_WAV WEIGHTS

Transcribe on a sound strip (text strips written, the text source set to them), Animate
with no text (recognised, keyed, strips written), and noise: refused, nothing keyed.
Prints one RESULT: JSON line.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from addon_driver import _call, _install  # noqa: E402


def _text_strips(scene):
    return sorted((s.channel, s.frame_final_start, s.text) for s in scene.sequence_editor.strips
                  if s.type == 'TEXT')


def main(zip_path, wav, noise, weights):
    import json

    import bpy
    r = {}
    _install(bpy, zip_path)
    _call(bpy.ops.s2ag.add_mannequin)
    scene = bpy.context.scene
    settings = scene.s2ag
    se = scene.sequence_editor_create()
    se.strips.new_sound("speech", wav, 1, 10)
    settings.audio_source, settings.sound_strip = 'STRIP', "speech"
    settings.text_source, settings.text_channel = 'STRIPS', 0
    settings.engine, settings.n_samples, settings.weights_path = 'numpy', 1, weights
    r["transcribe"], r["transcribe_error"] = _call(bpy.ops.s2ag.transcribe)
    r["strips"] = _text_strips(scene)
    r["source"] = [settings.text_source, settings.text_channel]
    r["status"] = bpy.context.window_manager.s2ag_job.status
    for s in [s for s in se.strips if s.type == 'TEXT']:
        se.strips.remove(s)
    settings.text_channel = 0
    before = len(bpy.data.actions)
    r["animate"], r["animate_error"] = _call(bpy.ops.s2ag.animate)
    r["animate_actions"] = len(bpy.data.actions) - before
    r["animate_status"] = bpy.context.window_manager.s2ag_job.status
    r["animate_strips"] = len(_text_strips(scene))
    settings.audio_source, settings.audio_file = 'FILE', noise
    settings.text_source, settings.text_file = 'FILE', ""
    before = len(bpy.data.actions)
    r["noise"], r["noise_error"] = _call(bpy.ops.s2ag.animate)
    r["noise_actions"] = len(bpy.data.actions) - before
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
