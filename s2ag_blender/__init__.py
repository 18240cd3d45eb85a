# SPDX-License-Identifier: GPL-3.0-or-later
"""The bpy layer of S2AG for Blender. Everything that imports bpy lives here.

It registers the add-on preferences (which say which inference engine the
runtime, ``model_runtime``, will use), the settings on ``scene.s2ag``, the
``s2ag.*`` operators and the S2AG tab of the 3D Viewport's sidebar. The work
itself is done by the bpy-free runtime; these modules only read and write
Blender data.
"""

import bpy

# `__package__` is "<root>.s2ag_blender": "bl_ext.<repo>.s2ag.s2ag_blender" inside Blender.
_SUFFIX = ".s2ag_blender"
ADDON_ID = __package__[: -len(_SUFFIX)] if __package__.endswith(_SUFFIX) else __package__


def runtime_engine_name() -> str:
    """The engine the runtime will run the network on: "torch", "numpy" or "unknown".

    Imported lazily, from the copy of ``model_runtime`` that sits beside this package.
    """
    try:
        from ..model_runtime import backend
    except ImportError:
        return "unknown"
    return str(backend.engine_name())


class S2AG_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    def draw(self, context):
        layout = self.layout
        try:
            engine = runtime_engine_name()
        except Exception as ex:  # a broken torch install must not break the preferences
            engine = f"unknown ({type(ex).__name__}: {ex})"
        layout.label(text=f"Inference engine: {engine}")
        if engine == "numpy":
            layout.label(text="torch is not importable here; the numpy engine runs the network")
        from ..model_runtime import blas_kernels
        if blas_kernels.last_line():   # what register() did to numpy's BLAS kernels
            layout.label(text=blas_kernels.last_line())


def _classes():
    from . import operators, panel, properties

    return (S2AG_AddonPreferences, *properties.classes, *operators.classes, *panel.classes)


_cli_handle = None


def cli_command(argv) -> int:
    """`blender -c s2ag ...`: the command line of cli.py."""
    from . import cli
    return cli.main(argv)


def _use_cpu_blas_kernels() -> None:
    """Before any worker thread exists: numpy's OpenBLAS may run its slowest kernels here."""
    from ..model_runtime import blas_kernels

    done = blas_kernels.use_cpu_kernels()
    if done:
        print(f"S2AG: {done}")


def register():
    global _cli_handle
    from . import properties

    _use_cpu_blas_kernels()
    for cls in _classes():
        bpy.utils.register_class(cls)
    properties.register_props()
    if hasattr(bpy.utils, "register_cli_command"):
        _cli_handle = bpy.utils.register_cli_command("s2ag", cli_command)


def unregister():
    global _cli_handle
    from . import operators, properties, weights_cache

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    operators.cancel_running()
    properties.unregister_props()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
    weights_cache.clear()
