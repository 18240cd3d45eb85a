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
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import S2AGInputError, listed
from .subtitles import TEXT_SUFFIXES

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3", ".aiff", ".aif", ".m4a", ".opus")
OUTPUT_SUFFIXES = {"blend": ".blend", "bvh": ".bvh", "rig_bvh": ".rig.bvh", "mp4": ".mp4"}


@dataclass(frozen=True)
class Pair:
    name: str      # the outputs' stem
    audio: Path
    text: Path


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


def pairs_from_folder(folder) -> list[Pair]:
    """Audio files and the text file with the same stem; an audio file without one is a
    Pair whose text is missing, so the run reports it instead of skipping it silently."""
    folder = Path(folder)
    if not folder.is_dir():
        raise S2AGInputError(f"the input folder {folder} does not exist")
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    texts = {}
    for p in files:
        if p.suffix.lower() in TEXT_SUFFIXES and not p.name.endswith(".words.json"):
            texts.setdefault(p.stem, p)
    for p in files:  # word timings beside a transcript: prefer them (they carry timing)
        if p.name.endswith(".words.json"):
            texts[p.name[: -len(".words.json")]] = p
    pairs = [Pair(p.stem, p, texts.get(p.stem, folder / f"{p.stem}.txt"))
             for p in files if p.suffix.lower() in AUDIO_SUFFIXES]
    stems = [p.name for p in pairs]
    twice = sorted({n for n in stems if stems.count(n) > 1})
    if twice:
        raise S2AGInputError(f"{folder} holds several audio files named {', '.join(twice)} "
                             "(different extensions): their outputs would collide; rename them "
                             "or list them in a --manifest with their own names")
    if not pairs:
        raise S2AGInputError(f"{folder} holds no audio files ({', '.join(AUDIO_SUFFIXES)})")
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
    reader = csv.DictReader(text.splitlines())
    if not reader.fieldnames or not {"audio", "text"} <= {f.strip() for f in reader.fieldnames}:
        raise S2AGInputError(f"{path}: a CSV manifest needs a header with the columns audio,text "
                             "(and optionally name)")
    return [{k.strip(): (v or "").strip() for k, v in row.items() if k} for row in reader]


def pairs_from_manifest(path) -> list[Pair]:
    path = Path(path)
    if not path.is_file():
        raise S2AGInputError(f"the manifest {path} does not exist")
    base = path.parent
    pairs, names = [], set()
    for i, row in enumerate(_manifest_rows(path), start=1):
        where = f"{path} entry {i}"
        if not row.get("audio") or not row.get("text"):
            raise S2AGInputError(f"{where}: needs both 'audio' and 'text'")
        audio = _inside(base / str(row["audio"]), base, f"{where}: audio")
        text = _inside(base / str(row["text"]), base, f"{where}: text")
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
    protected |= {Path(pair.text).resolve() for pair in pairs}
    for pair in pairs:
        paths = {}
        for kind in kinds:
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


# One private folder per pair being written, named for the process that owns it.
RUN_PREFIX = ".s2ag-run-"
_LEGACY_PARTIAL = re.compile(r"^\..+\.(\d+)\.partial(\.[^.]+)+$")  # before run folders


def private_folder(out_dir: Path) -> Path:
    """A new folder inside `out_dir` that only this user can enter (0700): the partial
    outputs are written there, so a link planted in the output folder under a partial's
    name (Blender saves to `<name>@` and renames) cannot redirect a write, and the final
    rename stays on one file system."""
    return Path(tempfile.mkdtemp(prefix=f"{RUN_PREFIX}{os.getpid()}-", dir=out_dir))


def partial_path(final: Path, folder: Path) -> Path:
    """Where an output is written before it is complete, in the pair's private folder: no
    '#' (Blender puts frame numbers there), the suffix last so tools that pick a format by
    extension (Blender, FFmpeg) work."""
    return folder / final.name.replace("#", "_")


def remove_folder(folder: Path) -> None:
    """A private folder and the files in it; links in it are removed, never followed."""
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(folder)


def _alive(pid: int) -> bool:
    if os.name == "nt":
        return True   # os.kill(pid, 0) would terminate the process there: never judge
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True   # someone else's process, or not a pid we can judge: leave it
    return True


def clean_stale(out_dir: Path) -> list[str]:
    """Remove what runs that died (killed, out of power) left in `out_dir`: their private
    folders and, from older versions, their hidden partial files. Names them."""
    removed = []
    for entry in os.scandir(out_dir):
        name = entry.name
        if name.startswith(RUN_PREFIX) and entry.is_dir(follow_symlinks=False):
            pid = name[len(RUN_PREFIX):].split("-", 1)[0]
            if pid.isdigit() and not _alive(int(pid)):
                remove_folder(Path(entry.path))
                removed.append(name)
        elif (m := _LEGACY_PARTIAL.match(name)) and entry.is_file(follow_symlinks=False) \
                and not _alive(int(m.group(1))):
            os.unlink(entry.path)
            removed.append(name)
    return removed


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
