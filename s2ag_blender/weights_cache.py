# SPDX-License-Identifier: GPL-3.0-or-later
"""Loaded weights and engines, kept between runs (and between panel redraws).

Keyed by the file's path, size and modification time, so a re-exported file is read again.
No bpy here: the animate operator's worker thread may ask for an engine.
"""

from __future__ import annotations

import threading
from pathlib import Path

from ..model_runtime import backend
from ..model_runtime.checkpoint_import import load_any
from ..model_runtime.errors import S2AGInputError
from ..model_runtime.generate import BUNDLED_WEIGHTS, DEFAULT_MODEL

NO_BUNDLED_WEIGHTS = ("no trained weights are bundled in this build; choose a weights file (the "
                      "S2AG panel's Weights, or --weights on the command line): "
                      "the bundled models come with the project's full build "
                      "(s2ag-<version>-full.zip, CC BY-NC 4.0)")
NO_MODEL_LINE = "No S2AG model installed: choose a Weights file (the full build has one)"

_lock = threading.Lock()
_bundles: dict = {}   # key -> ModelBundle or the S2AGInputError it raised
_engines: dict = {}   # (key, engine choice) -> engine


def bundled_weights_installed(model: str = DEFAULT_MODEL) -> bool:
    """False in the platform build, which ships no model."""
    return BUNDLED_WEIGHTS[model].is_file()


def weights_file(chosen: str, model: str = DEFAULT_MODEL) -> Path:
    """The file to load: the chosen one (already made absolute), or the bundled `model`."""
    if chosen:
        return Path(chosen)
    if model not in BUNDLED_WEIGHTS:
        raise S2AGInputError(f"there is no bundled model '{model}'; choose one of "
                             f"{', '.join(BUNDLED_WEIGHTS)}")
    if not BUNDLED_WEIGHTS[model].is_file():
        raise S2AGInputError(NO_BUNDLED_WEIGHTS)
    return BUNDLED_WEIGHTS[model]


def _key(path: Path):
    try:
        stat = path.stat()
    except OSError:
        raise S2AGInputError(f"the weights file {path} does not exist; choose an existing "
                             "weights file in the S2AG panel (or clear the field to use the "
                             "bundled weights)") from None
    if not path.is_file():
        raise S2AGInputError(f"the weights path {path} is not a file; choose a .safetensors "
                             "file or the authors' checkpoint in the S2AG panel")
    return str(path.resolve()), stat.st_size, stat.st_mtime_ns


def bundle_for(path: Path):
    """(key, ModelBundle); a file that failed to load fails again without being re-read."""
    key = _key(path)
    with _lock:
        cached = _bundles.get(key)
    if cached is None:
        try:
            cached = load_any(path)
        except S2AGInputError as exc:
            cached = exc
        except Exception as exc:  # the importer meets arbitrary files: say so, never crash
            cached = S2AGInputError(f"cannot load the weights file {path}: {exc}; choose a "
                                    "weights file exported by S2AG or the authors' checkpoint")
        with _lock:
            _bundles[key] = cached
    if isinstance(cached, Exception):
        raise cached
    return key, cached


def engine_for(key, bundle, prefer: str = "auto"):
    with _lock:
        engine = _engines.get((key, prefer))
    if engine is None:
        engine = backend.load_engine(bundle.config, bundle.generator, prefer)
        with _lock:
            _engines[(key, prefer)] = engine
    return engine


def speaker_names(path_or_none, model: str = DEFAULT_MODEL) -> list[str] | None:
    """The style names stored in the weights, or None when they cannot be read (never raises:
    the panel's style picker calls this while drawing)."""
    try:
        path = weights_file(path_or_none or "", model)
        return list(bundle_for(path)[1].speakers)
    except S2AGInputError:
        return None


def clear() -> None:
    with _lock:
        _bundles.clear()
        _engines.clear()
