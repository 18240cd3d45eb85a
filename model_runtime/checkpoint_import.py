# SPDX-License-Identifier: GPL-3.0-or-later
"""Import the authors' torch checkpoints as data: no torch, and nothing in the file is run.

A torch checkpoint is a pickle, and a pickle is a program. We read it with a restricted
unpickler whose `find_class` hands out only inert stand-ins (attribute holders, dtype
markers, our own numpy rebuild functions) for the few names those files use; any other
name (os.system, builtins.eval, ...) stops the load before anything runs. Tensor bytes
are read from the zip member or the legacy stream as numpy arrays.

Checkpoint layouts (read in the authors' code, not executed):
- S2AG `processor_v2.py`: {'gen_model_dict': state_dict, 'dis_model_dict': state_dict}; the
  vocabulary (`utils.vocab.Vocab`, vocab_cache.pkl) and the speaker model
  (`<lmdb_dir>_s2ag_speaker_model.pkl`) are separate plain pickles.
- GTC `scripts/train.py`: {'args', 'epoch', 'lang_model' (model.vocab.Vocab),
  'speaker_model' (Vocab or None), 'pose_dim', 'gen_dict', 'dis_dict'}.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import math
import pickle
import re
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .config import ModelConfig, tcn_aliases
from .errors import S2AGInputError
from .skeleton import TED_MEAN_DIR_VEC, TED_MEAN_POSE, convention
from .weights import SUFFIX, ModelBundle, check_tensors, load_bundle

# torch's legacy (pre-zip) stream starts with this pickled number, then 1001.
_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
_LEGACY_PROTOCOL = 1001
_ZIP_SIGNATURE = b"PK\x03\x04"
_MAX_DEPTH = 64  # nesting a real checkpoint never gets near
_MAX_PICKLE_BYTES = 1 << 30  # the object pickle of a zip checkpoint; tensors live outside it


def _source_error(source, problem: str, advice: str = "") -> S2AGInputError:
    tail = f"; {advice}" if advice else ""
    return S2AGInputError(f"cannot import '{source}': {problem}{tail}")


# --------------------------------------------------------------------------- inert stand-ins

class _Inert:
    """Base of our markers: pickle BUILD on them is refused instead of setting attributes."""

    __slots__ = ()

    def __setstate__(self, state):
        raise S2AGInputError("the pickle tries to set state on a type marker")


class _StorageType(_Inert):
    """Stands for torch.FloatStorage & co.: only the element dtype matters to us."""

    __slots__ = ("name", "dtype", "bfloat16")

    def __init__(self, name: str, dtype: str, bfloat16: bool = False):
        self.name, self.dtype, self.bfloat16 = name, np.dtype(dtype), bfloat16


_STORAGE_TYPES = {
    name: _StorageType(name, dtype, bfloat16=(name == "BFloat16Storage"))
    for name, dtype in {
        "FloatStorage": "<f4", "DoubleStorage": "<f8", "HalfStorage": "<f2",
        "BFloat16Storage": "<u2", "LongStorage": "<i8", "IntStorage": "<i4",
        "ShortStorage": "<i2", "CharStorage": "i1", "ByteStorage": "u1", "BoolStorage": "?",
        "UntypedStorage": "u1",
    }.items()
}


class _SafeCallable(_Inert):
    """Wraps each whitelisted function, so BUILD cannot reach the function's attributes."""

    __slots__ = ("qualname", "func")

    def __init__(self, qualname: str, func):
        self.qualname, self.func = qualname, func

    def __call__(self, *args):
        return self.func(*args)


class _Holder:
    """Plain attribute holder for argparse.Namespace and the repos' Vocab class.

    No instance __dict__ (slots), a state that must be a dict of ordinary names, and no
    behaviour: whatever the pickle sets here is only data for us to read.
    """

    __slots__ = ("attrs",)
    origin = "object"

    def __new__(cls, *args, **kwargs):
        obj = super().__new__(cls)
        obj.attrs = {}
        return obj

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state)
            state = {**(state[0] or {}), **(state[1] or {})}
        if not isinstance(state, dict) or not all(
                isinstance(k, str) and not k.startswith("__") for k in state):
            raise S2AGInputError(f"the pickled {self.origin} has a malformed state")
        self.attrs.update(state)


class _Namespace(_Holder):
    __slots__ = ()
    origin = "argparse.Namespace"


class _Vocab(_Holder):
    __slots__ = ()
    origin = "Vocab"


class _StateDict(dict):
    """collections.OrderedDict; the state torch attaches (`_metadata`) is dropped."""

    __slots__ = ()

    def __setstate__(self, state):
        pass


# --------------------------------------------------------------------------- numpy rebuild

_NUMPY_DTYPE_SPEC = re.compile(r"[<>|=]?(f2|f4|f8|i1|i2|i4|i8|u1|u2|u4|u8|b1)")


class _NdarrayType(_Inert):
    __slots__ = ()


_NDARRAY = _NdarrayType()


class _Dtype:
    """numpy.dtype(spec) for plain numeric specs; its pickled state may set the byte order."""

    __slots__ = ("dtype",)

    def __init__(self, spec, align=False, copy=True):
        if not isinstance(spec, str) or not _NUMPY_DTYPE_SPEC.fullmatch(spec):
            raise S2AGInputError(f"the pickle holds a numpy array of dtype {spec!r}; only "
                                 "plain numeric arrays are accepted")
        self.dtype = np.dtype(spec)

    def __setstate__(self, state):
        if not (isinstance(state, tuple) and len(state) >= 5 and state[1] in "<>|="
                and state[2] is None and state[3] is None and state[4] is None):
            raise S2AGInputError("the pickle holds a structured or malformed numpy dtype")
        if state[1] in "<>":
            self.dtype = self.dtype.newbyteorder(state[1])


def _array_from_bytes(raw, dtype, shape, fortran: bool) -> np.ndarray:
    if not isinstance(dtype, _Dtype):
        raise S2AGInputError("the pickle holds a numpy array without a plain dtype")
    if not isinstance(raw, (bytes, bytearray)):
        raise S2AGInputError("the pickle holds a numpy array of Python objects")
    if not (isinstance(shape, tuple) and all(_is_count(n) for n in shape)):
        raise S2AGInputError("the pickle holds a numpy array with a malformed shape")
    count = math.prod(shape)
    if len(raw) != count * dtype.dtype.itemsize:
        raise S2AGInputError("the pickle holds a numpy array whose bytes do not fit its shape")
    flat = np.frombuffer(raw, dtype=dtype.dtype, count=count)
    return flat.reshape(shape, order="F" if fortran else "C").copy()


class _ArrayBuilder:
    """numpy.core.multiarray._reconstruct(...) result; BUILD fills in the array."""

    __slots__ = ("array",)

    def __init__(self):
        self.array = None

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 5:
            state = state[1:]  # drop the format version
        if not (isinstance(state, tuple) and len(state) == 4):
            raise S2AGInputError("the pickle holds a malformed numpy array")
        shape, dtype, fortran, raw = state
        self.array = _array_from_bytes(raw, dtype, shape, bool(fortran))


def _numpy_reconstruct(subtype, shape=(0,), typecode=b"b"):
    if subtype is not _NDARRAY:
        raise S2AGInputError("the pickle asks for a numpy array subclass")
    return _ArrayBuilder()


def _numpy_frombuffer(buf, dtype, shape, order="C"):
    if isinstance(buf, memoryview):
        buf = buf.tobytes()
    return _array_from_bytes(buf, dtype, tuple(shape), order == "F")


def _numpy_scalar(dtype, data=None):
    if not isinstance(dtype, _Dtype) or not isinstance(data, bytes):
        raise S2AGInputError("the pickle holds a numpy scalar that is not plain numeric")
    if len(data) != dtype.dtype.itemsize:
        raise S2AGInputError("the pickle holds a malformed numpy scalar")
    return np.frombuffer(data, dtype=dtype.dtype, count=1)[0]


def _latin1_bytes(text="", encoding="latin1"):
    """_codecs.encode as pickle protocol 2 uses it: bytes written as latin-1 text."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise S2AGInputError("the pickle calls _codecs.encode in a way bytes never need")
    return text.encode("latin-1")


def _empty_bytes(*args):
    if args:  # bytes(n) would allocate n bytes; protocol 2 only writes bytes() for b""
        raise S2AGInputError("the pickle calls bytes() with arguments")
    return b""


# --------------------------------------------------------------------------- torch rebuild

def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


class _StorageRef(_Inert):
    """A persistent id of a torch storage: which bytes, read as which dtype."""

    __slots__ = ("key", "stype", "numel", "view")

    def __init__(self, key, stype, numel, view=None):
        self.key, self.stype, self.numel, self.view = key, stype, numel, view


class _PendingTensor(_Inert):
    """A tensor whose storage bytes are read after the pickle (they may follow it)."""

    __slots__ = ("storage", "offset", "size", "stride")

    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride


def _rebuild_tensor(storage, storage_offset, size, stride, *_ignored):
    """torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)."""
    size, stride = tuple(size), tuple(stride)
    if not (isinstance(storage, _StorageRef) and _is_count(storage_offset)
            and len(size) == len(stride) and all(map(_is_count, size + stride))):
        raise S2AGInputError("the pickle holds a malformed tensor")
    return _PendingTensor(storage, storage_offset, size, stride)


def _rebuild_parameter(data, *_ignored):
    if not isinstance(data, _PendingTensor):
        raise S2AGInputError("the pickle holds a malformed parameter")
    return data


_STORAGE_MODULES = ("torch", "torch.storage", "torch.cuda")
_ALLOWED_CALLABLES = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("numpy.core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy.core.numeric", "_frombuffer"): _numpy_frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _numpy_frombuffer,
    ("numpy.core.multiarray", "scalar"): _numpy_scalar,
    ("numpy._core.multiarray", "scalar"): _numpy_scalar,
    ("_codecs", "encode"): _latin1_bytes,
    ("builtins", "bytes"): _empty_bytes,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
}
_ALLOWED_TYPES = {
    ("collections", "OrderedDict"): _StateDict,
    ("argparse", "Namespace"): _Namespace,
    ("configargparse", "Namespace"): _Namespace,
    ("utils.vocab", "Vocab"): _Vocab,  # S2AG
    ("model.vocab", "Vocab"): _Vocab,  # GTC (run from scripts/)
    ("numpy", "dtype"): _Dtype,
}
_ALLOWED_OBJECTS = {("numpy", "ndarray"): _NDARRAY}
_ALLOWED_OBJECTS.update({(m, name): st for m in _STORAGE_MODULES
                         for name, st in _STORAGE_TYPES.items()})
# Protocol 2 pickles spell some modules the Python 2 way.
_PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}


class _RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only whitelisted names, to inert stand-ins."""

    def __init__(self, file, source, storages=None):
        super().__init__(file)
        self._source = source
        self._storages = storages  # dict key -> first _StorageRef, or None: plain pickle

    def find_class(self, module, name):
        module = _PY2_MODULES.get(module, module)
        key = (module, name)
        if key in _ALLOWED_CALLABLES:
            return _SafeCallable(f"{module}.{name}", _ALLOWED_CALLABLES[key])
        found = _ALLOWED_TYPES.get(key, _ALLOWED_OBJECTS.get(key))
        if found is None:
            raise S2AGInputError(
                f"refusing to load '{self._source}': it asks to run {module}.{name}, which a "
                "weights file never needs (the file may be malicious; do not open it with "
                "torch.load either)"
            )
        return found

    def persistent_load(self, pid):
        if self._storages is None:
            raise S2AGInputError(f"'{self._source}' refers to external storage; it is not a "
                                 "plain pickle")
        ok = (isinstance(pid, tuple) and len(pid) in (5, 6) and pid[0] == "storage"
              and isinstance(pid[1], _StorageType) and isinstance(pid[2], str)
              and re.fullmatch(r"[0-9A-Za-z_]+", pid[2]) and _is_count(pid[4]))
        if not ok:
            raise S2AGInputError(f"'{self._source}' has a malformed storage reference")
        view = pid[5] if len(pid) == 6 else None
        if view is not None and not (isinstance(view, tuple) and len(view) == 3
                                     and _is_count(view[1]) and _is_count(view[2])):
            raise S2AGInputError(f"'{self._source}' has a malformed storage view")
        ref = _StorageRef(pid[2], pid[1], pid[4], None if view is None else view[1:])
        self._storages.setdefault(ref.key, ref)
        return ref


_UNPICKLING_ERRORS = (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
                      KeyError, IndexError, struct.error, OverflowError, MemoryError,
                      RecursionError, UnicodeDecodeError, ImportError)


def _unpickle(stream, source, storages=None):
    try:
        return _RestrictedUnpickler(stream, source, storages).load()
    except S2AGInputError as exc:
        if str(exc).startswith(("refusing to load", "cannot import")):
            raise
        raise _source_error(source, str(exc)) from None
    except _UNPICKLING_ERRORS as exc:
        raise _source_error(source, f"not a readable torch checkpoint or pickle "
                            f"({type(exc).__name__}: {exc})",
                            "save it again with torch.save") from None


# --------------------------------------------------------------------------- reading files

def _storage_array(source, ref: _StorageRef, raw: dict, byteorder: str) -> np.ndarray:
    """The 1-D array of one storage (the whole root storage, or a legacy view of it)."""
    data = raw.get(ref.key)
    if data is None:
        raise _source_error(source, f"storage {ref.key} is missing", "the file is damaged")
    dtype = ref.stype.dtype.newbyteorder(byteorder) if ref.stype.dtype.itemsize > 1 \
        else ref.stype.dtype
    if len(data) % dtype.itemsize:
        raise _source_error(source, f"storage {ref.key} has a partial element",
                            "the file is damaged")
    arr = np.frombuffer(data, dtype=dtype)
    if ref.view is not None:
        offset, size = ref.view
        if offset + size > arr.size:
            raise _source_error(source, f"storage view {ref.key} runs past its storage")
        arr = arr[offset:offset + size]
    return arr


def _materialize(source, t: _PendingTensor, raw: dict, byteorder: str) -> np.ndarray:
    storage = _storage_array(source, t.storage, raw, byteorder)
    count = math.prod(t.size)
    if count > storage.size:  # only overlapping strides could do that: a memory bomb
        raise _source_error(source, f"a tensor of shape {t.size} has more elements than its "
                            "storage", "the file is damaged or malicious")
    if count:
        last = t.offset + sum((n - 1) * s for n, s in zip(t.size, t.stride))
        if last >= storage.size:
            raise _source_error(source, f"a tensor of shape {t.size} runs past the end of "
                                f"storage {t.storage.key}", "the file is truncated or damaged")
        view = np.lib.stride_tricks.as_strided(
            storage[t.offset:], shape=t.size,
            strides=[s * storage.itemsize for s in t.stride], writeable=False)
    else:
        view = np.zeros(t.size, storage.dtype)
    if t.storage.stype.bfloat16:
        return (view.astype(np.uint32) << 16).view(np.float32)
    return np.array(view, dtype=view.dtype.newbyteorder("="))


def _plain(obj, resolve, memo: dict, depth: int = 0):
    """Replace pending tensors and numpy builders by arrays, everywhere in the tree."""
    if depth > _MAX_DEPTH:
        raise S2AGInputError("the pickle nests deeper than any checkpoint does")
    if isinstance(obj, _PendingTensor):
        return resolve(obj)
    if isinstance(obj, _ArrayBuilder):
        if obj.array is None:
            raise S2AGInputError("the pickle holds an incomplete numpy array")
        return obj.array
    if id(obj) in memo:
        return memo[id(obj)]
    if isinstance(obj, dict):
        out = memo[id(obj)] = {}
        out.update((k, _plain(v, resolve, memo, depth + 1)) for k, v in obj.items())
        return out
    if isinstance(obj, list):
        out = memo[id(obj)] = []
        out.extend(_plain(v, resolve, memo, depth + 1) for v in obj)
        return out
    if isinstance(obj, tuple):
        return tuple(_plain(v, resolve, memo, depth + 1) for v in obj)
    if isinstance(obj, _Holder):
        memo[id(obj)] = obj
        obj.attrs = {k: _plain(v, resolve, memo, depth + 1) for k, v in obj.attrs.items()}
        return obj
    return obj


def _finish(source, obj, raw: dict, byteorder: str):
    try:
        return _plain(obj, lambda t: _materialize(source, t, raw, byteorder), {})
    except S2AGInputError as exc:
        if str(exc).startswith("cannot import"):
            raise
        raise _source_error(source, str(exc)) from None


def _zip_prefix(source, names: list) -> str:
    pickles = [n for n in names if n.endswith("data.pkl") and n.count("/") == 1]
    if len(pickles) != 1:
        raise _source_error(source, "a zip archive, but not a torch checkpoint (no "
                            "<name>/data.pkl)", "save the model with torch.save")
    return pickles[0][: -len("data.pkl")]


def _read_zip_checkpoint(source, path: Path):
    try:
        with zipfile.ZipFile(path) as archive:
            prefix = _zip_prefix(source, archive.namelist())
            if archive.getinfo(prefix + "data.pkl").file_size > _MAX_PICKLE_BYTES:
                raise _source_error(source, "its data.pkl is implausibly large")
            storages: dict = {}
            obj = _unpickle(io.BytesIO(archive.read(prefix + "data.pkl")), source, storages)
            byteorder = _zip_byteorder(archive, prefix)
            raw = {key: _zip_storage(source, archive, prefix, ref) for key, ref in storages.items()}
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, NotImplementedError, EOFError,
            OSError) as exc:
        raise _source_error(source, f"the zip archive is truncated or damaged ({exc})",
                            "download or save it again") from None
    return _finish(source, obj, raw, byteorder)


def _zip_byteorder(archive: zipfile.ZipFile, prefix: str) -> str:
    try:
        order = archive.read(prefix + "byteorder").decode("ascii").strip()
    except KeyError:
        return "<"  # files from before torch recorded it are little-endian
    return ">" if order == "big" else "<"


def _zip_storage(source, archive: zipfile.ZipFile, prefix: str, ref: _StorageRef) -> bytes:
    name = f"{prefix}data/{ref.key}"
    try:
        info = archive.getinfo(name)
    except KeyError:
        raise _source_error(source, f"storage {name} is missing", "the file is damaged") from None
    need = ref.numel * ref.stype.dtype.itemsize
    if info.file_size != need:  # checked before reading: no zip bombs
        raise _source_error(source, f"storage {name} has {info.file_size} bytes, expected "
                            f"{need}", "the file is damaged")
    return archive.read(name)


def _read_legacy_checkpoint(source, path: Path):
    data = path.read_bytes()
    stream = io.BytesIO(data)
    magic = _unpickle(stream, source)
    if magic != _LEGACY_MAGIC:
        raise _source_error(source, "not a torch checkpoint (a plain pickle or another format)",
                            "a torch.save file or one of our .safetensors files is needed")
    if _unpickle(stream, source) != _LEGACY_PROTOCOL:
        raise _source_error(source, "an unsupported legacy torch format version")
    info = _unpickle(stream, source)
    byteorder = "<" if not isinstance(info, dict) or info.get("little_endian", True) else ">"
    storages: dict = {}
    obj = _unpickle(stream, source, storages)
    keys = _unpickle(stream, source)
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise _source_error(source, "the legacy storage list is malformed", "the file is damaged")
    raw = _legacy_storages(source, memoryview(data), stream.tell(), keys, storages)
    return _finish(source, obj, raw, byteorder)


def _legacy_storages(source, data: memoryview, pos: int, keys: list, refs: dict) -> dict:
    """After the pickles: per storage key an int64 element count, then the raw elements."""
    raw = {}
    for key in keys:
        if key not in refs:
            raise _source_error(source, f"storage {key} is listed but never used",
                                "the file is damaged")
        if pos + 8 > len(data):
            raise _source_error(source, "the file is truncated (storage data missing)",
                                "download or save it again")
        (numel,) = struct.unpack_from("<q", data, pos)
        nbytes = numel * refs[key].stype.dtype.itemsize
        if numel < 0 or pos + 8 + nbytes > len(data):
            raise _source_error(source, f"the file is truncated (storage {key} needs "
                                f"{nbytes} bytes)", "download or save it again")
        raw[key] = data[pos + 8: pos + 8 + nbytes]
        pos += 8 + nbytes
    return raw


def read_torch_file(path):
    """Read a torch.save file (zip or legacy) into dicts, lists, numpy arrays and holders.

    Holders (argparse.Namespace, Vocab) come back as objects with an `.attrs` dict.
    """
    path = Path(path)
    if not path.is_file():
        raise _source_error(path, "no such file" if not path.exists() else "not a file",
                            "check the path")
    with open(path, "rb") as f:
        head = f.read(4)
    if head == _ZIP_SIGNATURE:
        return _read_zip_checkpoint(path, path)
    return _read_legacy_checkpoint(path, path)


def read_pickle_file(path):
    """Read a plain pickle (e.g. S2AG's vocab_cache.pkl) with the same restrictions."""
    path = Path(path)
    if not path.is_file():
        raise _source_error(path, "no such file", "check the path")
    with open(path, "rb") as f:
        obj = _unpickle(f, path)
    return _finish(path, obj, {}, "<")


# --------------------------------------------------------------------------- state dicts

def _canonical_tensors(source, state, part: str) -> dict:
    """Check a raw state dict and normalise dtypes and the few key spellings that differ."""
    if not isinstance(state, dict) or not state:
        raise _source_error(source, f"the {part} weights are not a state dict")
    if not all(isinstance(k, str) and isinstance(v, np.ndarray) for k, v in state.items()):
        raise _source_error(source, f"the {part} state dict holds entries that are not tensors")
    if all(k.startswith("module.") for k in state):  # saved from nn.DataParallel
        state = {k[len("module."):]: v for k, v in state.items()}
    out = {}
    for key, value in state.items():
        key = key.replace("speaker_logvar.", "speaker_log_var.")  # GTC spelling
        if key.endswith("num_batches_tracked"):
            out[key] = value.astype(np.int64)
        elif value.dtype.kind == "f":
            out[key] = value.astype(np.float32)
        else:
            raise _source_error(source, f"{part} tensor {key} has dtype {value.dtype}")
    return out


def _drop_aliases(source, tensors: dict, cfg: ModelConfig) -> dict:
    """The TCN keeps conv1/conv2 also as net.0/net.4; keep one copy, and check they agree."""
    out = dict(tensors)
    for alias, canon in tcn_aliases(cfg).items():
        if alias not in out:
            continue
        value = out.pop(alias)
        if canon not in out:
            out[canon] = value
        elif out[canon].shape != value.shape or not np.array_equal(out[canon], value):
            raise _source_error(source, f"{alias} differs from {canon}, which it should alias",
                                "the file is damaged")
    return out


def _shape_of(source, tensors: dict, key: str, ndim: int) -> tuple:
    value = tensors.get(key)
    if value is None and ".conv1." in key:  # a TCN conv only present as its alias
        value = tensors.get(key.replace(".conv1.", ".net.0."))
    if value is None or value.ndim != ndim:
        raise _source_error(source, f"the generator has no {ndim}-d tensor {key}; it is not an "
                            "S2AG PoseGenerator")
    return value.shape


def _count_indexed(tensors: dict, *patterns: str) -> int:
    n = 0
    while any(p.format(n) in tensors for p in patterns):
        n += 1
    return n


_GTC_GENERATOR = (
    "it holds a GTC (trimodal) PoseGenerator: a raw-waveform audio encoder and the raw seed "
    "pose as GRU input, with no affective encoder. The runtime's variants are 's2ag' (MFCC + "
    "affective encoder), 'no_mfcc' (waveform + affective encoder) and 'no_affective' (MFCC + "
    "raw seed pose); none has this layout, so its weights cannot be used"
)


def _infer_variant(source, gen: dict) -> str:
    mfcc = "audio_encoder.conv1.weight" in gen
    wave = "audio_encoder.feat_extractor.0.weight" in gen
    affective = any(k.startswith("aff_encoder.") for k in gen)
    if mfcc and not wave:
        return "s2ag" if affective else "no_affective"
    if wave and not mfcc:
        if affective:
            return "no_mfcc"
        raise _source_error(source, _GTC_GENERATOR, "import an S2AG checkpoint instead")
    raise _source_error(source, "the generator has no recognisable audio encoder; it is not "
                        "an S2AG PoseGenerator")


def _arg(args, name: str, kind):
    value = args.attrs.get(name) if isinstance(args, _Holder) else None
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return value if isinstance(value, kind) and not isinstance(value, bool) else None


def infer_config(gen: dict, dis: dict | None = None, args=None, source="checkpoint"):
    """ModelConfig from tensor shapes (and the GTC args for sizes that have no tensor)."""
    variant = _infer_variant(source, gen)
    sizes: dict = {"variant": variant}
    sizes["n_words"], sizes["word_embed_dim"] = _shape_of(
        source, gen, "text_encoder.embedding.weight", 2)
    sizes["text_hidden"], _, sizes["text_kernel"] = _shape_of(
        source, gen, "text_encoder.tcn.network.0.conv1.weight_v", 3)
    sizes["text_levels"] = _count_indexed(gen, "text_encoder.tcn.network.{}.conv1.weight_v",
                                          "text_encoder.tcn.network.{}.net.0.weight_v")
    sizes["n_speakers"], sizes["z_size"] = _shape_of(source, gen, "speaker_embedding.0.weight", 2)
    sizes["gru_hidden"] = _shape_of(source, gen, "gru.weight_hh_l0", 2)[1]
    sizes["gru_layers"] = _count_indexed(gen, "gru.weight_ih_l{}")
    sizes["pose_dim"] = _shape_of(source, gen, "out.2.weight", 2)[0]
    if not ModelConfig(variant=variant).hears_waveform:
        sizes["mfcc_frames"] = _shape_of(source, gen, "audio_encoder.conv1.weight", 3)[1]
        sizes["n_poses"] = _shape_of(source, gen, "audio_encoder.conv4.weight", 3)[0]
        sizes["mfcc_rows"] = _shape_of(source, gen, "audio_encoder.linear1.weight", 2)[1]
    if dis:
        sizes["disc_gru_hidden"] = _shape_of(source, dis, "gru.weight_hh_l0", 2)[1]
        sizes["disc_gru_layers"] = _count_indexed(dis, "gru.weight_ih_l{}")
    for ours, theirs, kind in (("n_poses", "n_poses", int), ("n_pre_poses", "n_pre_poses", int),
                               ("dropout", "dropout_prob", float)):
        if ours not in sizes and _arg(args, theirs, kind) is not None:
            sizes[ours] = _arg(args, theirs, kind)
    try:
        return ModelConfig(**sizes)
    except S2AGInputError as exc:
        raise _source_error(source, f"the inferred model config is invalid ({exc})") from None


# --------------------------------------------------------------------------- vocabularies

def _index_names(vocab: _Holder, count: int, what: str, source) -> list:
    """index -> name for 0..count-1 from a Vocab's index2word (word2index as fallback)."""
    attrs = vocab.attrs
    n_words = attrs.get("n_words")
    if n_words != count:
        raise _source_error(source, f"the {what} has n_words = {n_words!r} but the weights "
                            f"have {count} rows", "the vocabulary belongs to another model")
    names = {}
    for index, name in (attrs.get("index2word") or {}).items():
        if isinstance(index, int) and isinstance(name, str):
            names[index] = name
    for name, index in (attrs.get("word2index") or {}).items():
        if isinstance(index, int) and isinstance(name, str):
            names[index] = name  # authoritative: index2word[3] may still say '<UNK>'
    # S2AG/GTC speaker vocabularies never use index 0, so a gap there is normal.
    return [names.get(i, f"<unused {i}>") for i in range(count)]


def _vocab_from(obj, source, what: str) -> _Holder:
    if not isinstance(obj, _Vocab):
        raise _source_error(source, f"the {what} is not a Vocab object "
                            f"(got {type(obj).__name__})")
    return obj


def _mean_vector(args, name: str, length: int, default: np.ndarray, source) -> tuple:
    value = args.attrs.get(name) if isinstance(args, _Holder) else None
    if value is None:
        return np.array(default, np.float32), "TED Gesture defaults (model_runtime.skeleton)"
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()  # configargparse nests: [[...]]
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (length,) or not np.isfinite(arr).all():
        raise _source_error(source, f"args.{name} is not {length} finite numbers")
    return arr.astype(np.float32), "checkpoint args"


# --------------------------------------------------------------------------- import

_LAYOUTS = {
    "gen_model_dict": ("dis_model_dict", "S2AG processor_v2.py (gen_model_dict/dis_model_dict)"),
    "gen_dict": ("dis_dict", "GTC scripts/train.py (args, epoch, lang_model, speaker_model, "
                 "pose_dim, gen_dict, dis_dict)"),
}


def _split_checkpoint(source, ckpt) -> tuple:
    """(generator state, discriminator state or None, layout description)."""
    if not isinstance(ckpt, dict):
        raise _source_error(source, f"the checkpoint is a {type(ckpt).__name__}, not a dict")
    for gen_key, (dis_key, layout) in _LAYOUTS.items():
        if gen_key in ckpt:
            return ckpt[gen_key], ckpt.get(dis_key), layout
    if "trimodal_gen_dict" in ckpt:
        raise _source_error(source, _GTC_GENERATOR, "import an S2AG checkpoint instead")
    if ckpt and all(isinstance(v, np.ndarray) for v in ckpt.values()):
        return ckpt, None, "bare generator state dict"
    raise _source_error(source, "no generator weights found (expected 'gen_model_dict' from "
                        f"S2AG or 'gen_dict' from GTC; found keys {sorted(map(str, ckpt))[:8]})")


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _checked(source, cfg: ModelConfig, tensors: dict, part: str) -> dict:
    tensors = _drop_aliases(source, tensors, cfg)
    try:
        check_tensors(cfg, tensors, part)
    except S2AGInputError as exc:
        raise _source_error(source, str(exc)) from None
    return tensors


def _words_and_speakers(source, ckpt: dict, cfg: ModelConfig, vocab_path, speakers_path):
    lang, speakers = ckpt.get("lang_model"), ckpt.get("speaker_model")
    lang_source, speaker_source = "checkpoint lang_model", "checkpoint speaker_model"
    if vocab_path is not None:
        lang, lang_source = read_pickle_file(vocab_path), str(vocab_path)
    if speakers_path is not None:
        speakers, speaker_source = read_pickle_file(speakers_path), str(speakers_path)
    if lang is None:
        raise _source_error(source, "the checkpoint does not contain the vocabulary (S2AG "
                            "saves it separately)", "pass vocab_path=<data>/vocab_models_s2ag/"
                            "vocab_cache.pkl, the file the model was trained with")
    words = _index_names(_vocab_from(lang, lang_source, "vocabulary"), cfg.n_words,
                         "vocabulary", lang_source)
    if isinstance(speakers, _Holder):
        names = _index_names(_vocab_from(speakers, speaker_source, "speaker model"),
                             cfg.n_speakers, "speaker model", speaker_source)
    else:  # not saved: styles are still usable, only unnamed
        names, speaker_source = [f"speaker {i}" for i in range(cfg.n_speakers)], "unnamed"
    return words, names, {"vocab": lang_source, "speakers": speaker_source}


def _provenance(path: Path, ckpt: dict, layout: str, args, sources: dict) -> dict:
    train = args.attrs.get("train_data_path") if isinstance(args, _Holder) else None
    epoch = ckpt.get("epoch")
    return {
        "source": f"imported from {path.name}",
        "source_layout": layout,
        "source_sha256": _file_sha256(path),
        "epoch": epoch if isinstance(epoch, int) else None,
        "training_data": str(train) if train else "not recorded in the checkpoint",
        "licence": "not recorded in the checkpoint; check the terms of the model's source",
        "command": "model_runtime.checkpoint_import.import_checkpoint",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        **{f"{k}_source": v for k, v in sources.items()},
    }


def import_checkpoint(path, vocab_path=None, speakers_path=None) -> ModelBundle:
    """Turn an S2AG or GTC torch checkpoint into a validated ModelBundle.

    vocab_path / speakers_path: S2AG's separate Vocab pickles (vocab_cache.pkl and
    <lmdb_dir>_s2ag_speaker_model.pkl); they override what a GTC checkpoint carries.
    """
    path = Path(path)
    ckpt = read_torch_file(path)
    gen_raw, dis_raw, layout = _split_checkpoint(path, ckpt)
    args = ckpt.get("args")
    gen = _canonical_tensors(path, gen_raw, "generator")
    dis = _canonical_tensors(path, dis_raw, "discriminator") if dis_raw else None
    cfg = infer_config(gen, dis, args, source=path)
    gen = _checked(path, cfg, gen, "generator")
    dis = _checked(path, cfg, dis, "discriminator") if dis else None
    words, speakers, sources = _words_and_speakers(path, ckpt, cfg, vocab_path, speakers_path)
    mean_dir_vec, sources["mean_dir_vec"] = _mean_vector(
        args, "mean_dir_vec", cfg.pose_dim, TED_MEAN_DIR_VEC, path)
    mean_pose, sources["mean_pose"] = _mean_vector(
        args, "mean_pose", cfg.pose_dim + 3, TED_MEAN_POSE, path)
    return ModelBundle(config=cfg, generator=gen, discriminator=dis, vocab=words,
                       speakers=speakers, mean_dir_vec=mean_dir_vec, mean_pose=mean_pose,
                       skeleton=convention(),
                       provenance=_provenance(path, ckpt, layout, args, sources))


def _looks_like_safetensors(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            head = f.read(9)
    except OSError:
        return False
    return len(head) == 9 and head[8:9] == b"{" and struct.unpack("<Q", head[:8])[0] < 1 << 27


def load_any(path, vocab_path=None, speakers_path=None) -> ModelBundle:
    """Our .safetensors files load directly; anything else is imported as a torch checkpoint."""
    path = Path(path)
    if path.suffix == SUFFIX or _looks_like_safetensors(path):
        return load_bundle(path)
    return import_checkpoint(path, vocab_path=vocab_path, speakers_path=speakers_path)
