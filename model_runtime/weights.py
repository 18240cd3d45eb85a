# SPDX-License-Identifier: GPL-3.0-or-later
"""Model weights as plain data: the safetensors layout, read and written with numpy + json.

A weights file is never executed or unpickled. Layout (the safetensors format):

    8 bytes   little-endian uint64 N, the header length
    N bytes   UTF-8 JSON: {"<name>": {"dtype": "F32", "shape": [..], "data_offsets": [b, e]},
                           "__metadata__": {"s2ag": "<our metadata as one JSON string>"}}
    rest      the tensors' raw little-endian bytes; offsets are relative to this buffer,
              which they must cover exactly, without gaps or overlaps.

Tensors are stored as "generator/<key>" and "discriminator/<key>" with the reference's
state-dict keys minus the TCN aliases (see `config.tcn_aliases`).
"""

from __future__ import annotations

import json
import math
import mmap
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import ModelConfig, expected_shapes, tcn_aliases
from .atomic_file import write_atomically
from .errors import S2AGInputError, listed
from . import styles

FORMAT_NAME = "s2ag-weights"
FORMAT_VERSION = 1
METADATA_KEY = "s2ag"
PARTS = ("generator", "discriminator")
SUFFIX = ".safetensors"

# Safetensors itself refuses headers above 100 MB; ours are a few kB.
_MAX_HEADER_BYTES = 100 * 1024 * 1024

# safetensors dtype name -> little-endian numpy dtype. BF16 has no numpy type: read as uint16.
_DTYPES = {
    "F64": np.dtype("<f8"), "F32": np.dtype("<f4"), "F16": np.dtype("<f2"),
    "BF16": np.dtype("<u2"),
    "I64": np.dtype("<i8"), "I32": np.dtype("<i4"), "I16": np.dtype("<i2"),
    "I8": np.dtype("i1"), "U8": np.dtype("u1"), "BOOL": np.dtype("?"),
}
_HEADER_FIELDS = {"dtype", "shape", "data_offsets"}


@dataclass
class ModelBundle:
    """Everything the runtime needs to run one trained model."""

    config: ModelConfig
    generator: dict  # canonical key -> np.ndarray (float32; num_batches_tracked int64)
    discriminator: dict | None = None
    vocab: list = field(default_factory=list)  # word index -> word
    speakers: list = field(default_factory=list)  # speaker id -> style name
    mean_dir_vec: np.ndarray = None  # (pose_dim,) float32
    mean_pose: np.ndarray = None  # (pose_dim + 3,) float32
    skeleton: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- checks

def style_index(bundle: ModelBundle, style=None) -> int:
    """A speaker style of the weights by index, label, display name or style word
    (`styles.style_index`); None is the default, a neutral style. Anything else is an error
    that lists the styles there are: never a silent default."""
    return styles.style_index(bundle.speakers, style)


def _is_count_key(key: str) -> bool:
    return key.endswith("num_batches_tracked")


def _examples(keys, n: int = 4) -> str:
    return listed(sorted(keys), n)


def check_tensors(cfg: ModelConfig, tensors: dict, part: str) -> None:
    """Raise S2AGInputError unless `tensors` is exactly the canonical layout of `part`.

    Checks key set, shapes, dtype kind (float, or integer for num_batches_tracked) and
    that every float is finite. Shared by the loader and the checkpoint importer.
    """
    expected = expected_shapes(cfg, part)
    problems = []
    missing = set(expected) - set(tensors)
    unexpected = set(tensors) - set(expected)
    if missing:
        problems.append(f"missing {len(missing)} tensors ({_examples(missing)})")
    if unexpected:
        aliases = unexpected & set(tcn_aliases(cfg))
        hint = " (TCN aliases: drop them, they duplicate conv1/conv2)" if aliases else ""
        problems.append(f"unexpected tensors ({_examples(unexpected)}){hint}")
    wrong = [f"{k} is {tuple(np.shape(tensors[k]))}, expected {tuple(shape)}"
             for k, shape in expected.items()
             if k in tensors and tuple(np.shape(tensors[k])) != tuple(shape)]
    if wrong:
        problems.append(f"wrong shapes: {'; '.join(wrong[:4])}"
                        + (f" and {len(wrong) - 4} more" if len(wrong) > 4 else ""))
    if not problems:
        problems += _dtype_and_value_problems(tensors)
    if problems:
        raise S2AGInputError(
            f"{part} weights do not fit the model config (variant {cfg.variant!r}): "
            + "; ".join(problems)
        )


def _dtype_and_value_problems(tensors: dict) -> list:
    problems = []
    for key, value in sorted(tensors.items()):
        arr = np.asarray(value)
        want_int = _is_count_key(key)
        ok_kind = arr.dtype.kind in "iu" if want_int else arr.dtype.kind == "f"
        if not ok_kind:
            problems.append(f"{key} has dtype {arr.dtype}, expected "
                            f"{'an integer' if want_int else 'a float'} type")
        elif not want_int and not np.isfinite(arr).all():
            problems.append(f"{key} contains NaN or Inf values (the training diverged or "
                            "the file is damaged)")
        if len(problems) >= 4:
            break
    return problems


def _check_mean(name: str, values, length: int) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise S2AGInputError(f"{name} must be a list of {length} numbers") from None
    if arr.shape != (length,):
        raise S2AGInputError(f"{name} must hold {length} numbers, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise S2AGInputError(f"{name} contains NaN or Inf")
    return arr.astype(np.float32)


def _check_names(name: str, values, length: int, size_field: str) -> list:
    if not isinstance(values, (list, tuple)) or not all(isinstance(v, str) for v in values):
        raise S2AGInputError(f"{name} must be a list of strings")
    if len(values) != length:
        raise S2AGInputError(
            f"{name} has {len(values)} entries but the config says {size_field} = {length}"
        )
    return list(values)


def _check_bundle_fields(bundle: ModelBundle) -> None:
    cfg = bundle.config
    if not isinstance(cfg, ModelConfig):
        raise S2AGInputError("bundle.config must be a ModelConfig")
    check_tensors(cfg, bundle.generator, "generator")
    if bundle.discriminator is not None:
        check_tensors(cfg, bundle.discriminator, "discriminator")
    _check_names("vocab", bundle.vocab, cfg.n_words, "n_words")
    _check_names("speakers", bundle.speakers, cfg.n_speakers, "n_speakers")
    _check_mean("mean_dir_vec", bundle.mean_dir_vec, cfg.pose_dim)
    _check_mean("mean_pose", bundle.mean_pose, cfg.pose_dim + 3)
    for name in ("skeleton", "provenance"):
        if not isinstance(getattr(bundle, name), dict):
            raise S2AGInputError(f"{name} must be a dict")


# --------------------------------------------------------------------------- writing

def _metadata_of(bundle: ModelBundle) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "config": bundle.config.to_dict(),
        "vocab": list(bundle.vocab),
        "speakers": list(bundle.speakers),
        "skeleton": bundle.skeleton,
        "mean_dir_vec": [float(v) for v in np.asarray(bundle.mean_dir_vec).ravel()],
        "mean_pose": [float(v) for v in np.asarray(bundle.mean_pose).ravel()],
        "provenance": bundle.provenance,
    }


def _storable(key: str, value) -> tuple[str, np.ndarray]:
    """Our files hold float32 weights and int64 counters, little-endian and contiguous.

    (np.asarray with order="C", because np.ascontiguousarray turns 0-d counters into 1-d.)
    """
    arr = np.asarray(value)
    if _is_count_key(key):
        return "I64", np.asarray(arr, dtype="<i8", order="C")
    return "F32", np.asarray(arr, dtype="<f4", order="C")


def _build_header(tensors: dict, metadata: dict) -> tuple[bytes, list]:
    # Wider dtypes first keeps every tensor aligned to its item size (as safetensors does).
    order = sorted(tensors, key=lambda k: (-tensors[k][1].dtype.itemsize, k))
    header, offset = {}, 0
    for name in order:
        dtype_name, arr = tensors[name]
        header[name] = {"dtype": dtype_name, "shape": list(arr.shape),
                        "data_offsets": [offset, offset + arr.nbytes]}
        offset += arr.nbytes
    header["__metadata__"] = {METADATA_KEY: json.dumps(metadata, allow_nan=False)}
    raw = json.dumps(header, allow_nan=False).encode("utf-8")
    raw += b" " * (-len(raw) % 8)  # pad so the data buffer starts 8-byte aligned
    return raw, [tensors[name][1] for name in order]


def write_safetensors(path, tensors: dict, metadata: dict, overwrite: bool = False) -> Path:
    """Write name -> array (+ our metadata) atomically: temp file in the folder, then rename.

    Floats are stored as F32 and `*num_batches_tracked` counters as I64.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise S2AGInputError(
            f"refusing to overwrite '{path}': the file exists; choose another name or "
            "pass overwrite=True"
        )
    if not path.parent.is_dir():
        raise S2AGInputError(f"cannot save '{path}': the folder {path.parent} does not exist")
    stored = {name: _storable(name.split("/", 1)[-1], arr) for name, arr in tensors.items()}
    try:
        header, arrays = _build_header(stored, metadata)
    except (TypeError, ValueError) as exc:
        raise S2AGInputError(f"cannot save '{path}': metadata is not plain JSON ({exc})") from None

    def write(f):
        f.write(struct.pack("<Q", len(header)))
        f.write(header)
        for arr in arrays:
            f.write(arr.data)

    return write_atomically(path, write, refuse_existing=not overwrite)


def save_bundle(bundle: ModelBundle, path, overwrite: bool = False) -> Path:
    """Validate `bundle` and write it as one safetensors file; never leaves a partial file."""
    _check_bundle_fields(bundle)
    tensors = {f"generator/{k}": v for k, v in bundle.generator.items()}
    for k, v in (bundle.discriminator or {}).items():
        tensors[f"discriminator/{k}"] = v
    return write_safetensors(path, tensors, _metadata_of(bundle), overwrite=overwrite)


# --------------------------------------------------------------------------- reading

def _fail(path, problem: str, advice: str = "") -> S2AGInputError:
    tail = f"; {advice}" if advice else ""
    return S2AGInputError(f"cannot load weights file '{path}': {problem}{tail}")


_DAMAGED = "the file is damaged; download or export it again"
_NOT_OURS = ("a weights file starts with an 8-byte header length and a JSON header; "
             "torch checkpoints (.pt/.pth/.bin) must be imported first")


def _read_header(path, f, file_size: int) -> tuple[dict, int]:
    """Return (header dict, offset of the data buffer)."""
    if file_size < 8:
        raise _fail(path, f"it is only {file_size} bytes long, not a weights file", _NOT_OURS)
    (header_len,) = struct.unpack("<Q", f.read(8))
    if header_len > file_size - 8 or header_len > _MAX_HEADER_BYTES or header_len < 2:
        raise _fail(path, f"not a weights file, or a truncated one (its header length "
                    f"{header_len} does not fit a {file_size}-byte file)", _NOT_OURS)
    raw = f.read(header_len)
    if not raw.lstrip().startswith(b"{"):
        raise _fail(path, "not a weights file (no JSON header)", _NOT_OURS)
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(path, f"not a weights file (the header is not valid JSON: {exc})",
                    _DAMAGED) from None
    if not isinstance(header, dict):
        raise _fail(path, "not a weights file (the header is not a JSON object)", _DAMAGED)
    return header, 8 + header_len


def _parse_entry(path, name: str, entry) -> tuple:
    if not isinstance(entry, dict) or set(entry) != _HEADER_FIELDS:
        raise _fail(path, f"tensor {name!r} has a malformed header entry", _DAMAGED)
    dtype_name, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
    if dtype_name not in _DTYPES:
        raise _fail(path, f"tensor {name!r} has unknown dtype {dtype_name!r} (known: "
                    f"{', '.join(_DTYPES)})", "the file was written by another tool")
    well_formed = (isinstance(shape, list) and isinstance(offsets, list) and len(offsets) == 2
                   and all(_is_size(v) for v in [*shape, *offsets]))
    if not well_formed or offsets[0] > offsets[1]:
        raise _fail(path, f"tensor {name!r} has a malformed shape or data_offsets", _DAMAGED)
    nbytes = math.prod(shape) * _DTYPES[dtype_name].itemsize
    if offsets[1] - offsets[0] != nbytes:
        raise _fail(path, f"tensor {name!r} has shape {shape} ({dtype_name}) = {nbytes} bytes "
                    f"but data_offsets span {offsets[1] - offsets[0]} bytes "
                    "(shape/byte-count mismatch)", _DAMAGED)
    return name, dtype_name, tuple(shape), offsets[0], offsets[1]


def _is_size(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _check_offsets(path, entries: list, data_size: int) -> None:
    """Tensors must tile the data buffer exactly, in order: no overlaps, gaps or overrun."""
    ordered = sorted(entries, key=lambda e: (e[3], e[4]))
    ends = [0] + [e[4] for e in ordered]
    for (name, _, _, begin, _), end in zip(ordered, ends):
        if begin < end:
            raise _fail(path, f"tensor {name!r} overlaps the previous tensor (out-of-order or "
                        "overlapping data_offsets)", _DAMAGED)
    for (name, _, _, begin, _), end in zip(ordered, ends):
        if begin > end:
            raise _fail(path, f"there is a gap before tensor {name!r} (data_offsets do not "
                        "tile the data)", _DAMAGED)
    end = ends[-1]
    if end > data_size:
        raise _fail(path, f"the file is truncated: the tensors need {end} data bytes but only "
                    f"{data_size} are present", "download or export it again")
    if end < data_size:
        raise _fail(path, f"{data_size - end} stray bytes follow the last tensor", _DAMAGED)


def _copy_tensor(buf, data_start: int, dtype_name: str, shape: tuple, begin: int) -> np.ndarray:
    """A writable native copy: floats as float32, integers as int64."""
    src = _DTYPES[dtype_name]
    count = math.prod(shape)
    if count == 0:
        raw = np.zeros(0, src)
    else:
        raw = np.frombuffer(buf, dtype=src, count=count, offset=data_start + begin)
    if dtype_name == "BF16":  # bfloat16 is the upper half of a float32
        out = (raw.astype(np.uint32) << 16).view(np.float32)
    elif src.kind == "f":
        out = raw.astype(np.float32)
    elif src.kind in "iu":
        out = raw.astype(np.int64)
    else:
        out = raw.astype(bool)
    return out.reshape(shape)


def read_safetensors(path) -> tuple[dict, dict]:
    """Read any safetensors file: (name -> array copy, __metadata__ dict of str -> str)."""
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "no such file" if not path.exists() else "it is not a file",
                    "check the path in the add-on preferences")
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        header, data_start = _read_header(path, f, size)
        metadata = header.pop("__metadata__", {})
        if not isinstance(metadata, dict) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in metadata.items()):
            raise _fail(path, "__metadata__ must map strings to strings", _DAMAGED)
        entries = [_parse_entry(path, name, entry) for name, entry in header.items()]
        _check_offsets(path, entries, size - data_start)
        tensors = {}
        if entries and size > data_start:
            buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            try:
                for name, dtype_name, shape, begin, _ in entries:
                    tensors[name] = _copy_tensor(buf, data_start, dtype_name, shape, begin)
            finally:
                _close_quietly(buf)
        else:
            tensors = {e[0]: np.zeros(e[2], _DTYPES[e[1]]) for e in entries}
    return tensors, metadata


def _close_quietly(buf: mmap.mmap) -> None:
    try:
        buf.close()
    except BufferError:  # a view survived in a traceback; the map closes when it is freed
        pass


def _parse_metadata(path, metadata: dict) -> dict:
    if METADATA_KEY not in metadata:
        raise _fail(path, "a safetensors file without S2AG metadata (vocabulary, config, "
                    "skeleton)", "export it with this add-on or import the original checkpoint")
    try:
        meta = json.loads(metadata[METADATA_KEY])
    except json.JSONDecodeError as exc:
        raise _fail(path, f"its S2AG metadata is not valid JSON ({exc})", _DAMAGED) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise _fail(path, f"its metadata does not say format {FORMAT_NAME!r}", _DAMAGED)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and not isinstance(version, bool) and version > 1
        raise _fail(path, f"unknown format_version {version!r} (this add-on reads version "
                    f"{FORMAT_VERSION})", "update the add-on" if newer else _DAMAGED)
    return meta


def _split_parts(path, tensors: dict) -> dict:
    parts = {p: {} for p in PARTS}
    for name, arr in tensors.items():
        part, _, key = name.partition("/")
        if part not in parts or not key:
            raise _fail(path, f"unexpected tensor {name!r} (names must start with "
                        "'generator/' or 'discriminator/')", _DAMAGED)
        parts[part][key] = arr
    return parts


def _bundle_from(path, meta: dict, parts: dict) -> ModelBundle:
    cfg = ModelConfig.from_dict(meta.get("config"))
    check_tensors(cfg, parts["generator"], "generator")
    disc = parts["discriminator"] or None
    if disc is not None:
        check_tensors(cfg, disc, "discriminator")
    for name in ("skeleton", "provenance"):
        if not isinstance(meta.get(name), dict):
            raise S2AGInputError(f"{name} must be a JSON object")
    return ModelBundle(
        config=cfg,
        generator=parts["generator"],
        discriminator=disc,
        vocab=_check_names("vocab", meta.get("vocab"), cfg.n_words, "n_words"),
        speakers=_check_names("speakers", meta.get("speakers"), cfg.n_speakers, "n_speakers"),
        mean_dir_vec=_check_mean("mean_dir_vec", meta.get("mean_dir_vec"), cfg.pose_dim),
        mean_pose=_check_mean("mean_pose", meta.get("mean_pose"), cfg.pose_dim + 3),
        skeleton=meta["skeleton"],
        provenance=meta["provenance"],
    )


def load_bundle(path) -> ModelBundle:
    """Read and fully validate a weights file; S2AGInputError names the file and the problem."""
    tensors, metadata = read_safetensors(path)
    meta = _parse_metadata(path, metadata)
    parts = _split_parts(path, tensors)
    try:
        return _bundle_from(path, meta, parts)
    except S2AGInputError as exc:
        raise _fail(path, str(exc), "the file does not match its own config; export it "
                    "again") from None
