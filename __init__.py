# SPDX-License-Identifier: GPL-3.0-or-later
"""S2AG for Blender: the extension's package entry.

Blender imports this folder as ``bl_ext.<repo>.s2ag``, so everything below it is
reached through relative imports only. The bpy layer is imported inside
``register()`` so that importing this package outside Blender (pytest treats the
repository folder as a package) never pulls in bpy.
"""


def register():
    from . import s2ag_blender

    s2ag_blender.register()


def unregister():
    from . import s2ag_blender

    s2ag_blender.unregister()
