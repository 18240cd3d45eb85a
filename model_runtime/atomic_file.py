# SPDX-License-Identifier: GPL-3.0-or-later
"""Write a file whole or not at all: a temporary file beside it, renamed over it at the end."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import S2AGInputError


def write_atomically(path, write, *, text: bool = False, refuse_existing: bool = False) -> Path:
    """Call write(f) on a temporary file in `path`'s folder, then rename it onto `path`.

    A failure (or an interrupt) leaves `path` as it was and no temporary file behind. The file
    gets the permissions a plain open() would give (mkstemp's 0600 is meant for secrets).
    refuse_existing: fail, without replacing it, if `path` exists when the data is complete
    (it may have appeared while we were writing).
    """
    path = Path(path)
    # A shortened name in the temporary's: a name near the file system's limit still fits.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name[:64]}.", suffix=".partial")
    try:
        with os.fdopen(fd, "w" if text else "wb", **({"encoding": "utf-8", "newline": "\n"}
                                                      if text else {})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        if refuse_existing and path.exists():
            raise S2AGInputError(f"refusing to overwrite '{path}': the file exists")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
