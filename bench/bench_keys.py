# SPDX-License-Identifier: GPL-3.0-or-later
"""Keyframe benchmark: 60 s of motion x 8 style samples onto a Rigify-style rig in bpy.

Times the retargeting (`rig.probe` reading the evaluated rig, then directions
-> quaternions solved at the scene rate, all takes in one batch) and the keyframe
writing, bulk `write_take` against per-key `keyframe_insert` on the same keys, and prints a
table. The motion is synthetic (8 phase-shifted arm-swing takes): this measures the Blender
side, not the network (bench_runtime.py does that). Run by hand:

    .venv/bin/python bench/bench_keys.py [--seconds 60] [--samples 8] [--fps 24]

bpy runs in this process with its profile folders in a temporary directory.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

for _var in ("BLENDER_USER_RESOURCES", "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS"):
    os.environ.setdefault(_var, tempfile.mkdtemp(prefix="s2ag-bench-"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(REPO / "tests"))
import keyframes_bpy_helper as rigs  # noqa: E402  (the test rigs, and the package loader)


def motions(seconds: float, samples: int, model_fps: float) -> np.ndarray:
    """(K, F, 9, 3) TED directions at model_fps: the mean pose with swinging arms, per sample."""
    from model_runtime.skeleton import TED_MEAN_DIR_VEC
    frames = int(seconds * model_fps)
    t = np.arange(frames)[None, :, None] / model_fps
    phase = np.arange(samples)[:, None, None] * 0.7
    d = np.broadcast_to(TED_MEAN_DIR_VEC.reshape(1, 1, 9, 3), (samples, frames, 9, 3)).copy()
    d = d.astype(np.float64)
    for bone, freq in ((4, 0.6), (5, 0.5), (7, 0.55), (8, 0.45)):
        d[:, :, bone, 0] += 0.6 * np.sin(2 * np.pi * freq * t[..., 0] + phase[..., 0])
        d[:, :, bone, 2] += 0.5 * np.cos(2 * np.pi * freq * t[..., 0] + phase[..., 0])
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def keyframe_insert_baseline(obj, action_name: str, bone_quats, frame_start: float):
    """The same keys as write_take (already at the scene rate), one `keyframe_insert` per key.

    Assigns the new action while inserting, then puts the rig's action and pose back.
    """
    n = len(next(iter(bone_quats.values())))
    ad = obj.animation_data or obj.animation_data_create()
    before = (ad.action, getattr(ad, "action_slot", None))
    pose = {b: tuple(obj.pose.bones[b].rotation_quaternion) for b in bone_quats}
    action = bpy.data.actions.new(str(action_name))
    ad.action = action
    try:
        bones = [(obj.pose.bones[b], q) for b, q in bone_quats.items()]
        for k in range(n):
            for pb, q in bones:
                pb.rotation_quaternion = q[k]
                for i in range(4):
                    pb.keyframe_insert("rotation_quaternion", index=i,
                                       frame=float(frame_start) + k, group=pb.name)
    finally:
        ad.action = before[0]
        if before[0] is not None and before[1] is not None:
            ad.action_slot = before[1]
        for b, q in pose.items():
            obj.pose.bones[b].rotation_quaternion = q
    action.use_fake_user = True
    return action


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--fps", type=float, default=24.0)
    ap.add_argument("--fps-base", type=float, default=1.0)
    args = ap.parse_args(argv)

    sys.path.insert(0, str(REPO))
    keyframes, rig, retarget, bone_map, _ = rigs.load_package(REPO)
    rigs.keyframes, rigs.rig, rigs.retarget, rigs.bone_map = keyframes, rig, retarget, bone_map
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = rigs.rigify_style()
    names = [b.name for b in obj.data.bones]
    parents = {b.name: (b.parent.name if b.parent else None) for b in obj.data.bones}
    rate = args.fps / args.fps_base
    from model_runtime.config import ModelConfig
    model_fps = ModelConfig().fps   # the bundled models' frame rate
    ted = motions(args.seconds, args.samples, model_fps)

    t0 = time.perf_counter()
    mapping = bone_map.detect(names, parents)
    t_detect = time.perf_counter() - t0
    t0 = time.perf_counter()
    rig.probe(obj, mapping)
    t_probe = time.perf_counter() - t0
    t0 = time.perf_counter()
    frame = retarget.character_frame(rig.rest(obj, mapping), mapping)
    takes = rigs.retarget_object(obj, mapping, ted, frame, rate, model_fps)   # all K at once
    t_retarget = time.perf_counter() - t0
    per_take = [{b: q[k] for b, q in takes.items()} for k in range(args.samples)]

    t0 = time.perf_counter()
    bulk = [keyframes.write_take(obj, f"bulk {k}", q, 1, args.fps, args.fps_base)
            for k, q in enumerate(per_take)]
    t_bulk = time.perf_counter() - t0

    t0 = time.perf_counter()
    slow = [keyframe_insert_baseline(obj, f"insert {k}", q, 1) for k, q in enumerate(per_take)]
    t_insert = time.perf_counter() - t0

    n_keys = sum(len(fc.keyframe_points) for a in bulk for fc in _fcurves(a))
    n_keys_insert = sum(len(fc.keyframe_points) for a in slow for fc in _fcurves(a))
    same = all(_same_keys(a, b) for a, b in zip(bulk, slow))
    frames = len(next(iter(per_take[0].values())))

    print(f"bpy {bpy.app.version_string}, Python {platform.python_version()}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs")
    print(f"{args.samples} takes x {args.seconds:g} s at {model_fps:g} fps -> {frames} frames at "
          f"{rate:.3f} fps, 9 bones x 4 channels; keys: bulk {n_keys}, "
          f"keyframe_insert {n_keys_insert}, same values: {same}")
    print()
    print(f"| {'step':<38} | {'seconds':>8} | {'keys/s':>11} |")
    print(f"|{'-' * 40}|{'-' * 10}|{'-' * 13}|")
    for label, sec, keys in (
            ("detect bones", t_detect, None),
            ("rig.probe alone (part of the next row)", t_probe, None),
            ("probe + solve, all takes", t_retarget, None),
            ("write_take (bulk foreach_set)", t_bulk, n_keys),
            ("keyframe_insert per key (baseline)", t_insert, n_keys_insert)):
        rate_txt = f"{keys / sec:,.0f}" if keys else ""
        print(f"| {label:<38} | {sec:8.3f} | {rate_txt:>11} |")
    print()
    print(f"bulk speed-up over keyframe_insert: {t_insert / t_bulk:.1f}x (target >= 50x)")
    print(f"retarget + bulk keys for all {args.samples} takes: {t_retarget + t_bulk:.3f} s")
    return 0


def _fcurves(action):
    from bpy_extras import anim_utils
    return anim_utils.action_get_channelbag_for_slot(action, action.slots[0]).fcurves


def _same_keys(a, b) -> bool:
    """Both actions hold the same channels and key values (float32 tolerance)."""
    def table(action):
        return {(fc.data_path, fc.array_index): np.array([k.co for k in fc.keyframe_points])
                for fc in _fcurves(action)}
    ta, tb = table(a), table(b)
    return ta.keys() == tb.keys() and all(np.allclose(ta[k], tb[k], atol=1e-6) for k in ta)


if __name__ == "__main__":
    sys.exit(main())
