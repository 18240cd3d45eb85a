# SPDX-License-Identifier: GPL-3.0-or-later
"""Add-on benchmark: 60 s of real speech -> 8 keyed takes on a Rigify-style rig, end to end.

Builds the extension zip, installs it into bpy in a fresh subprocess (Blender's profile
folders in a temporary directory, the source tree out of sight, as the add-on tests do),
builds the metarig-named A-pose rig of tests/keyframes_bpy_helper.py, adds the speech as a
sound strip and its plain-text transcript as the text file (aligned automatically), and times
`bpy.ops.s2ag.animate()` with 8 style samples on the numpy engine; then the pipeline's three
steps called one by one (prepare: audio decode + inputs; run: alignment, features, synthesis;
write: retargeting + keys); then `animate()` again with the same words already timed (a
.words.json, as a recogniser exports it), where no alignment runs. The 1 s target is the
timed transcript's: a plain text's alignment has its own limit (3 s for 60 s). Prints one
table. The bulk-keys vs keyframe_insert comparison is
bench_keys.py's. Run by hand:

    .venv/bin/python bench/bench_addon.py [--seconds 60] [--samples 8] [--repeats 3]
        [--model s2ag|raw_wave]
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MANIFEST = REPO.parent / "shared" / "data" / "speech" / "manifest.json"
MODULE = "bl_ext.user_default.s2ag"
IN_BPY = "--in-bpy"   # argv[2] of the subprocess: run the bpy half of this file
TARGET_S = 1.0


# --- this process: the zip, the speech, the weights ----------------------------------------

def _runtime():
    sys.path.insert(0, str(REPO))
    sys.path.insert(0, str(REPO / "tests"))
    return importlib.import_module("model_runtime.audio")


def _write_wav(path: Path, samples, rate: int = 16000) -> None:
    import wave

    import numpy as np
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes((np.clip(samples, -1, 1) * 32767).astype("<i2").tobytes())


def _pick_clips(manifest: Path, seconds: float) -> list:
    """Clips in manifest order, skipping any that would overrun `seconds`."""
    clips, total = [], 0.0
    for clip in json.loads(manifest.read_text())["clips"]:
        if total + clip["duration_s"] <= seconds:
            clips.append(clip)
            total += clip["duration_s"]
    return clips


def write_speech(work: Path, seconds: float, manifest: Path) -> tuple:
    """(wav, txt, clip count, seconds of speech): the clips at 16 kHz with the rest of
    `seconds` spread as equal pauses between them, and their transcripts in order."""
    import numpy as np
    audio = _runtime()
    clips = _pick_clips(manifest, seconds)
    waves = [audio.load_speech(manifest.parent / c["path"])[0] for c in clips]
    spoken = sum(len(w) for w in waves)
    gap = np.zeros((int(seconds * 16000) - spoken) // max(len(waves) - 1, 1), np.float32)
    parts = [p for w in waves for p in (w, gap)][:-1]
    samples = np.concatenate(parts)
    samples = np.pad(samples, (0, int(seconds * 16000) - len(samples)))
    wav, txt = work / "speech60.wav", work / "speech60.txt"
    _write_wav(wav, samples)
    txt.write_text(" ".join(c["transcript"] for c in clips) + "\n", encoding="utf-8")
    return wav, txt, len(clips), spoken / 16000


def bundled_weights() -> dict:
    _runtime()
    from model_runtime.generate import BUNDLED_WEIGHTS
    return BUNDLED_WEIGHTS


def weights_file(work: Path, transcript: str, model: str) -> tuple[Path, bool]:
    """(path, bundled?): the bundled model's weights, else an untrained compact bundle."""
    path = bundled_weights()[model]
    if path.is_file():
        return path, True
    from model_runtime.untrained import untrained_bundle
    from model_runtime.weights import save_bundle
    return save_bundle(untrained_bundle(transcript), work / "untrained.safetensors"), False


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--manifest", type=Path, default=MANIFEST)
    ap.add_argument("--model", choices=tuple(bundled_weights()), default="s2ag",
                    help="the bundled model to time")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="s2ag-bench-addon-") as tmp:
        tmp = Path(tmp)
        (tmp / "dist").mkdir()
        (tmp / "work").mkdir()
        _runtime()
        from addon_support import build_zip, run_driver
        zip_path, t_zip = _timed(build_zip, tmp / "dist")
        speech, t_speech = _timed(write_speech, tmp, args.seconds, args.manifest)
        wav, txt, n_clips, spoken = speech
        (weights, bundled), t_weights = _timed(weights_file, tmp, txt.read_text(), args.model)
        r, t_sub = _timed(lambda: run_driver(
            Path(__file__), zip_path, tmp / "work", IN_BPY, weights, wav, txt,
            args.samples, args.repeats, timeout=240)[0])
    report(args, r, bundled, weights, n_clips, spoken,
           {"zip": t_zip, "speech": t_speech, "weights": t_weights, "bpy": t_sub})
    return 0


# --- the report --------------------------------------------------------------------------

def _yes(seconds: float) -> str:
    return "yes" if seconds <= TARGET_S else "NO"


def _env_line(env: dict) -> str:
    blas = env["blas"] or [{"internal_api": "none found by threadpoolctl"}]
    pools = "; ".join(f"{b.get('internal_api')} {b.get('version', '')} core "
                      f"{b.get('architecture', '?')}, {b.get('num_threads', '?')} threads"
                      for b in blas)
    return (f"numpy {env['numpy']} | {pools} | bpy {env['bpy']} | Python {env['python']} | "
            f"{env['cpus']} CPUs, OMP_NUM_THREADS={env['omp']} | {platform.machine()}")


def _weights_lines(bundled: bool, weights: Path) -> list:
    if bundled:
        return [f"weights: the bundled {weights.relative_to(REPO)}"]
    bar = "!" * 98
    return [bar,
            "!!! NO BUNDLED WEIGHTS: this tree has no trained model of that name.",
            "!!! Timed with an UNTRAINED compact bundle (model_runtime.untrained, saved with",
            "!!! weights.save_bundle): the compact preset's layers and sizes, random values,",
            "!!! a vocabulary of this transcript only. The motion is meaningless; rerun this",
            "!!! bench once the trained weights are bundled.",
            bar]


def _row(label: str, times: list) -> str:
    best, median = min(times), statistics.median(times)
    return f"| {label:<52} | {best:8.3f} | {median:8.3f} |"


def _rows(r: dict, k: int) -> list:
    st = r["stages"]
    summed = [a + b + c for a, b, c in zip(st["prepare"], st["run"], st["write"])]
    synth = [a - b - c for a, b, c in zip(st["run"], st["align"], st["features"])]
    return [
        _row("prepare: audio decode + inputs + rig probe", st["prepare"]),
        _row("  of which: audio decode (aud) + 16 kHz check", st["audio"]),
        _row("run: text alignment + features + synthesis", st["run"]),
        _row("  of which: text alignment (pocketsphinx, plain text)", st["align"]),
        _row("  of which: audio + word features, all windows", st["features"]),
        _row(f"  of which: synthesis, numpy engine, K={k} (the rest)", synth),
        _row(f"write: retarget + bulk keys, {k} takes", st["write"]),
        _row("prepare + run + write", summed),
        _row("animate() end to end, plain text (aligned)", r["animate"]),
        _row("animate() end to end, timed words (.words.json)", r["animate_timed"])]


def report(args, r: dict, bundled: bool, weights: Path, n_clips: int, spoken: float,
           setup: dict) -> None:
    anim = r["animate_timed"]
    best, median = min(anim), statistics.median(anim)
    print(_env_line(r["env"]))
    print(f"after enabling the add-on: OpenBLAS core {r['blas_core']}"
          + (f" ({r['blas_line']})" if r["blas_line"] else " (left as OpenBLAS chose it)"))
    print("machine: a shared 2-core VM (other jobs may run beside this one: expect noise)")
    print("\n".join(_weights_lines(bundled, weights)))
    print(f"speech: {args.seconds:g} s WAV at 16 kHz = {n_clips} public-domain clips "
          f"({spoken:.1f} s spoken, the rest as pauses between them); plain-text transcript, "
          f"{r['words']} words, aligned automatically; then those words timed, as a "
          ".words.json")
    print(f"rig: '{r['rig']}' (Rigify metarig names, A-pose), {r['mapped']} of 9 joints mapped, "
          f"{r['fps']:g} fps; {args.samples} style samples, engine 'numpy'; "
          f"{r['keys']:,} keys per run ({r['frames']} frames per take)")
    print(f"setup, not timed against the target: zip {setup['zip']:.1f} s, speech "
          f"{setup['speech']:.1f} s, weights {setup['weights']:.1f} s, bpy subprocess "
          f"{setup['bpy']:.1f} s (install {r['install']:.1f} s); weights load + numpy engine "
          f"build before the first run {r['cold_load']:.3f} s (cached by the add-on after)")
    print()
    print(f"| {'stage (' + str(args.repeats) + ' runs each, new takes every run)':<52} | "
          f"{'best s':>8} | {'median s':>8} |")
    print(f"|{'-' * 54}|{'-' * 10}|{'-' * 10}|")
    print("\n".join(_rows(r, args.samples)))
    print(f"| {'target: end to end, timed words <= 1 s':<52} | {_yes(best):>8} | "
          f"{_yes(median):>8} |")
    print()
    print(f"1 s target, s2ag.animate end to end with timed words: best {best:.3f} s -> {_yes(best)}, "
          f"median {median:.3f} s -> {_yes(median)}"
          + ("" if bundled else " (UNTRAINED weights)"))


# --- the bpy subprocess ------------------------------------------------------------------

def _install(bpy, zip_path: str):
    ret = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                   enable_on_install=True)
    assert ret == {'FINISHED'} and MODULE in bpy.context.preferences.addons, ret
    return importlib.import_module(f"{MODULE}.s2ag_blender.pipeline")


def _rig_builders(repo: Path):
    """tests/keyframes_bpy_helper.py, loaded by path (the source package stays unimported)."""
    path = repo / "tests" / "keyframes_bpy_helper.py"
    spec = importlib.util.spec_from_file_location("keyframes_bpy_helper", path)
    helper = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(helper)
    return helper


def _scene(bpy, repo: Path, weights: str, wav: str, txt: str, k: int):
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    obj = _rig_builders(repo).rigify_style()
    scene.sequence_editor_create().strips.new_sound("speech60", wav, 1, 1)
    s = scene.s2ag
    s.target, s.audio_source, s.sound_strip = obj, 'STRIP', "speech60"
    s.text_source, s.text_file = 'FILE', txt
    s.n_samples, s.engine, s.weights_path = k, 'numpy', weights
    assert bpy.ops.s2ag.detect_bones() == {'FINISHED'}
    return obj


def _animate_once(bpy) -> float:
    before = len(bpy.data.actions)
    t0 = time.perf_counter()
    ret = bpy.ops.s2ag.animate('EXEC_DEFAULT')
    seconds = time.perf_counter() - t0
    k = bpy.context.scene.s2ag.n_samples
    assert ret == {'FINISHED'} and len(bpy.data.actions) == before + k, ret
    return seconds


def _fcurves(action):
    from bpy_extras import anim_utils
    return anim_utils.action_get_channelbag_for_slot(action, action.slots[0]).fcurves


def _stages_once(bpy, pipeline) -> tuple[dict, list, list]:
    """One prepare / run / write, each timed; the sub-steps timed again on their own."""
    ctx = bpy.context
    mr = f"{MODULE}.model_runtime"
    gen, syn = (importlib.import_module(f"{mr}.{m}") for m in ("generate", "synthesis"))
    vocab_cls = importlib.import_module(f"{mr}.text").Vocab
    t = {}
    _, t["audio"] = _timed(pipeline.audio_source.gather, ctx.scene, ctx.scene.s2ag)
    job, t["prepare"] = _timed(pipeline.prepare, ctx)
    motion, t["run"] = _timed(pipeline.run, job)
    written, t["write"] = _timed(pipeline.write, job, motion)
    req = job.request
    wav = gen.load_speech(req.speech, req.sample_rate)
    (words, how), t["align"] = _timed(gen.aligned_words, req.text, wav)
    if how.method != "pocketsphinx":
        print(f"note: the words were aligned by the {how.method} aligner", file=sys.stderr)
    geometry = syn.WindowGeometry.of(job.bundle.config)
    windows = syn.plan_windows(len(wav), geometry=geometry)
    _, t["features"] = _timed(syn.window_inputs, wav, words, vocab_cls.from_list(
        job.bundle.vocab), windows, job.bundle.config.hears_waveform, geometry)
    return t, written, words


def _env(bpy) -> dict:
    import numpy as np
    try:
        from threadpoolctl import threadpool_info
        blas = [p for p in threadpool_info() if p.get("user_api") == "blas"]
    except ImportError:
        blas = []
    return {"numpy": np.__version__, "blas": blas, "bpy": bpy.app.version_string,
            "python": platform.python_version(), "cpus": os.cpu_count(),
            "omp": os.environ.get("OMP_NUM_THREADS", "unset")}


def in_bpy(zip_path, weights, wav, txt, k, repeats) -> int:
    import bpy
    k, repeats = int(k), int(repeats)
    r = {"env": _env(bpy)}
    pipeline, r["install"] = _timed(_install, bpy, zip_path)
    blas = importlib.import_module(f"{MODULE}.model_runtime.blas_kernels")
    r["blas_line"], r["blas_core"] = blas.last_line(), blas.current_core() or "not found"
    obj = _scene(bpy, REPO, weights, wav, txt, k)
    cache = pipeline.weights_cache
    cache._bundles.clear()   # cold, whatever the panel's callbacks may have read already
    cache._engines.clear()
    t0 = time.perf_counter()
    key, bundle = cache.bundle_for(Path(weights))
    cache.engine_for(key, bundle, 'numpy')
    r["cold_load"] = time.perf_counter() - t0
    r["animate"] = [_animate_once(bpy) for _ in range(repeats)]
    runs = [_stages_once(bpy, pipeline) for _ in range(repeats)]
    r["stages"] = {name: [t[name] for t, _, _ in runs] for name in runs[0][0]}
    written, words = runs[-1][1], runs[-1][2]
    timed = Path(txt).with_suffix(".words.json")
    timed.write_text(json.dumps({"words": [{"word": w.word, "start": w.start, "end": w.end}
                                           for w in words]}))
    bpy.context.scene.s2ag.text_file = str(timed)
    r["animate_timed"] = [_animate_once(bpy) for _ in range(repeats)]
    r["keys"] = sum(len(fc.keyframe_points) for a in written for fc in _fcurves(a))
    r["frames"] = int(written[0].frame_range[1] - written[0].frame_range[0]) + 1
    r["words"], r["rig"], r["fps"] = len(words), obj.name, bpy.context.scene.render.fps
    r["mapped"] = sum(1 for row in bpy.context.scene.s2ag.bone_map if row.bone)
    print("RESULT:" + json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    if sys.argv[2:3] == [IN_BPY]:
        sys.exit(in_bpy(sys.argv[1], *sys.argv[3:8]))
    sys.exit(main())
