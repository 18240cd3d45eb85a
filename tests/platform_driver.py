# SPDX-License-Identifier: GPL-3.0-or-later
"""The platform build (no model) installed as a user installs it. Run by test_builds.py:

    python -I tests/platform_driver.py ZIP SPEECH_WAV WEIGHTS

Draws the panel (it must say, in one line, that no model is installed), presses Animate on the
mannequin (refused with the message, nothing keyed), then chooses the weights file and
animates. Prints one RESULT: JSON line.
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from addon_driver import MODULE, _call, _CheckedLayout, _install  # noqa: E402


def main(zip_path, wav, weights):
    import importlib

    import bpy
    r = {}
    _install(bpy, zip_path)
    cache = importlib.import_module(f"{MODULE}.s2ag_blender.weights_cache")
    r["bundled"] = cache.bundled_weights_installed()
    _call(bpy.ops.s2ag.add_mannequin)
    scene = bpy.context.scene
    settings = scene.s2ag
    settings.audio_source, settings.audio_file = 'FILE', wav
    settings.text_source, settings.text_file = 'FILE', wav[:-4] + ".txt"
    settings.engine, settings.n_samples = 'numpy', 2
    panel = importlib.import_module(f"{MODULE}.s2ag_blender.panel").S2AG_PT_main
    calls = []
    proxy = type("PanelProxy", (), {k: v for k, v in vars(panel).items() if callable(v)})()
    proxy.layout = _CheckedLayout(bpy, calls)
    panel.draw(proxy, bpy.context)
    r["panel_labels"] = [text for name, text in calls if name == "label" and text]
    before = len(bpy.data.actions)
    r["animate"], r["animate_error"] = _call(bpy.ops.s2ag.animate)
    r["actions_after_refusal"] = len(bpy.data.actions) - before
    settings.weights_path = weights
    r["animate_with_weights"], r["error_with_weights"] = _call(bpy.ops.s2ag.animate)
    r["actions_with_weights"] = len(bpy.data.actions) - before
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:4]))
