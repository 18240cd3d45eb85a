# SPDX-License-Identifier: GPL-3.0-or-later
"""Install the built zip with Blender's installer and say where it went (test_cli.py).

    python -I tests/cli_install_driver.py ZIP
"""

import json
import os
import sys


def main(zip_path):
    import bpy

    repo = next(r for r in bpy.context.preferences.extensions.repos
                if r.module == "user_default")
    ret = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                   enable_on_install=True)
    installed = os.path.join(repo.directory, "s2ag")
    assert ret == {'FINISHED'} and os.path.isdir(installed), ret
    print("RESULT:" + json.dumps({"installed": installed}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
