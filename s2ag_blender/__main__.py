# SPDX-License-Identifier: GPL-3.0-or-later
"""`python -m s2ag_blender ...`: the extension's command line through the bpy module.

Run from the extension's folder (the repository, or where Blender installed the extension).
Python imports this folder as a top-level package, where its relative imports cannot reach
`model_runtime`, so the extension's root is loaded as the package `s2ag`, as Blender loads it
as `bl_ext.<repo>.s2ag`, and the add-on is registered in this process first.
"""

import contextlib
import importlib
import importlib.util
import os
import sys
from pathlib import Path

import bpy

PACKAGE = "s2ag"


def _extension_root():
    if __package__ and "." in __package__:       # run as <root>.s2ag_blender already
        return importlib.import_module(__package__.rsplit(".", 1)[0])
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        PACKAGE, root / "__init__.py", submodule_search_locations=[str(root)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module


def main() -> int:
    root = _extension_root()
    # An enabled S2AG extension in the user's profile has registered the settings already.
    if not hasattr(bpy.types.Scene, "s2ag"):
        root.register()
    cli = importlib.import_module(f"{root.__name__}.s2ag_blender.cli")
    return cli.main(sys.argv[1:])


def _exit_now(status: int) -> None:
    """End the process with the command's status, skipping Python's teardown: bpy 4.2 and 4.5
    as modules can crash there (exit status 139 after a finished run)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, OSError, ValueError):   # closed, or no reader
            stream.flush()
    os._exit(status)


if __name__ == "__main__":
    try:
        status = main()
    except SystemExit as exc:   # argparse's --help and bad options
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
        status = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    _exit_now(status)
