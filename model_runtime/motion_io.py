# SPDX-License-Identifier: GPL-3.0-or-later
"""Motion files: generated takes as a plain .npz (no pickles), written atomically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import skeleton
from .atomic_file import write_atomically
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
    return write_atomically(path, lambda f: np.savez_compressed(f, **arrays))


def load_motion(path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}
    except (OSError, ValueError) as exc:
        raise S2AGInputError(f"{path} is not a readable motion file: {exc}") from None
