# SPDX-License-Identifier: GPL-3.0-or-later
"""Read saved .blend files back (test_cli.py): every file path they store, whether it
resolves from where the file is, and the keyed range of the rig's action.

    python -I tests/cli_paths_driver.py BLEND...

Prints one RESULT: JSON line: {blend: {"paths": [[stored, resolves]], "keys": [first, last],
"frames": [start, end], "rate": fps}}.
"""

import json
import os
import sys


def main(*blends):
    import bpy

    result = {}
    for blend in blends:
        bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
        paths = sorted({(p, os.path.exists(bpy.path.abspath(p, library=idb.library)))
                        for idb, found in bpy.data.file_path_map(include_libraries=True).items()
                        for p in found})
        rig = next(o for o in bpy.context.scene.objects if o.type == 'ARMATURE')
        action = rig.animation_data.action
        keys = [k.co[0] for layer in action.layers for strip in layer.strips
                for bag in strip.channelbags for fc in bag.fcurves for k in fc.keyframe_points]
        scene = bpy.context.scene
        result[blend] = {"paths": paths, "keys": [min(keys), max(keys)],
                         "frames": [scene.frame_start, scene.frame_end],
                         "rate": scene.render.fps / scene.render.fps_base}
    print("RESULT:" + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
