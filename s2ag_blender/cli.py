# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line: `blender -c s2ag ...` (registered by the extension) and
`python -m s2ag_blender ...` (the bpy module). Animates a rig from speech and text, for one
pair or a batch, and writes a .blend, BVH files and an MP4 preview.

Every option and input is checked before anything is written; each pair's outputs are
written into a private folder made for it inside the output folder and moved into place only
when all of them are done, never onto a file that appeared meanwhile (unless --overwrite), so
a failure leaves nothing half-written and nothing of anyone else's replaced. Exit status: 0
all done, 1 some pairs of a batch failed (each is reported with its reason), 2 bad options
or inputs (nothing was done; also a single pair whose speech or text is unusable), 130
interrupted (Ctrl-C or SIGTERM: the pairs finished are kept, the one being written is
removed).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..model_runtime import (atomic_file, batch, bundled, bvh, sphinx_align, styles,
                             subtitles, take_keys, weights)
from ..model_runtime.defaults import DEFAULTS as D
from ..model_runtime.demo import DEMO_SPEECH, DEMO_TEXT
from ..model_runtime.errors import S2AGInputError, failure_message
from ..model_runtime.subtitles import TEXT_SUFFIXES, described_formats
from ..model_runtime.progress_bar import ProgressBar
from ..model_runtime.synthesis import MAX_SAMPLES
from . import audio_source, mannequin, pipeline, preview, rig, weights_cache

PROG = "s2ag"
OUTPUT_KINDS = ("blend", "bvh", "rig_bvh", "mp4")
MAX_INT_PROPERTY = 2**31 - 1   # what Blender's integer settings (the seed, the frame) hold
EXIT_INTERRUPTED = 130   # the shells' code for a run ended by Ctrl-C
_FRACTIONAL_RATES = {23.976: 24, 29.97: 30, 47.952: 48, 59.94: 60}


class UsageError(Exception):
    """Bad options or inputs: reported, exit 2, nothing done."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(f"{message} (see --help)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False,
        description="Animate a rig with S2AG co-speech gestures from speech and its text, "
                    "without a screen.",
        epilog="Inputs: --audio + --text (one pair), --input-folder (audio and text files "
               f"with the same name: a.wav + a{'/'.join(TEXT_SUFFIXES)}), or --manifest (CSV with "
               "columns audio,text[,name] or a JSON list of {\"audio\", \"text\", \"name\"}; "
               "paths relative to the manifest, inside its folder). --demo uses the bundled "
               "speech.\nOutputs go to --out as <name>.blend, <name>.bvh (the generated "
               "10-joint motion), <name>.rig.bvh (the keyed rig, Blender's exporter) and "
               "<name>.mp4. Existing files are refused unless --overwrite.\nExit status: 0 "
               "done, 1 some pairs of a batch failed, 2 bad options or inputs (also a single "
               "pair's unusable speech or text), 130 interrupted (Ctrl-C; "
               "finished pairs are kept).")
    src = ap.add_argument_group("inputs")
    src.add_argument("--audio", type=Path, help="a speech file (WAV, FLAC, OGG, MP3...)")
    src.add_argument("--text", type=Path, help=f"its text: {described_formats()}; untimed "
                     "text is force-aligned by pocketsphinx (the energy aligner where it "
                     "cannot load); without --text the speech is recognised and the words "
                     "saved as <name>.words.json beside the outputs")
    src.add_argument("--require-text", action="store_true",
                     help="refuse speech without a transcript instead of recognising it")
    src.add_argument("--input-folder", type=Path, help="a folder of audio/text pairs")
    src.add_argument("--manifest", type=Path, help="a CSV or JSON list of pairs")
    src.add_argument("--demo", action="store_true",
                     help="the bundled public-domain speech and its transcript")
    src.add_argument("--blend", type=Path, help="a .blend whose rig to animate (it is only "
                     "read; default: the S2AG demo mannequin in an empty scene)")
    src.add_argument("--rig", help="the armature object in --blend (default: the active "
                     "object if it is an armature, else the only armature)")
    out = ap.add_argument_group("outputs")
    out.add_argument("--out", type=Path, help="output folder (must exist and be writable)")
    out.add_argument("--outputs", default="blend",
                     help="comma-separated, any of blend,bvh,rig_bvh,mp4 (default: blend; "
                          "--demo: all)")
    out.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    out.add_argument("--portable-names", action="store_true",
                     help="refuse output names that Windows cannot hold (with : * ? \" < > | "
                     "in them; without this flag they get a warning)")
    out.add_argument("--resolution", default="480x270", help="MP4 size WxH (default 480x270)")
    out.add_argument("--side-by-side", type=int, default=None, metavar="N",
                     help="lay the first N style samples side by side in the MP4 (default 1)")
    out.add_argument("--side-by-side-styles", metavar="LIST",
                     help="one take of each of these styles (comma-separated, as --style takes "
                     "them, e.g. angry,happy,sad) side by side in the MP4, each labelled with "
                     "its name; the takes are written to the other outputs too, --sample picks "
                     "the one the rig plays. Needs mp4 in --outputs")
    out.add_argument("--fps", type=float, help="scene frame rate for keys and video, e.g. 24, "
                     "30, 23.976 (default: the .blend's, or 24)")
    sty = ap.add_argument_group("style")
    sty.add_argument("--style", help="a style stored in the weights, by index, name "
                     "(\"Angry (performer B)\"), label (d1-hdrB/angry) or style word (angry; "
                     "one several performers share means the default's, else name one); "
                     "default: a neutral style; --list-styles lists them")
    sty.add_argument("--list-styles", action="store_true",
                     help="print the weights' styles, their names and labels, the default, "
                     "the file, its licence and the count, and exit")
    sty.add_argument("--samples", type=int, default=None, help="style samples made in one "
                     f"pass, each a take (action) on the rig (default {D.n_samples})")
    sty.add_argument("--sample", type=int, default=D.sample, help="the take the rig plays and the "
                     f"BVH/MP4 show (default {D.sample})")
    sty.add_argument("--seed", type=int, default=D.seed,
                     help="random seed (same seed, same takes)")
    sty.add_argument("--variation", type=float, default=D.variation,
                     help=f"how far takes stray from the style, 0 = its mean (default "
                     f"{D.variation:g})")
    sty.add_argument("--expressiveness", type=float, default=D.expressiveness,
                     help=f"scales motion around the mean pose (default {D.expressiveness:g})")
    sty.add_argument("--mirror", action="store_true", help="swap left and right")
    start = "current" if D.start_from_current else "neutral"
    sty.add_argument("--start-from", choices=("current", "neutral"), default=start,
                     help="current: the take starts in the rig's pose at the start frame and "
                     "eases into talking over --blend-in; neutral: it starts in the model's "
                     f"own talking pose (default {start})")
    sty.add_argument("--blend-in", type=float, default=D.blend_in_s,
                     help="seconds to ease from the current pose into talking (default "
                     f"{D.blend_in_s:g})")
    sty.add_argument("--return-to-start", action="store_true",
                     help="ease back to the starting pose at the end of the speech")
    sty.add_argument("--blend-out", type=float, default=D.blend_out_s,
                     help=f"seconds to ease back with --return-to-start (default "
                     f"{D.blend_out_s:g})")
    sty.add_argument("--seed-bvh", type=Path, help="condition the model on a pose from this "
                     "BVH (default: the model's own talking pose)")
    sty.add_argument("--seed-bvh-frame", type=int, help="its frame (default 0)")
    mdl = ap.add_argument_group("model")
    mdl.add_argument("--model", choices=bundled.NAMES, default=None,
                     help=f"the bundled model: {bundled.described()}")
    mdl.add_argument("--weights", type=Path, help="weights file (.safetensors or the authors' "
                     "checkpoint; default: the bundled --model)")
    mdl.add_argument("--engine", default=D.engine, choices=("auto", "numpy", "torch"),
                     help=f"auto: torch when importable, else numpy (default {D.engine})")
    ap.add_argument("--verbose", action="store_true", help="show Blender's own render log")
    return ap


# --------------------------------------------------------------------------- checking options

@dataclass
class Options:
    args: argparse.Namespace
    pairs: list
    kinds: list
    out_dir: Path
    plan: dict
    resolution: tuple
    fps: tuple | None
    shaping: take_keys.Shaping
    styles: list = field(default_factory=list)   # --side-by-side-styles, as indices
    notes: list = field(default_factory=list)    # how a folder was paired: in the summary
    warnings: list = field(default_factory=list)  # said before the batch starts


def _fps(value: float | None):
    if value is None:
        return None
    if not (math.isfinite(value) and 1 <= value <= 1000):
        raise UsageError(f"--fps must be a frame rate from 1 to 1000 such as 24, 30 or 23.976; "
                         f"got {value}")
    for rate, base in _FRACTIONAL_RATES.items():
        if abs(value - rate) < 1e-3:
            return base, 1.001
    if abs(value - round(value)) < 1e-6:
        return int(round(value)), 1.0
    return int(round(value)), round(value) / value


def _resolution(text: str) -> tuple:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--resolution must be WxH such as 480x270; got '{text}'") from None
    if not (16 <= w <= 7680 and 16 <= h <= 4320):
        raise UsageError(f"--resolution {w}x{h} is out of range (16x16 to 7680x4320)")
    return w + w % 2, h + h % 2   # H.264 needs even sizes


def _pairs(args, notes: list) -> list:
    given = [n for n in ("audio", "input_folder", "manifest", "demo") if getattr(args, n)]
    if len(given) != 1:
        raise UsageError("give one input: --audio with --text, --input-folder, --manifest or "
                         "--demo")
    if args.text is not None and not args.audio:
        raise UsageError("--text goes with --audio; --demo, a folder or a manifest name their "
                         "own texts")
    if args.demo:
        return [batch.Pair("s2ag_demo", DEMO_SPEECH, DEMO_TEXT)]
    if args.audio:
        if args.text is None and args.require_text:
            raise UsageError("--audio needs --text with --require-text (the transcript or "
                             "subtitles of the speech)")
        for flag, path in (("--audio", args.audio), ("--text", args.text)):
            if path is not None and (problem := batch.not_a_file(path)):
                raise UsageError(f"{flag} {path} {problem}")
        return [batch.Pair(args.audio.stem, args.audio, args.text)]
    if args.input_folder:
        return batch.pairs_from_folder(args.input_folder, notes)
    return batch.pairs_from_manifest(args.manifest)


def check_options(args) -> Options:
    resolution, fps = _resolution(args.resolution), _fps(args.fps)
    notes = []
    pairs = _pairs(args, notes)
    named = [args.input_folder, args.manifest, args.out, args.blend, args.weights, args.seed_bvh]
    named += [f for p in pairs for f in (p.audio, p.text) if f is not None]
    if bad := batch.not_utf8(p for p in named if p is not None):
        raise UsageError(f"{', '.join(bad)}: the name is not UTF-8 (it was written in another "
                         "encoding, such as Latin-1), and Blender opens only UTF-8 names; "
                         "rename it (convmv -f latin1 -t utf8 renames such files)")
    kinds = [k.strip().replace("-", "_") for k in
             ("blend,bvh,rig_bvh,mp4" if args.demo and args.outputs == "blend"
              else args.outputs).split(",") if k.strip()]
    unknown = [k for k in kinds if k not in OUTPUT_KINDS]
    if unknown or not kinds:
        raise UsageError(f"--outputs takes blend, bvh, rig_bvh, mp4; got '{args.outputs}'")
    if args.out is None:
        raise UsageError("--out is required: the folder the outputs go to")
    out_dir = batch.check_output_folder(args.out)
    _check_side_by_side_styles(args, kinds)
    if not 1 <= args.samples <= MAX_SAMPLES:
        raise UsageError(f"--samples must be 1-{MAX_SAMPLES}; got {args.samples}")
    if args.side_by_side_styles is None and not 0 <= args.sample < args.samples:
        raise UsageError(f"--sample must be 0-{args.samples - 1} (one of the --samples takes)")
    if not 1 <= args.side_by_side <= args.samples:
        raise UsageError(f"--side-by-side must be 1-{args.samples} (at most --samples)")
    if not all(math.isfinite(v) and v >= 0 for v in (args.variation, args.expressiveness)):
        raise UsageError("--variation and --expressiveness must be finite numbers, 0 or more")
    try:
        shaping = take_keys.Shaping.of_options(args.expressiveness, args.mirror,
                                               args.start_from == "current", args.blend_in,
                                               args.return_to_start, args.blend_out)
    except S2AGInputError as exc:   # --blend-in / --blend-out out of range
        raise UsageError(str(exc)) from None
    if args.rig is not None and args.blend is None:
        raise UsageError("--rig names an armature in --blend; give the .blend too")
    for flag, value in (("--seed", args.seed), ("--seed-bvh-frame", args.seed_bvh_frame)):
        if value is not None and not 0 <= value <= MAX_INT_PROPERTY:
            raise UsageError(f"{flag} must be a whole number from 0 to {MAX_INT_PROPERTY}; "
                             f"got {value}")
    if args.seed_bvh_frame is not None and args.seed_bvh is None:
        raise UsageError("--seed-bvh-frame picks a frame of --seed-bvh; give the BVH file too")
    args.seed_bvh_frame = args.seed_bvh_frame or 0
    for flag, path in (("--blend", args.blend), ("--weights", args.weights),
                       ("--seed-bvh", args.seed_bvh)):
        if path is not None and (problem := batch.not_a_file(path)):
            raise UsageError(f"{flag} {path} {problem}")
    if args.blend is not None and args.blend.suffix.lower() != ".blend":
        raise UsageError(f"--blend {args.blend} is not a .blend file")
    if args.seed_bvh is not None:
        bvh.seed_pose_from_bvh(args.seed_bvh, args.seed_bvh_frame)  # fails now, not per pair
    # The weights load (and the style is found in them) before any pair runs.
    try:
        _key, bundle = weights_cache.bundle_for(_weights_file(args))
    except S2AGInputError as exc:
        raise UsageError(f"--weights: {exc}" if args.weights else str(exc)) from None
    try:
        weights.style_index(bundle, args.style)
        chosen = (styles.style_indices(bundle.speakers, args.side_by_side_styles)
                  if args.side_by_side_styles is not None else [])
    except S2AGInputError as exc:
        flag = "--side-by-side-styles" if args.side_by_side_styles is not None else "--style"
        raise UsageError(f"{flag}: {exc}") from None
    if len(chosen) > MAX_SAMPLES:
        raise UsageError(f"--side-by-side-styles lists {len(chosen)} styles; at most "
                         f"{MAX_SAMPLES} fit in one preview: list fewer")
    if chosen and not 0 <= args.sample < len(chosen):
        raise UsageError(f"--sample must be 0-{len(chosen) - 1}: one of the "
                         f"{len(chosen)} --side-by-side-styles takes")
    # Never overwrite what we read: the .blend, the seed, the weights, the manifest, speech.
    plan = batch.plan_outputs(pairs, out_dir, kinds, args.overwrite,
                              inputs=(args.blend, args.seed_bvh, args.weights, args.manifest))
    warnings = []
    if unportable := batch.unportable_names(pairs):
        problem = (f"the output names {', '.join(unportable)} hold characters that Windows "
                   f"cannot have in a file name ({' '.join(batch.WINDOWS_FORBIDDEN)})")
        if args.portable_names:
            raise UsageError(f"{problem}: rename the audio files, or give the pairs other "
                             "names in a --manifest")
        warnings.append(f"{problem}: they cannot be copied to Windows as they are (pass "
                        "--portable-names to refuse such names)")
    return Options(args, pairs, kinds, out_dir, plan, resolution, fps, shaping, chosen, notes,
                   warnings)


def _check_side_by_side_styles(args, kinds) -> None:
    """--side-by-side-styles against the options it cannot go with; fills in the defaults of
    --samples and --side-by-side."""
    if args.side_by_side_styles is not None:
        clash = [flag for flag, value in (("--side-by-side", args.side_by_side),
                                          ("--samples", args.samples), ("--style", args.style))
                 if value is not None]
        if clash:
            raise UsageError(f"--side-by-side-styles makes one take per listed style: leave "
                             f"out {' and '.join(clash)}")
        if "mp4" not in kinds:
            raise UsageError("--side-by-side-styles lays the styles side by side in the MP4 "
                             "preview: add mp4 to --outputs")
    args.samples = D.n_samples if args.samples is None else args.samples
    args.side_by_side = 1 if args.side_by_side is None else args.side_by_side


# --------------------------------------------------------------------------- one pair

def _fresh_scene(args):
    """The input .blend re-opened, or an empty scene with the demo mannequin; -> armature."""
    if args.blend is not None:
        bpy.ops.wm.open_mainfile(filepath=str(args.blend.resolve()), load_ui=False)
        return _find_rig(args.blend, args.rig)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return mannequin.build(bpy.context)


def _find_rig(blend: Path, name: str | None):
    """The rig in the .blend's open scene (not other scenes' or orphaned armatures)."""
    arms = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE']
    if name:
        obj = bpy.context.scene.objects.get(name)
        if obj is None or obj.type != 'ARMATURE':
            listed = ", ".join(o.name for o in arms) or "none"
            raise UsageError(f"{blend}'s scene has no armature named '{name}' (armatures: "
                             f"{listed})")
        return _checked_rig(blend, obj)
    if not arms:
        raise UsageError(f"{blend} has no armature: add a rig to it, or leave out --blend to "
                         "animate the S2AG demo mannequin")
    active = bpy.context.view_layer.objects.active
    if active is not None and active.type == 'ARMATURE':
        return _checked_rig(blend, active)
    if len(arms) > 1:
        raise UsageError(f"{blend} has several armatures ({', '.join(o.name for o in arms)}): "
                         "pick one with --rig")
    return _checked_rig(blend, arms[0])


def _checked_rig(blend: Path, obj):
    try:
        rig.check_armature(obj)   # a linked rig cannot take keys
    except S2AGInputError as exc:
        raise UsageError(f"{blend}: {exc}") from None
    return obj


NO_SOUND = ("this Blender was built without its audio library (Audaspace), so the speech "
            "is read from the WAV file and the .blend and MP4 carry no sound")


def _add_speech(scene, audio: Path):
    """The speech as a sound strip at the scene's start; None where this Blender cannot make
    sound strips but the runtime reads the file (a WAV on a Blender without Audaspace)."""
    if problem := batch.not_a_file(audio):
        raise S2AGInputError(f"the audio file {audio} {problem}")
    se = scene.sequence_editor or scene.sequence_editor_create()
    strips = se.strips if hasattr(se, "strips") else se.sequences
    used = {s.channel for s in audio_source.sequencer_strips(scene)}
    channel = next(c for c in range(1, 129) if c not in used)
    try:
        return strips.new_sound("S2AG " + audio.stem, str(audio.resolve()), channel,
                                scene.frame_start)
    except RuntimeError as exc:
        if "Audaspace" in str(exc) and audio.suffix.lower() == ".wav":
            return None
        hint = ("this Blender has no audio library: give the speech as a WAV file"
                if "Audaspace" in str(exc) else "convert it to WAV")
        raise S2AGInputError(f"{audio}: Blender cannot open it as sound "
                             f"({str(exc).strip()}); {hint}") from None


def _recognised_track(speech, bar: ProgressBar) -> subtitles.TextTrack:
    """The words pocketsphinx hears in the speech, as a timed text track."""
    words = sphinx_align.recognise(
        speech.samples, progress=lambda d, t: bar.update("recognising", 0.3 * d / t))
    return subtitles.TextTrack(words=tuple(words), source="the recognised words")


def _choices(scene, obj, pair, opts: Options, strip, bar=None) -> pipeline.Choices:
    """The options as the pipeline's Choices for this pair (the speech read from its strip, or
    from the file where this Blender has no audio library; a pair without text: the words
    recognised in it)."""
    a = opts.args
    # The whole file, read as a file (the strip would cut it to whole frames, and its messages
    # would speak of a strip the user never made); the takes are named after the strip.
    speech = audio_source.from_file(str(Path(pair.audio).resolve()), scene.frame_start)
    if strip is not None:
        speech = dataclasses.replace(speech, name=strip.name)
    if pair.text is None:
        if a.require_text:
            raise S2AGInputError(f"{Path(pair.audio).name} has no text file with its name "
                                 "(--require-text): add one, or drop --require-text to "
                                 "recognise the speech")
        track = _recognised_track(speech, bar or ProgressBar(pair.name))
    else:
        track = subtitles.read_text_file(Path(pair.text).resolve())
    return pipeline.Choices(
        obj=obj, speech=speech, track=track, fps=(scene.render.fps, scene.render.fps_base),
        bone_map=rig.mapping_rows(scene.s2ag),   # the mapping saved in the --blend, if any
        weights_path=str(a.weights.resolve()) if a.weights else "",
        model=a.model or D.model, engine=a.engine,
        style=a.style, styles=tuple(opts.styles), n_samples=a.samples, seed=a.seed,
        variation=a.variation,
        shaping=opts.shaping,
        seed_bvh=(str(a.seed_bvh.resolve()), a.seed_bvh_frame) if a.seed_bvh else None,
        chosen_sample=a.sample)


@contextlib.contextmanager
def _own_lines_only(enabled: bool):
    """Keep Blender's own printing (EGL notices, 'Info: Saved ...', a line per rendered frame)
    out of the user's terminal unless --verbose: the C-level stdout and stderr (fds 1 and 2)
    go to the null device, while Python's sys.stdout and sys.stderr, ours, keep the
    terminal."""
    if not enabled:
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    kept = [os.dup(1), os.dup(2)]
    ours = (sys.stdout, sys.stderr)
    sys.stdout = os.fdopen(kept[0], "w", buffering=1, encoding=ours[0].encoding,
                           errors=ours[0].errors, closefd=False)
    sys.stderr = os.fdopen(kept[1], "w", buffering=1, encoding=ours[1].encoding,
                           errors="backslashreplace", closefd=False)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        _flush_c_streams()   # what Blender buffered goes to the null device, not out later
        os.dup2(kept[0], 1)
        os.dup2(kept[1], 2)
        sys.stdout, sys.stderr = ours
        for fd in (*kept, devnull):
            os.close(fd)


def _flush_c_streams() -> None:
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):   # no C library to ask (Windows): skip
        pass


@contextlib.contextmanager
def _signals_end_render(abort):
    """Blender runs Python only in its render handlers while it renders, and prints and
    ignores what they raise, so a Ctrl-C there would be lost and the batch would go on.
    During the render, SIGINT and SIGTERM call `abort` instead, which cleans up and ends the
    process (the render cannot be stopped from Python any other way)."""
    def handler(signum, _frame):
        abort()
    before = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in before.items():
            signal.signal(sig, old)


def _export_rig_bvh(obj, path: Path, first: int, last: int) -> None:
    """Blender's BVH exporter on the keyed rig (its 'BVH Exported' print kept quiet)."""
    import addon_utils
    if not addon_utils.check("io_anim_bvh")[1]:   # Blender's BVH add-on, on by default
        addon_utils.enable("io_anim_bvh", default_set=False)
    view_layer = bpy.context.view_layer
    for o in view_layer.objects:
        o.select_set(False)
    view_layer.objects.active = obj
    obj.select_set(True)
    with contextlib.redirect_stdout(io.StringIO()):
        ret = bpy.ops.export_anim.bvh(filepath=str(path), check_existing=False,
                                      frame_start=first, frame_end=last, rotate_mode='NATIVE',
                                      root_transform_only=False)
    if ret != {'FINISHED'} or not path.is_file():
        raise batch.OutputFailed(f"Blender's BVH exporter did not write {path.name}")


# Data whose file paths a .blend stores: (collection, path property).
_PATH_DATA = (("images", "filepath"), ("sounds", "filepath"), ("movieclips", "filepath"),
              ("fonts", "filepath"), ("volumes", "filepath"), ("cache_files", "filepath"),
              ("texts", "filepath"), ("libraries", "filepath"))


def _path_holders():
    """(owner, property) of every local file path: data-blocks and sequencer strips."""
    for collection, attr in _PATH_DATA:
        for owner in getattr(bpy.data, collection, ()):
            if getattr(owner, "library", None) is None:   # a linked one's is in its library
                yield owner, attr
    for scene in bpy.data.scenes:
        se = scene.sequence_editor
        for strip in (getattr(se, "strips_all", None) or getattr(se, "sequences_all", ())
                      if se else ()):
            for attr in ("filepath", "directory"):   # movie strips; image strips
                if hasattr(strip, attr):
                    yield strip, attr


def _save_blend(path: Path, final: Path, speech=None) -> None:
    """Save a copy of the open file at `path` (in the private folder) whose relative paths
    are right where it ends up, `final`. Blender would make them relative to the folder it
    saves into, one level below `final`'s; instead every path is made absolute, the relative
    ones (and, as Blender's preference says, those of a file never saved and the speech)
    relative to `final`'s folder, saved as they are, and put back afterwards."""
    holders = list(_path_holders())
    relative = {i for i, (owner, attr) in enumerate(holders)
                if (getattr(owner, attr) or "").startswith("//")}
    if bpy.data.filepath:   # the --blend's own relative paths (textures), against its folder
        with contextlib.redirect_stdout(io.StringIO()):
            bpy.ops.file.make_paths_absolute()
    make_relative = bpy.context.preferences.filepaths.use_relative_paths
    before, base = [], str(final.parent)
    for i, (owner, attr) in enumerate(holders):
        value = getattr(owner, attr)
        if not value or value.startswith("<"):   # '<builtin>' fonts
            continue
        absolute = os.path.normpath(bpy.path.abspath(value))
        new = absolute
        if i in relative or (make_relative and (not bpy.data.filepath or owner == speech)):
            with contextlib.suppress(ValueError):   # another drive: stays absolute
                new = "//" + Path(os.path.relpath(absolute, base)).as_posix()
        if attr == "directory" and not new.endswith(("/", "\\")):
            new += "/"
        if new != value:
            before.append((owner, attr, value))
            setattr(owner, attr, new)
    try:
        with contextlib.redirect_stdout(io.StringIO()):   # its 'Info: Saved copy as'
            bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True, check_existing=False,
                                        relative_remap=False)
    finally:
        for owner, attr, value in reversed(before):
            setattr(owner, attr, value)


def scene_frames(seconds: float, rate: float) -> int:
    """Scene frames that cover the speech: the last one is the frame the speech ends in."""
    return max(math.ceil(seconds * rate - 1e-6), 1)


def run_pair(pair, opts: Options, bar: ProgressBar,
             abort=lambda: os._exit(EXIT_INTERRUPTED)) -> dict:
    """Animate one pair and write its outputs; returns what was written. All or nothing.
    `abort()` ends the process when a signal comes while the MP4 renders."""
    a = opts.args
    obj = _fresh_scene(a)
    scene = bpy.context.scene
    strip = _add_speech(scene, Path(pair.audio))
    bar.update("reading", 0.0)
    if opts.fps is not None:
        scene.render.fps, scene.render.fps_base = opts.fps
    choices = _choices(scene, obj, pair, opts, strip, bar)
    job = pipeline.prepare(bpy.context, saving="blend" in opts.plan[pair.name],
                           choices=choices)
    sizes = _disk_estimate(opts, pair, job, obj)
    batch.check_disk(opts.out_dir, sizes)   # before generating: it clearly will not fit
    needed = sum(sizes.values())
    lo = 0.3 if pair.text is None else 0.0
    motion = pipeline.run(job, progress=lambda d, t: bar.update("generating",
                                                                lo + (0.6 - lo) * d / t))
    bar.update("keying", 0.6)
    written = pipeline.write(job, motion)
    rate = audio_source.scene_fps(scene)
    first = job.frame_start
    duration = len(job.request.speech) / job.request.sample_rate
    last = first + scene_frames(duration, rate) - 1
    scene.frame_start, scene.frame_end = first, last
    for w in job.warnings + ([NO_SOUND] if strip is None else []):
        bar.stream.write(f"{bar.label} warning: {w}\n")

    finals = opts.plan[pair.name]
    folder = batch.private_folder(opts.out_dir)
    partials = {k: batch.partial_path(p, folder) for k, p in finals.items()}
    render_s = None
    try:
        try:
            if batch.RECOGNISED_WORDS in partials:
                found = json.dumps(sphinx_align.words_json(choices.track.words), indent=1)
                atomic_file.write_atomically(partials[batch.RECOGNISED_WORDS],
                                             lambda f: f.write(found + "\n"), text=True)
            if "bvh" in partials:
                bvh.write_text(partials["bvh"], take_keys.take_bvh_text(
                    motion, job.bundle.mean_dir_vec, job.shaping, a.sample), overwrite=True)
            if "rig_bvh" in partials:
                _export_rig_bvh(obj, partials["rig_bvh"], first, last)
            if "blend" in partials:
                bar.update("saving .blend", 0.65)
                _save_blend(partials["blend"], finals["blend"],
                            speech=strip.sound if strip is not None else None)
            if "mp4" in partials:
                render_s = _render_preview(scene, obj, job, written, (first, last), opts,
                                           partials["mp4"], bar,
                                           lambda: (batch.remove_folder(folder), abort()))
        except Exception as exc:   # ENOSPC, EFBIG: from Python, or in a Blender error's text
            if batch.is_disk_error(exc):
                raise batch.disk_full(opts.out_dir, needed) from None
            raise
        bar.update("checking", 1.0)
        batch.check_outputs(partials, opts.out_dir, needed)   # before anything is replaced
        batch.commit(partials, finals, replaceable=finals.values() if a.overwrite else ())
    finally:
        batch.remove_folder(folder)
    info = {"frames": last - first + 1, "fps": rate, "takes": len(written),
            "style": ", ".join(_style_names(job.bundle, opts.styles or job.take_styles[:1])),
            "words": (f"{len(choices.track.words)} words recognised by pocketsphinx"
                      if pair.text is None else job.alignment.describe()),
            "outputs": {k: str(p) for k, p in finals.items()}}
    if render_s is not None:
        info["render_fps"] = (last - first + 1) / render_s
    return info


def _render_preview(scene, obj, job, written, frames, opts, path: Path, bar, abort) -> float:
    """The MP4 preview at `path`; the seconds its render took."""
    first, last = frames
    preview.stage(scene, obj, job.mapping, written, frames, opts.resolution,
                  side_by_side=len(opts.styles) or opts.args.side_by_side,
                  labels=_style_names(job.bundle, opts.styles) or None)
    n = last - first + 1
    t0 = time.perf_counter()
    with _signals_end_render(abort):
        preview.render_mp4(scene, path, on_frame=lambda f: bar.update(
            "rendering", 0.7 + 0.3 * (f - first + 1) / n))
    if not path.is_file():
        raise batch.OutputFailed("the preview render wrote no video")
    return max(time.perf_counter() - t0, 1e-6)


def _disk_estimate(opts: Options, pair, job, obj) -> dict:
    """The least disk space each of the pair's outputs will take (batch.disk_estimate)."""
    a = opts.args
    blend_in = a.blend.stat().st_size if a.blend is not None else 0
    width, height = opts.resolution
    return batch.disk_estimate(
        opts.plan[pair.name], len(job.request.speech) / job.request.sample_rate,
        job.fps[0] / job.fps[1], job.request.n_samples,
        len({b for b in job.mapping.values() if b}), len(obj.data.bones), width * height,
        blend_in, model_fps=job.bundle.config.fps)


# --------------------------------------------------------------------------- main

def _standard_streams() -> None:
    """Run with stdin, stdout or stderr closed (`>&-`, `2>&-`): the closed ones are opened on
    the null device, so our messages and Blender's own printing go nowhere instead of
    failing, and no file opened later takes their place."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
    if sys.stdout is None:
        sys.stdout = open(os.devnull, "w", encoding="utf-8")
    if sys.stderr is None:
        sys.stderr = open(os.devnull, "w", encoding="utf-8")


def _reader_gone() -> None:
    """The reader of stdout went away (`| head`, `| true`): what is left to print goes to the
    null device, so neither a later print nor the flush at exit fails."""
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, sys.stdout.fileno())
    os.close(null)


def _refused(exc) -> int:
    """Bad options or inputs before anything ran: the message, exit 2."""
    print(f"{PROG}: error: {exc}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _standard_streams()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except UsageError as exc:
        return _refused(exc)
    if args.list_styles:
        return _list_styles(args)
    if hasattr(signal, "SIGXFSZ"):   # past `ulimit -f` a write fails (EFBIG), not the process
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    with _own_lines_only(not args.verbose):
        return _run(args)


def _weights_file(args) -> Path:
    """--weights, or the bundled --model."""
    if args.weights is not None and args.model is not None:
        raise UsageError("--model picks a bundled model and --weights a file: give one of them")
    return weights_cache.weights_file(str(args.weights.resolve()) if args.weights else "",
                                      args.model or D.model)


def _style_names(bundle, indices) -> list[str]:
    names = styles.display_names(bundle.speakers)
    return [names[i] for i in indices]


def _list_styles(args) -> int:
    """The styles --style accepts, by index and name, under the weights' name and licence."""
    try:
        path = _weights_file(args)
        _key, bundle = weights_cache.bundle_for(path)
    except (S2AGInputError, UsageError) as exc:
        return _refused(exc)
    licence = bundle.provenance.get("licence", "not stated in the file")
    try:
        print(f"{path.name}: {len(bundle.speakers)} styles; licence: {licence}")
        names, default = styles.display_names(bundle.speakers), styles.default_style(
            bundle.speakers)
        width = max(map(len, names), default=0)
        for i, (name, label) in enumerate(zip(names, bundle.speakers)):
            mark = "  (default)" if i == default else ""
            print(f"  {i:3d}  {name:{width}s}  {label}{mark}")
        if names != list(bundle.speakers):
            print("Performers are groups inferred from the capture files (the dataset names "
                  "none). --style and --side-by-side-styles take an index, a name, a label or "
                  "a style word.")
        sys.stdout.flush()
    except BrokenPipeError:   # piped into `head`: the reader has what it wanted
        _reader_gone()
    return 0


def _run(args) -> int:
    """Check every option, then the batch; the exit status."""
    try:
        opts = check_options(args)
        if args.blend is not None:
            _fresh_scene(args)   # a .blend without a (the) rig fails before anything runs
    except (UsageError, S2AGInputError) as exc:
        return _refused(exc)
    stale = batch.clean_stale(opts.out_dir)
    for name in stale.removed:
        print(f"{PROG}: removed {name}, left by a run that ended without finishing",
              file=sys.stderr)
    for name in stale.left:
        print(f"{PROG}: left {name} in {opts.out_dir}: it holds no lock to tell whether the "
              "run that made it is still going (an older version's, or a file system "
              "without locks); remove it once no run is writing there", file=sys.stderr)
    for warning in opts.warnings:
        print(f"{PROG}: warning: {warning}", file=sys.stderr)
    done = _Progress(opts, time.perf_counter())

    def abort():   # a signal while an MP4 renders: the summary, then out (see run_pair)
        done.interrupted = True
        done.report()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)

    previous_term = signal.signal(signal.SIGTERM, _terminate)
    try:
        _run_batch(opts, done, abort)
    except KeyboardInterrupt:   # Ctrl-C or SIGTERM: this pair's partial files are gone
        done.interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    done.report()
    if done.interrupted:
        return EXIT_INTERRUPTED
    if done.failed and len(opts.pairs) == 1 and done.bad_input:
        return 2   # the one pair's own speech or text was unusable: a bad input, nothing done
    return 1 if done.failed else 0


def _run_batch(opts: Options, done, abort) -> None:
    for i, pair in enumerate(opts.pairs, start=1):
        bar = ProgressBar(f"[{i}/{len(opts.pairs)}] {pair.name}")
        t = time.perf_counter()
        try:
            info = run_pair(pair, opts, bar, abort)
        except Exception as exc:  # bad input, a full disk, a bug or a Blender error: go on
            reason = failure_message(exc, expected=(UsageError, batch.OutputFailed))
            bar.done(f"FAILED: {reason}")
            done.failed.append((pair.name, reason))
            # a file that appeared meanwhile is a clash with another writer, and a full disk
            # or a broken write is no fault of the input: neither is bad input
            done.bad_input = (isinstance(exc, (S2AGInputError, UsageError))
                              and not isinstance(exc, batch.OutputAppeared))
            continue
        rendered = (f", video rendered at {info['render_fps']:.1f} frames/s"
                    if "render_fps" in info else "")
        bar.done(f"done in {time.perf_counter() - t:.1f} s: {info['takes']} takes of "
                 f"style {info['style']}, "
                 f"{info['frames']} frames at {info['fps']:g} fps{rendered}; "
                 f"{info['words']}")
        done.results.append((pair.name, info))


def _terminate(signum, _frame):
    """SIGTERM ends the batch like Ctrl-C does: the pair being written is cleaned up."""
    raise KeyboardInterrupt


@dataclass
class _Progress:
    opts: Options
    t0: float
    results: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    interrupted: bool = False
    bad_input: bool = False     # a pair failed on its own inputs (not on a bug)

    def report(self) -> None:
        try:
            self._print_summary()
            sys.stdout.flush()
        except BrokenPipeError:   # `| true`: the outputs are written, the summary unread
            _reader_gone()

    def _print_summary(self) -> None:
        n = len(self.opts.pairs)
        stopped = (f", interrupted: {n - len(self.results) - len(self.failed)} not done"
                   if self.interrupted else "")
        print(f"{PROG}: {len(self.results)} of {n} done, {len(self.failed)} failed{stopped}, "
              f"{time.perf_counter() - self.t0:.1f} s")
        for name, info in self.results:
            for kind, path in info["outputs"].items():
                print(f"  {name}: {kind:8s} {path}")
            if not info["words"].startswith("words aligned by pocketsphinx"):
                print(f"  {name}: {info['words']}")   # no transcript, or the fallback aligner
        for name, reason in self.failed:
            print(f"  {name}: FAILED: {reason}")
        for note in self.opts.notes:
            print(f"  note: {note}")
