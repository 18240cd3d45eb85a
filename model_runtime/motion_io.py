# SPDX-License-Identifier: GPL-3.0-or-later
"""Motion files: generated takes as a plain .npz (no pickles), written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from . import skeleton
from .errors import S2AGInputError
from .synthesis import Motion


def save_motion(path, motion: Motion, info: dict | None = None, overwrite: bool = False) -> Path:
    """K takes as bone directions and joint positions (TED and Blender frames), trimmed to
    the audio. Refuses to replace an existing file unless overwrite is set."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise S2AGInputError(f"{path} already exists; choose another name or allow overwriting")
    if not path.parent.is_dir():
        raise S2AGInputError(f"the folder {path.parent} does not exist; create it first")
    dir_vec = motion.trimmed()
    joints = skeleton.dir_vec_to_pose(dir_vec)
    arrays = {
        "dir_vec": dir_vec,
        "joints_ted": joints,
        "joints_blender": skeleton.ted_to_blender(joints),
        "fps": np.int64(motion.fps),
        "joint_names": np.array(skeleton.JOINT_NAMES),
        "convention": np.array(json.dumps(skeleton.convention())),
        "info": np.array(json.dumps(info or {})),
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_motion(path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}
    except (OSError, ValueError) as exc:
        raise S2AGInputError(f"{path} is not a readable motion file: {exc}") from None
