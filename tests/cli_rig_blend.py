# SPDX-License-Identifier: GPL-3.0-or-later
"""Save a .blend holding only a Mixamo-style rig (no mesh; centimetres, Y-up data under a
90-degree X rotation and a 0.01 scale, as Blender imports Mixamo's FBX). Run by test_cli.py:

    python -I tests/cli_rig_blend.py OUT.blend [euler]

With `euler` its pose bones rotate in XYZ Euler mode, as many hand-made rigs do.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(out, mode=""):
    import bpy
    from keyframes_bpy_helper import mixamo_style

    bpy.ops.wm.read_homefile(use_empty=True)
    obj = mixamo_style()
    if mode == "euler":
        for pb in obj.pose.bones:
            pb.rotation_mode = "XYZ"
    bpy.context.view_layer.objects.active = obj
    bpy.ops.wm.save_as_mainfile(filepath=out)
    print("RESULT:{}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
