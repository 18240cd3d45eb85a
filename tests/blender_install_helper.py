# SPDX-License-Identifier: GPL-3.0-or-later
"""Install the built extension zip into bpy, check it, uninstall it. Run by test_extension.py.

Run as ``python -I tests/blender_install_helper.py ZIP`` in a subprocess (bpy can be
imported only once per process) with BLENDER_USER_RESOURCES, BLENDER_USER_CONFIG and
BLENDER_USER_SCRIPTS pointed at temporary folders, so no real profile is touched.
``-I`` keeps the source tree off sys.path: everything must come from the installed copy.
Prints one JSON line, prefixed with RESULT:, that the test reads.
"""

import importlib
import json
import os
import sys

REPO = "user_default"
PKG_ID = "s2ag"
MODULE = f"bl_ext.{REPO}.{PKG_ID}"


class _FakeLayout:
    """Stands in for a UILayout so AddonPreferences.draw() can run headless."""

    def __init__(self):
        self.labels = []

    def label(self, text="", **_kw):
        self.labels.append(text)


def main(zip_path):
    import bpy

    result = {}
    prefs = bpy.context.preferences
    repo = next(r for r in prefs.extensions.repos if r.module == REPO)
    result["repo_directory"] = repo.directory

    # 1. Install from the file and enable it (no network: local files need no online access).
    ret = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo=REPO, enable_on_install=True
    )
    result["install"] = sorted(ret)
    result["enabled_after_install"] = MODULE in prefs.addons

    # 2. What got imported, and from where.
    addon = sys.modules[MODULE]
    result["addon_file"] = addon.__file__
    runtime = importlib.import_module(f"{MODULE}.model_runtime")
    result["model_runtime_file"] = runtime.__file__
    bpy_layer = importlib.import_module(f"{MODULE}.s2ag_blender")
    result["addon_id"] = bpy_layer.ADDON_ID
    result["engine"] = bpy_layer.runtime_engine_name()
    result["top_level_model_runtime_imported"] = "model_runtime" in sys.modules
    # What enabling did to numpy's BLAS kernels (blas_kernels.use_cpu_kernels at register).
    blas = importlib.import_module(f"{MODULE}.model_runtime.blas_kernels")
    result["blas_line"], result["blas_core"] = blas.last_line(), blas.current_core()
    # `blender -c s2ag` is registered on enable; the registered function is the command line.
    result["cli_registered"] = bpy_layer._cli_handle is not None
    result["cli_help_exit"] = bpy_layer.cli_command(["--help"])
    result["cli_bad_option_exit"] = bpy_layer.cli_command(["--no-such-option"])

    # 3. The preferences are registered under the add-on's id and draw.
    addon_prefs = prefs.addons[MODULE].preferences
    result["preferences_class"] = type(addon_prefs).__name__ if addon_prefs else None
    fake = _FakeLayout()
    type(addon_prefs).draw(type("Self", (), {"layout": fake})(), bpy.context)
    result["preferences_labels"] = fake.labels

    # 4. Uninstall (disables first) and check nothing is left.
    ret = bpy.ops.extensions.package_uninstall(repo_directory=repo.directory, pkg_id=PKG_ID)
    result["uninstall"] = sorted(ret)
    result["enabled_after_uninstall"] = MODULE in prefs.addons
    result["installed_dir_exists"] = os.path.exists(os.path.join(repo.directory, PKG_ID))
    result["preferences_class_still_registered"] = hasattr(bpy.types, "S2AG_AddonPreferences")
    result["cli_registered_after_uninstall"] = bpy_layer._cli_handle is not None

    print("RESULT:" + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
