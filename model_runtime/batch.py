# SPDX-License-Identifier: GPL-3.0-or-later
"""Batch jobs for the command line, bpy-free: which speech goes with which text, and where
each output goes. Everything is checked before anything is written.

Pairs come from one audio + one text file, a folder (audio and text files with the same
stem), or a manifest (CSV with columns audio,text[,name] or JSON: a list of
{"audio", "text", "name"}), whose relative paths are read from the manifest's folder and may
not leave it.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import math
import os
import re
import shutil
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import S2AGInputError, listed
from .subtitles import PAIRED_ENDINGS

# What --audio takes (Blender decodes them with FFmpeg): sound files, and videos, whose sound
# track is the speech. In a folder a sound file goes before a video of the same name (the
# video may be an earlier run's preview).
SOUND_SUFFIXES = (".wav", ".flac", ".ogg", ".oga", ".mp3", ".aiff", ".aif", ".m4a", ".opus",
                  ".aac", ".wma", ".ac3")
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv", ".webm", ".avi")
AUDIO_SUFFIXES = SOUND_SUFFIXES + VIDEO_SUFFIXES
# Characters no Windows file name can hold (nor control characters).
WINDOWS_FORBIDDEN = '<>:"|?*'
OUTPUT_SUFFIXES = {"blend": ".blend", "bvh": ".bvh", "rig_bvh": ".rig.bvh", "mp4": ".mp4",
                   "words": ".words.json"}
# Written beside the outputs of a pair without text: the words recognised in its speech.
RECOGNISED_WORDS = "words"


@dataclass(frozen=True)
class Pair:
    name: str      # the outputs' stem
    audio: Path
    text: Path | None   # None: no transcript, the speech is recognised


def not_a_file(path: Path) -> str | None:
    """Why `path` cannot be read as an input file ("does not exist", "is a folder", ...),
    or None when it is a regular file."""
    path = Path(path)
    if path.is_file():
        return None
    if path.is_dir():
        return "is a folder, not a file"
    if path.exists():
        return "is not a regular file (a pipe, socket or device): give a file"
    if path.is_symlink():
        return "is a link to something that does not exist"
    return "does not exist"


def _inside(path: Path, folder: Path, what: str,
            rule: str = "manifest paths must stay inside the manifest's folder") -> Path:
    """`path` resolved; refuses one that leaves `folder` (.., absolute paths, symlinks)."""
    resolved = path.resolve()
    root = folder.resolve()
    if resolved != root and root not in resolved.parents:
        raise S2AGInputError(f"{what} '{path}' is outside {root}: {rule}")
    return resolved


def _safe_name(name: str, where: str) -> str:
    if not name or name in (".", "..") or any(c in name for c in '/\\\0') or name != name.strip():
        raise S2AGInputError(f"{where}: the name {name!r} cannot be a file name (no slashes, "
                             "not empty); output names must stay inside the output folder")
    return name


def _paired_ending(p: Path) -> str | None:
    name = p.name.lower()
    return next((e for e in PAIRED_ENDINGS if name.endswith(e) and len(name) > len(e)), None)


def _text_key(p: Path) -> str | None:
    """The audio name a text file goes with: 'a' for a.txt and a.words.json, 'a.wav' for
    a.wav.srt (whisper.cpp's naming); None for a file that is not a text file."""
    ending = _paired_ending(p)
    return None if ending is None else p.name[: -len(ending)]


def _text_rank(p: Path, audio: Path) -> tuple:
    """The formats' pairing order (subtitles.FORMATS: word timings, a.words.json before
    a.json, then subtitles, then plain text); a.srt before a.wav.srt."""
    return (*PAIRED_ENDINGS[_paired_ending(p)], _text_key(p) != audio.stem, p.name)


def pairs_from_folder(folder, notes: list | None = None) -> list[Pair]:
    """Audio files and the text file with the same stem (or named after the whole audio file
    name, a.wav.srt); an audio file without one is a Pair whose text is None (its speech is
    recognised, or the run refuses it with --require-text). `notes` gets what was chosen among several
    files of one name, and the text files no audio file goes with."""
    folder = Path(folder)
    if not folder.is_dir():
        raise S2AGInputError(f"the input folder {folder} does not exist")
    notes = [] if notes is None else notes
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    texts, audio = {}, {}
    for p in files:
        if (key := _text_key(p)) is not None:
            texts.setdefault(key, []).append(p)
        elif p.suffix.lower() in AUDIO_SUFFIXES:
            audio.setdefault(p.stem, []).append(p)
    pairs, twice, used = [], [], set()
    for stem, found in audio.items():
        sounds = [p for p in found if p.suffix.lower() not in VIDEO_SUFFIXES] or found
        if len(sounds) > 1:
            twice.append(stem)
            continue
        speech = sounds[0]
        if len(found) > 1:
            notes.append(f"{stem}: {speech.name} is the speech, not "
                         f"{', '.join(p.name for p in found if p is not speech)} (a sound file "
                         "goes before a video of the same name)")
        candidates = sorted({*texts.get(stem, ()), *texts.get(speech.name, ())},
                            key=lambda p: _text_rank(p, speech))
        used.update(candidates)
        if len(candidates) > 1:
            notes.append(f"{stem}: {candidates[0].name} is used, not "
                         f"{', '.join(p.name for p in candidates[1:])} (word timings, then "
                         "subtitles, then plain text); name the one you want in a --manifest")
        pairs.append(Pair(stem, speech, candidates[0] if candidates else None))
    if twice:
        raise S2AGInputError(f"{folder} holds several audio files named {', '.join(twice)} "
                             "(different extensions): their outputs would collide; rename them "
                             "or list them in a --manifest with their own names")
    if not pairs:
        raise S2AGInputError(f"{folder} holds no audio files ({', '.join(AUDIO_SUFFIXES)})")
    notes.extend(f"{p.name}: no audio file with its name, so it was not animated"
                 for found in texts.values() for p in found if p not in used)
    return pairs


def _manifest_rows(path: Path) -> list[dict]:
    try:
        text = path.read_text(encoding="utf-8-sig")   # Excel's "CSV UTF-8" starts with a BOM
    except (OSError, UnicodeDecodeError) as exc:
        raise S2AGInputError(f"cannot read the manifest {path} ({exc})") from None
    if path.suffix.lower() == ".json":
        try:
            rows = json.loads(text)
        except json.JSONDecodeError as exc:
            raise S2AGInputError(f"{path}: not valid JSON ({exc})") from None
        except RecursionError:
            raise S2AGInputError(f"{path}: nested too deeply to be a manifest (a list of "
                                 "{\"audio\", \"text\"} objects)") from None
        if isinstance(rows, dict):
            rows = rows.get("pairs")
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise S2AGInputError(f"{path}: a JSON manifest is a list of objects with 'audio' "
                                 "and 'text' (or {\"pairs\": [...]})")
        return rows
    lines = text.splitlines()
    if lines and re.fullmatch(r"sep=.", lines[0].strip()):   # Excel's separator line
        delimiter, lines = lines[0].strip()[-1], lines[1:]
    else:   # Excel writes ";" where the decimal mark is a comma
        delimiter = next((d for d in ",;\t|" if _has_columns(lines[:1], d)), ",")
    reader = csv.DictReader(lines, delimiter=delimiter)
    if not reader.fieldnames or not {"audio", "text"} <= {f.strip() for f in reader.fieldnames}:
        raise S2AGInputError(f"{path}: a CSV manifest needs a header with the columns audio,text "
                             "(and optionally name), separated by commas, semicolons or tabs")
    return [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]


def _has_columns(header: list, delimiter: str) -> bool:
    fields = next(csv.reader(header, delimiter=delimiter), [])
    return {"audio", "text"} <= {f.strip() for f in fields}


def not_utf8(paths) -> list[str]:
    """The paths among `paths` whose names are not UTF-8 (bytes from another encoding, such
    as Latin-1, which Blender cannot open), shown with U+FFFD for the bytes in question."""
    bad = []
    for p in paths:
        try:
            str(p).encode("utf-8")
        except UnicodeEncodeError:
            bad.append(os.fsencode(p).decode("utf-8", "replace"))
    return bad


def unportable_names(pairs) -> list[str]:
    """The pairs' output names that no Windows file name can hold."""
    return [p.name for p in pairs
            if any(c in WINDOWS_FORBIDDEN or ord(c) < 32 for c in p.name)]


def pairs_from_manifest(path) -> list[Pair]:
    path = Path(path)
    if not path.is_file():
        raise S2AGInputError(f"the manifest {path} does not exist")
    base = path.parent
    pairs, names = [], set()
    for i, row in enumerate(_manifest_rows(path), start=1):
        where = f"{path} entry {i}"
        if not row.get("audio"):
            raise S2AGInputError(f"{where}: needs 'audio' (and 'text', or the speech is "
                                 "recognised)")
        audio = _inside(base / str(row["audio"]), base, f"{where}: audio")
        text = (_inside(base / str(row["text"]), base, f"{where}: text")
                if row.get("text") else None)
        name = _safe_name(str(row.get("name") or audio.stem), where)
        if name in names:
            raise S2AGInputError(f"{where}: the name '{name}' is used twice; give each entry "
                                 "its own 'name'")
        names.add(name)
        pairs.append(Pair(name, audio, text))
    if not pairs:
        raise S2AGInputError(f"the manifest {path} lists no pairs")
    return pairs


def check_output_folder(folder) -> Path:
    """The output folder must exist and be writable (we never create a mistyped path)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise S2AGInputError(f"the output folder {folder} does not exist: create it first")
    try:  # a real write: access() says yes to root on read-only mounts and pseudo-filesystems
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".s2ag-write-test-"):
            pass
    except OSError as exc:
        raise S2AGInputError(f"the output folder {folder} is not writable ({exc.strerror}): "
                             "pick another one or fix its permissions") from None
    return folder.resolve()


def _name_max(folder: Path) -> int:
    """The longest file name (bytes) the folder's file system takes; 255 where unknown."""
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (AttributeError, OSError, ValueError):
        return 255


def plan_outputs(pairs: list[Pair], out_dir: Path, kinds: list[str], overwrite: bool,
                 inputs=()) -> dict[str, dict[str, Path]]:
    """name -> kind -> path. Refuses, naming them all: existing files unless `overwrite`,
    existing things that are not files, two outputs on one path (also case-blind, as on macOS
    and Windows), and any output or partial file that is one of the `inputs`."""
    plan, existing, not_files, seen = {}, [], [], {}
    name_max = _name_max(out_dir)
    protected = {Path(p).resolve() for p in inputs if p is not None}
    protected |= {Path(pair.audio).resolve() for pair in pairs}
    protected |= {Path(pair.text).resolve() for pair in pairs if pair.text is not None}
    for pair in pairs:
        paths = {}
        for kind in [*kinds, RECOGNISED_WORDS] if pair.text is None else kinds:
            p = out_dir / f"{pair.name}{OUTPUT_SUFFIXES[kind]}"
            if (size := len(os.fsencode(p.name))) > name_max:
                raise S2AGInputError(f"the output name {p.name[:40]}... is "
                                     f"{size} bytes long, more than the "
                                     f"{name_max} its folder's file system allows: rename the "
                                     "audio file, or give the pair a shorter name in a "
                                     "--manifest")
            _inside(p, out_dir, "the output", "it is a link that leads out of the output "
                    "folder, and outputs are never written through links; remove the link or "
                    "choose another --out")
            key = str(p).casefold()
            if key in seen:
                raise S2AGInputError(f"'{pair.name}' and '{seen[key]}' would both write "
                                     f"{p.name}: give the pairs names that differ")
            seen[key] = pair.name
            if p.resolve() in protected:
                raise S2AGInputError(f"the output {p} is one of the inputs: write the "
                                     "outputs to another --out folder")
            if p.exists() or p.is_symlink():
                (existing if p.is_file() and not p.is_symlink() else not_files).append(p.name)
            paths[kind] = p
        plan[pair.name] = paths
    if not_files:
        raise S2AGInputError(f"{out_dir} holds {', '.join(not_files[:5])} that are not plain "
                             "files (folders or links): they are never replaced; move them away")
    if existing and not overwrite:
        shown = listed(existing, 5)
        raise S2AGInputError(f"{out_dir} already holds {shown}: pass --overwrite to replace "
                             "them, or choose another output folder")
    return plan


# One private folder per pair being written. The run holds a lock on a file inside it for
# as long as it writes there (the process's id in the name is only for people reading it):
# a lock, unlike a process id, is judged the same from every container and machine that
# shares the output folder.
RUN_PREFIX = ".s2ag-run-"
LOCK_NAME = ".lock"
_LEGACY_PARTIAL = re.compile(r"^\..+\.(\d+)\.partial(\.[^.]+)+$")  # before run folders
_SETTING_UP_S = 60.0   # a run folder this young may not hold its lock yet
_LOCKS: dict = {}      # private folder -> the open file its lock is held on


def private_folder(out_dir: Path) -> Path:
    """A new folder inside `out_dir` that only this user can enter (0700): the partial
    outputs are written there, so a link planted in the output folder under a partial's
    name (Blender saves to `<name>@` and renames) cannot redirect a write, and the final
    rename stays on one file system. Locked until `remove_folder` (or the process ends)."""
    folder = Path(tempfile.mkdtemp(prefix=f"{RUN_PREFIX}{os.getpid()}-", dir=out_dir))
    fd = os.open(folder / LOCK_NAME, os.O_CREAT | os.O_RDWR, 0o600)
    _lock(fd)   # where the file system has no locks, other runs leave the folder alone
    _LOCKS[folder] = fd
    return folder


def _lock(fd: int) -> bool | None:
    """Lock `fd` without waiting: True if locked, False if someone holds it, None if this
    file system cannot lock."""
    try:
        if os.name == "nt":
            import msvcrt
            os.lseek(fd, 0, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        else:
            import fcntl
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (BlockingIOError, PermissionError):
        return False
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES, getattr(errno, "EDEADLOCK", -1)):
            return False
        return None
    return True


def partial_path(final: Path, folder: Path) -> Path:
    """Where an output is written before it is complete, in the pair's private folder: no
    '#' (Blender puts frame numbers there), the suffix last so tools that pick a format by
    extension (Blender, FFmpeg) work."""
    return folder / final.name.replace("#", "_")


def remove_folder(folder: Path) -> None:
    """A private folder and the files in it; links in it are removed, never followed."""
    fd = _LOCKS.pop(Path(folder), None)
    if fd is not None and os.name == "nt":   # Windows removes no file that is open
        os.close(fd)
        fd = None
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(folder)
    if fd is not None:   # released only once the folder is gone, so no cleaner takes it
        os.close(fd)


def _judge(folder: Path) -> str:
    """'dead' (its run ended: the lock is free; this process now holds it), 'alive', or
    'unknown' (no lock to test: a folder being set up, from an older version, or on a file
    system without locks)."""
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDWR | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return "unknown"
    locked = _lock(fd)
    if locked:
        _LOCKS[folder] = fd   # held while the folder is removed
        return "dead"
    os.close(fd)
    return "alive" if locked is False else "unknown"


@dataclass
class Cleanup:
    removed: list   # names of what was removed
    left: list      # names of what could not be judged, left as it was


def clean_stale(out_dir: Path) -> Cleanup:
    """Remove the private folders of runs that ended without finishing (killed, out of
    power): a folder whose lock no run holds. A folder held by a live run, here or in
    another container or machine, is left; one without a lock to judge (older versions,
    file systems without locks) is left and named, as are older versions' partial files."""
    removed, left = [], []
    for entry in os.scandir(out_dir):
        name = entry.name
        if name.startswith(RUN_PREFIX) and entry.is_dir(follow_symlinks=False):
            folder = Path(entry.path)
            verdict = _judge(folder)
            if verdict == "dead":
                remove_folder(folder)
                removed.append(name)
            elif verdict == "unknown" and not _young(entry):
                left.append(name)
        elif _LEGACY_PARTIAL.match(name) and entry.is_file(follow_symlinks=False):
            left.append(name)
    return Cleanup(removed, left)


def _young(entry) -> bool:
    try:
        return time.time() - entry.stat(follow_symlinks=False).st_mtime < _SETTING_UP_S
    except OSError:
        return False


# --------------------------------------------------------------------------- output checks

class OutputFailed(Exception):
    """An output could not be written, for a reason that is not the user's input (exit 1):
    nothing of the pair was put in place."""


class DiskFull(OutputFailed):
    """No room for the outputs: the disk (or a quota, or a file size limit) is full."""


_DISK_ERRNOS = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}
_DISK_WORDS = ("no space left", "file too large", "disk quota exceeded", "[errno 28]",
               "[errno 27]", "[errno 122]")


def is_disk_error(exc: BaseException) -> bool:
    """ENOSPC, EFBIG or EDQUOT, raised by Python or reported in the text of a Blender error."""
    if isinstance(exc, OSError) and exc.errno in _DISK_ERRNOS:
        return True
    return any(w in str(exc).lower() for w in _DISK_WORDS)


def file_size_limit() -> int | None:
    """The largest file this process may write (`ulimit -f`), None when unlimited."""
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):
        return None
    return None if soft == resource.RLIM_INFINITY else int(soft)


def free_space(folder: Path) -> int:
    """Bytes that can still be written in `folder`."""
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return 0


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 10e6 else f"{n / 1e6:.2f} MB"


def disk_full(folder: Path, needed: int) -> DiskFull:
    """The named failure: how much the outputs need and how much is free (the smaller of the
    disk's free space and the file size limit, `ulimit -f`, when one is set)."""
    free, limit = free_space(folder), file_size_limit()
    if limit is not None and limit < free:
        return DiskFull(f"the disk is full: {_mb(needed)} needed, {_mb(limit)} free for a "
                        f"file (the file size limit, ulimit -f; the disk has {_mb(free)}); "
                        "nothing was replaced: raise the limit")
    return DiskFull(f"the disk is full: {_mb(needed)} needed, {_mb(free)} free; nothing "
                    f"was replaced: free some space in {folder} or choose another --out")


# Lower bounds of the outputs' sizes, from the bundled mannequin's (a .blend is compressed;
# each key costs it about 15 bytes, the 10-joint BVH 265 bytes a frame, the rig's
# BVH 50 bytes a bone per frame, the MP4 12 kB a second at 480x270 and the speech's AAC).
_BLEND_BASE, _BLEND_KEY = 40_000, 8
_BVH_FRAME, _RIG_BVH_BONE_FRAME = 250, 12
_MP4_PIXEL_FRAME, _MP4_AUDIO_S = 0.002, 4_000


def disk_estimate(kinds, seconds: float, fps: float, takes: int, bones: int,
                  rig_bones: int, pixels: int, blend_in: int = 0, *, model_fps: float) -> dict:
    """kind -> bytes its output will at least take, so a run that clearly will not fit is
    refused before anything is generated. `blend_in`: the size of the --blend read;
    `model_fps`: the model's frame rate (the 10-joint BVH's)."""
    scene_frames = math.floor(max(seconds, 0.0) * fps) + 1
    model_frames = math.ceil(max(seconds, 0.0) * model_fps)
    sizes = {"blend": _BLEND_BASE + blend_in // 4 + takes * scene_frames * bones * 4 * _BLEND_KEY,
             "bvh": model_frames * _BVH_FRAME,
             "rig_bvh": scene_frames * rig_bones * _RIG_BVH_BONE_FRAME,
             "mp4": int(scene_frames * pixels * _MP4_PIXEL_FRAME + seconds * _MP4_AUDIO_S),
             RECOGNISED_WORDS: int(max(seconds, 0.0) * 3 * 60)}   # ~3 words/s, 60 B each
    return {k: sizes[k] for k in kinds}


def check_disk(folder: Path, sizes: dict) -> None:
    """DiskFull when the outputs clearly will not fit in the free space, or one of them is
    past the file size limit."""
    needed = sum(sizes.values())
    limit = file_size_limit()
    if needed > free_space(folder) or (limit is not None and max(sizes.values()) > limit):
        raise disk_full(folder, needed)


def output_problem(kind: str, path: Path) -> str | None:
    """Why a written output is broken (cut short, empty, unreadable), or None when it is
    whole: a .blend's header and block sizes (or its compressed frames) add up to its size,
    an MP4's boxes do and ffprobe reads its streams, a BVH parses."""
    try:
        size = path.stat().st_size
        if size == 0:
            return "it is empty"
        if kind == "blend":
            return _blend_problem(path, size)
        if kind == "mp4":
            return _mp4_problem(path, size)
        if kind == RECOGNISED_WORDS:
            try:
                words = json.loads(path.read_text(encoding="utf-8")).get("words")
            except (ValueError, AttributeError):
                return "it is not a word-timing JSON object"
            return None if isinstance(words, list) else "it holds no word list"
        from .bvh import read_bvh
        parsed = read_bvh(path)
        with open(path, "rb") as fh:   # every writer ends its last frame's line
            fh.seek(size - 1)
            cut = fh.read(1) != b"\n"
        return ("it is cut short" if cut else
                None if len(parsed.frames) else "it holds no frames")
    except S2AGInputError as exc:
        return str(exc)
    except OSError as exc:
        return f"it cannot be read back ({exc.strerror or exc})"


_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_SEEK_TABLE_MAGIC = 0x8F92EAB1      # zstd's seekable format, as Blender writes it
_SKIPPABLE_MAGIC = 0x184D2A5E


def _blend_problem(path: Path, size: int) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(24)
        if head.startswith(_ZSTD_MAGIC):
            return _zstd_problem(fh, size)
        if not head.startswith(b"BLENDER"):
            return "it does not start with a .blend header"
        return _blend_blocks_problem(fh, head, size)


def _zstd_problem(fh, size: int) -> str | None:
    """A compressed .blend: its seek table's frames must add up to the file's size."""
    if size < 17:
        return "it is cut short"
    fh.seek(size - 9)
    frames, descriptor, magic = struct.unpack("<IBI", fh.read(9))
    if magic != _SEEK_TABLE_MAGIC:
        return "it is cut short (no end of its compressed data)"
    entry = 12 if descriptor & 0x80 else 8
    table = 8 + frames * entry + 9
    if table > size:
        return "it is cut short"
    fh.seek(size - table)
    table_bytes = fh.read(table)
    skip, length = struct.unpack("<II", table_bytes[:8])
    if skip != _SKIPPABLE_MAGIC or length != table - 8:
        return "its compressed data is damaged"
    total = sum(struct.unpack_from("<I", table_bytes, 8 + i * entry)[0] for i in range(frames))
    if total + table != size:
        return f"its compressed data is {total + table} bytes, the file {size}: cut short"
    return None


def _blend_blocks_problem(fh, head: bytes, size: int) -> str | None:
    """An uncompressed .blend: its blocks, header to header, must end with ENDB at the end."""
    if head[7:9].isdigit():      # "BLENDER17-01v0500": 32-byte block headers, 64-bit sizes
        start, bhead, fmt = int(head[7:9]), 32, "<4siQqq"
        length_at = 3
    else:                          # "BLENDER_v279": pointer size from '_' (8) or '-' (4)
        start = 12
        ptr = 8 if head[7:8] == b"_" else 4
        endian = "<" if head[8:9] == b"v" else ">"
        fmt = endian + "4si" + ("Q" if ptr == 8 else "I") + "ii"
        bhead, length_at = struct.calcsize(fmt), 1
    pos = start
    while pos + bhead <= size:
        fh.seek(pos)
        fields = struct.unpack(fmt, fh.read(bhead))
        if fields[0] == b"ENDB":
            return None
        length = fields[length_at]
        if length < 0:
            return "its blocks are damaged"
        pos += bhead + length
    return "it is cut short (no end block): Blender could not open it"


def _mp4_problem(path: Path, size: int) -> str | None:
    boxes, pos = set(), 0
    with open(path, "rb") as fh:
        while pos < size:
            fh.seek(pos)
            header = fh.read(16)
            if len(header) < 8:
                return "it is cut short"
            length, kind = struct.unpack(">I4s", header[:8])
            if length == 1 and len(header) == 16:
                length = struct.unpack(">Q", header[8:16])[0]
            elif length == 0:
                length = size - pos
            if length < 8 or pos + length > size:
                return "it is cut short"
            boxes.add(kind)
            pos += length
    if not {b"ftyp", b"moov", b"mdat"} <= boxes:
        return "it is not a complete MP4 (no movie header)"
    if shutil.which("ffprobe") is None:
        return None
    try:
        run = subprocess.run(["ffprobe", "-v", "error", "-show_entries", "stream=codec_type",
                              "-of", "csv=p=0", str(path)], capture_output=True, text=True,
                             timeout=60, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired):
        return None   # ffprobe could not be run: the boxes were whole
    if run.returncode != 0 or "video" not in run.stdout.split():
        return f"ffprobe cannot read its video ({run.stderr.strip()[:200] or 'no stream'})"
    return None


def check_outputs(partials: dict, folder: Path, needed: int) -> None:
    """Every written output read back before any of them replaces anything: DiskFull when
    one is broken and the disk (or the file size limit) is full, else OutputFailed."""
    limit = file_size_limit()
    for kind, path in partials.items():
        if (problem := output_problem(kind, path)) is None:
            continue
        size = path.stat().st_size if path.exists() else 0
        if (limit is not None and size >= limit) or free_space(folder) < max(needed, 1 << 20):
            raise disk_full(folder, max(needed, sum(
                p.stat().st_size for p in partials.values() if p.exists())))
        raise OutputFailed(f"{path.name} was written broken ({problem}); nothing was "
                           "replaced")


class OutputAppeared(S2AGInputError):
    """A file appeared at an output path during the run (and was left alone)."""


def commit(partials: dict, finals: dict, replaceable=frozenset()) -> None:
    """Move every partial onto its final path, all or nothing.

    Only paths in `replaceable` (files that were there when the run started, with
    --overwrite) are replaced: they are moved aside first and put back if anything fails.
    Every other output is linked into place, which fails if something is there by now (a
    file saved, or another run's output, while this one was going): that file is left as it
    is, this pair's outputs are taken back and OutputAppeared says which."""
    replaceable = {Path(p) for p in replaceable}
    moved, placed = [], []
    try:
        for final in finals.values():
            if final in replaceable and final.exists():
                aside = final.with_name(f".{final.name}.{os.getpid()}.old")
                os.replace(final, aside)
                moved.append((aside, final))
        for kind, final in finals.items():
            if final in replaceable:
                os.replace(partials[kind], final)
            else:
                _place_new(partials[kind], final)
            placed.append(final)
    except BaseException:
        for final in placed:
            final.unlink(missing_ok=True)
        for aside, final in moved:
            os.replace(aside, final)
        raise
    for aside, _ in moved:
        aside.unlink(missing_ok=True)


def _place_new(partial: Path, final: Path) -> None:
    """partial -> final, never replacing what is there by now."""
    try:
        _link_into_place(partial, final)
    except FileExistsError:
        raise OutputAppeared(f"{final} appeared while this run was going (saved by someone "
                             "else, or another run into the same folder): it was left as it "
                             "is and this pair's outputs were not written; rerun with "
                             "--overwrite to replace it, or choose another --out") from None


def _link_into_place(partial: Path, final: Path) -> None:
    """A hard link refuses an existing name atomically; on a file system without hard links
    the name is claimed first (refused if taken), then moved onto."""
    try:
        os.link(partial, final, follow_symlinks=False)
    except FileExistsError:
        raise
    except OSError:
        os.close(os.open(final, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        os.replace(partial, final)
        return
    os.unlink(partial)
