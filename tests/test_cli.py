# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line end to end, as a pipeline runs it: the built zip installed with Blender's
installer, then `python -m s2ag_blender ...` from the installed folder, in fresh processes.

Checked: the MP4 (duration within one frame of the speech, an AAC audio stream, frames that
change where the arms move), the .blend (keyed rig, sound strip), the 10-joint BVH and the
rig's BVH read back by Blender's own importer, side-by-side previews, a batch with a broken
pair, and every bad input the issue names (exit 2, nothing written).
"""

import csv
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import wave

import numpy as np
import pytest
from addon_support import build_zip, run_driver
from cli_support import HERE, gray_frames, install, probe, profile_env, run_cli, start_cli

from model_runtime import bvh, skeleton, styles
from model_runtime.generate import DEFAULT_WEIGHTS
from model_runtime.training.evaluation import gesture_figures
from model_runtime.weights import load_bundle

LJ = "speech/ljspeech"
OPTIONS = ("--audio", "--text", "--input-folder", "--manifest", "--demo", "--blend", "--rig",
           "--out", "--outputs", "--overwrite", "--resolution", "--side-by-side", "--fps",
           "--side-by-side-styles",
           "--style", "--samples", "--sample", "--seed", "--variation", "--expressiveness",
           "--mirror", "--seed-bvh", "--seed-bvh-frame", "--model", "--weights", "--engine", "--verbose",
           "--list-styles", "--start-from", "--blend-in", "--return-to-start", "--blend-out",
           "--portable-names")


def _wav_seconds(path) -> float:
    with wave.open(str(path)) as w:
        return w.getnframes() / w.getframerate()


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    profile = tmp_path_factory.mktemp("profile")
    installed = install(build_zip(tmp_path_factory.mktemp("dist")), profile)
    return installed, profile


@pytest.fixture(scope="module")
def single(env, data_dir, tmp_path_factory):
    """One pair, every output, 30 fps, 4 takes."""
    installed, profile = env
    out = tmp_path_factory.mktemp("single")
    audio = data_dir / LJ / "LJ001-0004.wav"
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", out, "--outputs", "blend,bvh,rig_bvh,mp4", "--fps", "30",
                   "--samples", "4", "--engine", "numpy")
    return proc, out, audio


@pytest.fixture(scope="module")
def read_back(single, tmp_path_factory):
    proc, out, _ = single
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result, _ = run_driver(HERE / "cli_check_driver.py", out / "LJ001-0004.blend",
                           tmp_path_factory.mktemp("check"), out / "LJ001-0004.bvh",
                           out / "LJ001-0004.rig.bvh")
    return result


def test_help_documents_every_option(env):
    installed, profile = env
    proc = run_cli(installed, profile, "--help")
    assert proc.returncode == 0, proc.stderr
    missing = [o for o in OPTIONS if o not in proc.stdout]
    assert not missing, missing
    assert "Exit status" in proc.stdout


def test_list_styles_names_the_weights_licence_and_every_style(env):
    installed, profile = env
    proc = run_cli(installed, profile, "--list-styles")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    bundle = load_bundle(DEFAULT_WEIGHTS)
    assert lines[0] == (f"s2ag_compact.safetensors: {len(bundle.speakers)} styles; licence: "
                        f"{bundle.provenance['licence']}")
    rows = lines[1:1 + len(bundle.speakers)]
    # index, display name, raw label; the default marked
    names = styles.display_names(bundle.speakers)
    assert [r.split()[0] for r in rows] == [str(i) for i in range(len(names))]
    for row, name, label in zip(rows, names, bundle.speakers):
        assert f"  {name}  " in row and label in row, row
    assert "Angry (performer B)" in names and "d1-hdrB/angry" in bundle.speakers
    marked = [r for r in rows if r.endswith("(default)")]
    assert len(marked) == 1 and "Normal (performer 2C)" in marked[0], marked
    assert "inferred" in lines[-1]
    proc = run_cli(installed, profile, "--list-styles", "--model", "raw_wave")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("s2ag_compact_raw_wave.safetensors: ")


def test_one_pair_writes_every_output_and_a_summary(single):
    proc, out, _ = single
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert names == ["LJ001-0004.blend", "LJ001-0004.bvh", "LJ001-0004.mp4",
                     "LJ001-0004.rig.bvh"], names   # no partial files left behind
    assert "1 of 1 done, 0 failed" in proc.stdout
    assert str(out / "LJ001-0004.mp4") in proc.stdout
    assert "[1/1] LJ001-0004 [" in proc.stderr and "rendering" in proc.stderr  # progress bar
    # Only our own lines: none of Blender's EGL notices, 'Info: Saved ...', exporter prints.
    ours = [ln for ln in proc.stdout.splitlines()] + [ln for ln in proc.stderr.splitlines()]
    strangers = [ln for ln in ours if ln.strip() and not ln.startswith(
        ("s2ag:", "  LJ001-0004: ", "[1/1] LJ001-0004 ", "\r"))]
    assert not strangers, strangers


def test_mp4_lasts_as_long_as_the_speech_and_carries_it(single):
    _, out, audio = single
    info = probe(out / "LJ001-0004.mp4")
    video, sound = info["video"], info["audio"]
    assert (video["codec_name"], video["width"], video["height"]) == ("h264", "480", "270")
    assert video["r_frame_rate"] == "30/1"
    assert sound["codec_name"] == "aac"
    seconds = _wav_seconds(audio)
    # The frames cover the speech (the last one is the frame it ends in); the sound track
    # lasts as long as the video, give or take the AAC encoder's padding.
    assert 0 <= float(video["duration"]) - seconds <= 1 / 30 + 1e-6, (video, seconds)
    assert abs(float(sound["duration"]) - float(video["duration"])) <= 1 / 30, (sound, video)


def test_mp4_frames_change_where_the_arms_move(single, read_back):
    _, out, _ = single
    frames = gray_frames(out / "LJ001-0004.mp4").astype(np.float64)
    assert len(frames) == read_back["last"] - read_back["first"] + 1
    change = np.abs(np.diff(frames, axis=0)).mean(axis=(1, 2))
    speed = np.array(read_back["arm_speed"])
    # a still picture changes by ~0.01 grey levels a frame (encoding noise); the bundled
    # model's hands move a few centimetres in front of the body
    assert change.max() > 0.15, "the video does not move"
    r = np.corrcoef(change, speed)[0, 1]
    assert r > 0.6, f"image change does not follow the arm motion (r = {r:.2f})"
    still = speed < np.percentile(speed, 10)
    assert change[still].mean() < change[speed > np.percentile(speed, 90)].mean() / 3


def test_blend_holds_the_keyed_rig_and_the_speech(single, read_back):
    _, _, audio = single
    assert read_back["n_actions"] == 4
    assert "LJ001-0004" in read_back["action"] and read_back["action"].endswith(" take 0")
    assert read_back["rate"] == 30
    assert read_back["sound_strips"] == [str(audio.resolve())]
    expected_last = read_back["first"] + math.ceil(_wav_seconds(audio) * 30) - 1
    assert read_back["last"] == expected_last


def test_ten_joint_bvh_reads_back_through_blenders_importer(single, read_back):
    _, out, _ = single
    parsed = bvh.read_bvh(out / "LJ001-0004.bvh")
    assert parsed.frame_time == pytest.approx(1 / 15, abs=1e-6)
    pos, _ = bvh.bvh_forward_kinematics(parsed)
    index = {n: i for i, n in enumerate(parsed.names)}
    # Our reader's joints: heads of the 9 BVH joints, and the 3 End Sites.
    ours = np.zeros((len(pos), 10, 3))
    for k, (a, _) in enumerate(skeleton.BONES):
        ours[:, a] = pos[:, index[bvh.TEN_JOINT_NAMES[k]]]
    tails = bvh.bone_tails(parsed, pos, bvh.bvh_forward_kinematics(parsed)[1])
    for joint, name in ((3, "Head"), (6, "LeftForeArm"), (9, "RightForeArm")):
        ours[:, joint] = tails[:, index[name]]
    # BVH (Y up, facing +Z, cm) -> Blender as its importer maps it (-Z forward, Y up), metres.
    expected = np.stack([ours[..., 0], -ours[..., 2], ours[..., 1]], -1) / 100.0
    imported = np.array(read_back["ten_joints"])
    assert imported.shape == expected.shape
    assert np.abs(imported - expected).max() < 1e-4
    # The same motion as the keyed rig once it has eased in from the rig's pose (0.5 s, 8
    # BVH frames): bone directions at the shared instants (2 scene frames per BVH frame at
    # 30 fps); the mannequin stands in Blender's own convention.
    rig = np.array(read_back["rig_dirs"])[::2]
    n = min(len(rig), len(imported))
    d = np.stack([imported[:n, b] - imported[:n, a] for a, b in skeleton.BONES], 1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    order = [read_back["slots"].index(s) for s in
             ("spine", "neck", "head", "clavicle.L", "upper_arm.L", "forearm.L",
              "clavicle.R", "upper_arm.R", "forearm.R")]
    cos = np.clip(np.sum(d[8:] * rig[8:n][:, order], -1), -1, 1)
    assert np.degrees(np.arccos(cos)).max() < 2.0


def test_rig_bvh_reads_back_to_the_same_motion(read_back):
    assert read_back["rig_bvh_bones"] == read_back["rig_bones"]
    assert read_back["rig_bvh_frames_checked"] > 10
    assert read_back["rig_bvh_max_gap"] < 1e-3   # metres: every joint, every checked frame


def test_side_by_side_preview_shows_several_takes(env, data_dir, tmp_path):
    installed, profile = env
    audio = data_dir / LJ / "LJ001-0002.wav"
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", tmp_path, "--outputs", "mp4", "--samples", "3",
                   "--side-by-side", "3", "--resolution", "320x180", "--fps", "24",
                   "--seed-bvh", HERE.parent / "tests" / "cli_support.py", "--engine", "numpy")
    assert proc.returncode == 2 and "BVH" in proc.stderr   # a seed file that is not a BVH
    assert list(tmp_path.iterdir()) == []
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", tmp_path, "--outputs", "mp4", "--samples", "3",
                   "--side-by-side", "3", "--resolution", "320x180", "--fps", "24",
                   "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    frames = gray_frames(tmp_path / "LJ001-0002.mp4", 192, 36).astype(np.float64)
    moving = np.abs(np.diff(frames, axis=0)).mean(axis=0)   # (36, 192)
    thirds = [moving[:, i * 64:(i + 1) * 64].mean() for i in range(3)]
    assert min(thirds) > 0.1, thirds   # three figures, each moving
    figure = (frames[0] != np.median(frames[0])).mean(axis=0)
    assert all(figure[i * 64:(i + 1) * 64].max() > 0.1 for i in range(3)), "three figures"
    # "take i" under each figure, bright on the dark backdrop (they were grey on grey).
    labels = gray_frames(tmp_path / "LJ001-0002.mp4", 320, 180)[10, 150:]
    for i in range(3):
        third = labels[:, i * 106:(i + 1) * 106].astype(np.float64)
        assert third.max() - np.median(third) > 80, (i, third.max(), np.median(third))
    # One take per named style on the same speech, each labelled with its style's name.
    out = tmp_path / "styles"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", out, "--outputs", "mp4,bvh", "--side-by-side-styles",
                   "angry,Sad (performer B),d2-hdrC/normal", "--resolution", "320x180",
                   "--fps", "24", "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert ("3 takes of style Angry (performer B), Sad (performer B), Normal (performer 2C),"
            in proc.stderr), proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.bvh", "LJ001-0002.mp4"]
    frames = gray_frames(out / "LJ001-0002.mp4", 192, 36).astype(np.float64)
    moving = np.abs(np.diff(frames, axis=0)).mean(axis=0)
    assert min(moving[:, i * 64:(i + 1) * 64].mean() for i in range(3)) > 0.1
    # two lines of label under each figure ("Angry" over "(performer B)"), bright
    labels = gray_frames(out / "LJ001-0002.mp4", 320, 180)[10, 130:].astype(np.float64)
    for i in range(3):
        third = labels[:, i * 106:(i + 1) * 106]
        rows = np.flatnonzero((third - np.median(third) > 80).any(axis=1))
        assert len(rows) and rows.max() - rows.min() > 12, (i, rows)


def _two_pairs(data_dir, folder):
    """A folder of two short speech + transcript pairs."""
    folder.mkdir()
    for stem in ("LJ001-0002", "LJ001-0008"):
        for suffix in (".wav", ".txt"):
            shutil.copy(data_dir / LJ / f"{stem}{suffix}", folder / f"{stem}{suffix}")
    return folder


def test_batch_reports_the_broken_pair_and_finishes_the_others(env, data_dir, tmp_path):
    installed, profile = env
    pairs = _two_pairs(data_dir, tmp_path / "lines")
    (pairs / "broken.wav").write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk" + bytes(64))
    (pairs / "broken.txt").write_text("this line has no usable sound")
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--input-folder", pairs, "--out", out, "--samples", "2",
                   "--engine", "numpy")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.blend", "LJ001-0008.blend"]
    assert "2 of 3 done, 1 failed" in proc.stdout
    failed = [ln for ln in proc.stdout.splitlines() if "FAILED" in ln]
    assert len(failed) == 1 and "broken" in failed[0] and "broken.wav" in failed[0], failed
    print(failed[0])


def _empty_blend(path, profile):
    code = ("import bpy, sys; bpy.ops.wm.read_homefile(use_empty=True); "
            "bpy.ops.mesh.primitive_cube_add(); "
            "bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])")
    subprocess.run([sys.executable, "-I", "-c", code, str(path)], check=True,
                   env=profile_env(profile), capture_output=True, timeout=120)


def test_bad_inputs_exit_2_and_write_nothing(env, data_dir, tmp_path):
    installed, profile = env
    audio = data_dir / LJ / "LJ001-0002.wav"
    text = audio.with_suffix(".txt")
    out = tmp_path / "out"
    out.mkdir()
    mine = out / "LJ001-0002.blend"
    mine.write_bytes(b"the user's own file")
    inside = tmp_path / "inside"
    inside.mkdir()
    with open(inside / "lines.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([["audio", "text"], [str(audio), "../escape.txt"]])
    no_rig = tmp_path / "no_rig.blend"
    _empty_blend(no_rig, profile)
    cases = [
        (["--out", tmp_path / "missing"], "does not exist"),
        (["--out", "/sys"], "not writable"),
        (["--out", out], "already holds LJ001-0002.blend"),
        (["--out", out, "--no-such-option"], "unrecognized arguments: --no-such-option"),
        (["--out", out, "--outputs", "blend,gif"], "--outputs"),
        (["--out", out, "--style", "nobody"], "--style: the weights have no style 'nobody'; "
         "they have: Active (performer A), Childish (performer A)"),
        (["--out", out, "--style", "active"], "played by several performers: Active "
         "(performer A), Active (performer 2A); give one of these names"),
        (["--out", out, "--outputs", "mp4", "--side-by-side-styles", "angry,nobody"],
         "--side-by-side-styles: the weights have no style 'nobody'; they have: Active"),
        (["--out", out, "--outputs", "mp4", "--side-by-side-styles", "angry,d1-hdrB/angry"],
         "names Angry (performer B) more than once"),
        (["--out", out, "--outputs", "mp4", "--side-by-side-styles", "angry,sad",
          "--side-by-side", "2"], "one take per listed style: leave out --side-by-side"),
        (["--out", out, "--side-by-side-styles", "angry,sad"], "add mp4 to --outputs"),
        (["--out", out, "--outputs", "mp4", "--side-by-side-styles", "angry,sad",
          "--sample", "2"], "--sample must be 0-1"),
        (["--out", out, "--over"], "unrecognized arguments: --over"),   # no abbreviations
        (["--out", out, "--rig", "Armature"], "--rig names an armature in --blend"),
        (["--out", out, "--fps", "0.3"], "--fps must be a frame rate from 1"),
        (["--out", out, "--variation", "nan"], "finite"),
        (["--out", out, "--weights", no_rig], "--weights: cannot import"),
        (["--out", out, "--weights", no_rig, "--model", "raw_wave"], "give one of them"),
        (["--out", out, "--model", "nobody"], "invalid choice: 'nobody'"),
        (["--out", out, "--blend", no_rig, "--outputs", "bvh"], "has no armature"),
        (["--out", out, "--seed", "99999999999999999999999"], "--seed must be a whole number"),
        (["--out", out, "--seed", "-1"], "--seed must be a whole number from 0"),
        (["--out", out, "--seed-bvh", tmp_path], "is a folder, not a file"),
    ]
    for extra, message in cases:
        proc = run_cli(installed, profile, "--audio", audio, "--text", text, *extra)
        assert proc.returncode == 2, (extra, proc.stdout, proc.stderr)
        assert message in proc.stderr, (extra, proc.stderr)
    proc = run_cli(installed, profile, "--manifest", inside / "lines.csv", "--out", out)
    assert proc.returncode == 2 and "outside" in proc.stderr, proc.stderr
    broken = tmp_path / "broken.wav"               # one pair whose speech is unusable
    broken.write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk" + bytes(64))
    proc = run_cli(installed, profile, "--audio", broken, "--text", text, "--out", out)
    assert proc.returncode == 2 and "broken.wav" in proc.stdout, proc.stdout + proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.blend"]
    assert mine.read_bytes() == b"the user's own file"   # never overwritten silently
    # --overwrite replaces it, through a partial file.
    proc = run_cli(installed, profile, "--audio", audio, "--text", text, "--out", out,
                   "--overwrite", "--samples", "1", "--engine", "numpy",
                   "--style", "childish (Performer A)")   # by its name, any case
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 takes of style Childish (performer A)," in proc.stderr
    assert mine.read_bytes() != b"the user's own file" and mine.stat().st_size > 10_000
    assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.blend"]


def test_demo_makes_the_blend_bvh_and_mp4(env, tmp_path):
    """What `make demo` runs, on the embedded speech and the bundled weights."""
    installed, profile = env
    proc = run_cli(installed, profile, "--demo", "--out", tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["s2ag_demo.blend", "s2ag_demo.bvh", "s2ag_demo.mp4", "s2ag_demo.rig.bvh"]
    for name in names:
        assert str(tmp_path / name) in proc.stdout   # it says where they are
    assert "audio" in probe(tmp_path / "s2ag_demo.mp4")


def test_seed_pose_from_a_bvh_file_starts_the_motion(env, data_dir, tmp_path):
    """--seed-bvh: two different starting poses give motion that starts near each of them.

    Both poses lie in the range the bundled model was trained on (arms hanging, a hand
    reaching forward); a pose its training motion never holds (an arm raised overhead) it
    leaves at once, which the model card says."""
    installed, profile = env
    audio = data_dir / LJ / "LJ001-0002.wav"
    starts = {}
    # the left arm hanging; reaching forward (the gesture figures' seed-pose check)
    for name, pose in gesture_figures.seed_test_poses().items():
        seed = tmp_path / f"{name}.bvh"
        seed.write_text(bvh.ten_joint_bvh_text(np.repeat(pose.reshape(1, 27), 3, 0), 15))
        out = tmp_path / name
        out.mkdir()
        proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                       "--out", out, "--outputs", "bvh", "--samples", "1", "--engine", "numpy",
                       "--seed-bvh", seed, "--seed-bvh-frame", "2")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        first = bvh.seed_pose_from_bvh(out / "LJ001-0002.bvh", 0).reshape(9, 3)
        starts[name] = (pose, first)
    for name, (pose, first) in starts.items():
        other = starts["forward" if name == "hanging" else "hanging"][0]
        own = np.sum(first[4] * pose[4])
        assert own > np.sum(first[4] * other[4]), name   # nearer its own seed's upper arm


def test_a_users_rig_without_a_mesh_is_keyed_and_previewed(env, data_dir, tmp_path):
    """--blend with a Mixamo-style rig (scaled, rotated, no mesh, Euler bones): keys on its
    bones, a preview that shows it (a stand-in body is built for the video only), and a
    warning naming the bones switched to quaternion rotation."""
    installed, profile = env
    rig_blend = tmp_path / "mixamo_rig.blend"
    (tmp_path / "make").mkdir()
    run_driver(HERE / "cli_rig_blend.py", rig_blend, tmp_path / "make", "euler")
    before = rig_blend.read_bytes()
    audio = data_dir / LJ / "LJ001-0002.wav"
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--blend", rig_blend, "--audio", audio, "--text",
                   audio.with_suffix(".txt"), "--out", out, "--outputs", "blend,mp4",
                   "--samples", "2", "--fps", "24", "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert rig_blend.read_bytes() == before            # the user's file is only read
    assert "were switched to quaternion rotation to take the keys (mixamorig:" in proc.stderr
    assert "Euler or axis-angle rotation no longer moves them" in proc.stderr
    frames = gray_frames(out / "LJ001-0002.mp4").astype(np.float64)
    background = np.median(frames[0])
    figure = np.abs(frames - background) > 8
    share = figure.mean(axis=(1, 2))
    # Framed: visible and not cropped, also in the rig's T-pose it eases out of (0.5 s: 12
    # frames, whose thin bone sticks seen end-on cover less of the frame).
    assert 0.02 < share[12:].min() and share.max() < 0.6, share
    assert share.min() > 0.002 and not figure[:, :, [0, -1]].any(), share
    assert np.abs(np.diff(frames, axis=0)).mean(axis=(1, 2)).max() > 0.5   # and moving


def test_a_link_planted_in_the_output_folder_is_never_followed(env, data_dir, tmp_path):
    """Blender saves a .blend to `<name>@` and renames it; a link planted at that name (or at
    any partial's name) must not redirect the write. Stale run folders of dead processes
    are removed and named."""
    installed, profile = env
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("not yours to overwrite")
    for name in ("LJ001-0002.blend@", ".LJ001-0002.bvh.partial", "LJ001-0002.blend1"):
        (out / name).symlink_to(victim)
    stale = out / ".s2ag-run-999999999-dead"          # its run is gone: no one holds its lock
    stale.mkdir()
    (stale / ".lock").touch()
    (stale / "LJ001-0002.mp4").write_bytes(b"half a video")
    audio = data_dir / LJ / "LJ001-0002.wav"
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", out, "--outputs", "blend,bvh", "--samples", "1",
                   "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert victim.read_text() == "not yours to overwrite"
    blend = out / "LJ001-0002.blend"
    assert blend.is_file() and not blend.is_symlink()
    assert blend.read_bytes()[:7] == b"BLENDER" or blend.read_bytes()[:4] == b"\x28\xb5\x2f\xfd"
    assert all((out / n).is_symlink() for n in ("LJ001-0002.blend@", "LJ001-0002.blend1"))
    assert not stale.exists() and stale.name in proc.stderr
    assert not [p for p in out.iterdir() if p.name.startswith(".s2ag-run-")]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_mp4_renders_stops_the_batch_cleanly(env, data_dir, tmp_path, sig):
    """Ctrl-C (or SIGTERM) during the preview render: the batch stops with 130 and its
    summary, and leaves nothing of the pair it was writing."""
    installed, profile = env
    pairs = _two_pairs(data_dir, tmp_path / "lines")
    out = tmp_path / "out"
    out.mkdir()
    proc = start_cli(installed, profile, "--input-folder", pairs, "--out", out,
                     "--outputs", "bvh,mp4", "--samples", "1", "--engine", "numpy")
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if any(p.suffix == ".mp4" for d in out.glob(".s2ag-run-*") for p in d.iterdir()):
            break                                       # the first pair's video is rendering
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before its render could be interrupted"
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    assert "0 of 2 done, 0 failed, interrupted: 2 not done" in stdout
    assert list(out.iterdir()) == []                    # no partial video, no run folder


def test_two_runs_writing_the_same_outputs_never_replace_each_other(env, data_dir, tmp_path):
    """Both start into an empty folder; the one that finishes second finds the first's files
    and fails, naming them, instead of replacing them. (Each renders a video, seconds long,
    so the two runs overlap even when one process starts late on a busy machine.)"""
    installed, profile = env
    out = tmp_path / "out"
    out.mkdir()
    audio = data_dir / LJ / "LJ001-0002.wav"
    args = ("--audio", audio, "--text", audio.with_suffix(".txt"), "--out", out,
            "--outputs", "bvh,mp4", "--samples", "1", "--engine", "numpy")
    runs = [start_cli(installed, profile, *args, "--seed", str(s)) for s in (1, 2)]
    results = [(r.communicate(timeout=300), r.returncode) for r in runs]
    results = [(code, texts) for texts, code in results]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 1], results
    failed = next(text for code, (text, _) in results if code == 1)
    assert "LJ001-0002.bvh appeared while this run was going" in failed
    assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.bvh", "LJ001-0002.mp4"]


def test_a_cut_off_wav_is_animated_with_a_warning(env, data_dir, tmp_path):
    installed, profile = env
    whole = data_dir / LJ / "LJ001-0002.wav"
    cut = tmp_path / "cut_off.wav"
    cut.write_bytes(whole.read_bytes()[:-16000])     # the header still promises the rest
    shutil.copy(whole.with_suffix(".txt"), cut.with_suffix(".txt"))
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", cut, "--text", cut.with_suffix(".txt"),
                   "--out", out, "--outputs", "bvh", "--samples", "1", "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "cut_off warning: the WAV file" in proc.stderr and "ends early" in proc.stderr
    assert (out / "cut_off.bvh").is_file()


def test_quiet_speech_is_animated_with_a_warning_for_the_raw_wave_model(env, data_dir,
                                                                         tmp_path):
    installed, profile = env
    loud = data_dir / LJ / "LJ001-0002.wav"
    quiet = tmp_path / "quiet.wav"
    with wave.open(str(loud)) as src, wave.open(str(quiet), "wb") as dst:
        dst.setparams(src.getparams())
        samples = np.frombuffer(src.readframes(src.getnframes()), np.int16)
        dst.writeframes((samples * 10 ** (-25 / 20)).astype(np.int16).tobytes())  # 25 dB down
    shutil.copy(loud.with_suffix(".txt"), quiet.with_suffix(".txt"))
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", quiet, "--text", quiet.with_suffix(".txt"),
                   "--out", out, "--outputs", "bvh", "--samples", "1", "--engine", "numpy",
                   "--model", "raw_wave")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "quiet warning: the speech is quiet for a raw-wave model" in proc.stderr, proc.stderr
    assert (out / "quiet.bvh").is_file()


def test_a_name_near_the_file_system_limit_is_written(env, data_dir, tmp_path):
    """240 characters: the outputs fit (at most 246 bytes), and so must every temporary name
    on the way (the BVH's atomic write, Blender's `<name>.blend@`)."""
    installed, profile = env
    name = "n" * 240
    audio = tmp_path / f"{name}.wav"
    shutil.copy(data_dir / LJ / "LJ001-0002.wav", audio)
    shutil.copy(data_dir / LJ / "LJ001-0002.txt", audio.with_suffix(".txt"))
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", audio, "--text", audio.with_suffix(".txt"),
                   "--out", out, "--outputs", "bvh,blend", "--samples", "1", "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [f"{name}.blend", f"{name}.bvh"]


_RIG_WITH_TEXTURE = """
import sys, bpy
sys.path.insert(0, sys.argv[3])
from keyframes_bpy_helper import rigify_style
bpy.ops.wm.read_homefile(use_empty=True)
bpy.context.view_layer.objects.active = rigify_style()
image = bpy.data.images.new("skin", 4, 4)
image.filepath_raw = sys.argv[2]
image.file_format = "PNG"
image.save()
image.use_fake_user = True
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])   # stores the texture as //tex/skin.png
"""


def _clip(source, path, seconds):
    """The first `seconds` of a WAV file."""
    with wave.open(str(source)) as w:
        params, frames = w.getparams(), w.readframes(int(seconds * w.getframerate()))
    with wave.open(str(path), "wb") as w:
        w.setparams(params)
        w.writeframes(frames)


def test_saved_blends_keep_their_paths_and_the_keys_reach_the_end_at_1_fps(env, data_dir,
                                                                           tmp_path):
    """Issue 26, items 2 and 9: the .blend is saved in the private run folder and moved up,
    and its relative paths (the speech, a --blend's texture) pointed one folder too high; at
    --fps 1 a 1.4 s clip was read as 1.0 s (its strip rounded to one frame) and keyed to 1 s."""
    installed, profile = env
    out = tmp_path / "out"
    out.mkdir()
    source = data_dir / LJ / "LJ001-0002.wav"
    for where in (out / "near", tmp_path / "up"):          # beside the outputs, above them
        _clip(source, where.with_suffix(".wav"), 1.4)
        where.with_suffix(".txt").write_text("in being comparatively")
    (tmp_path / "m.csv").write_text("audio,text\nout/near.wav,out/near.txt\nup.wav,up.txt\n")
    proc = run_cli(installed, profile, "--manifest", tmp_path / "m.csv", "--out", out,
                   "--outputs", "blend,bvh", "--fps", "1", "--samples", "1", "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (tmp_path / "rigs" / "tex").mkdir(parents=True)
    rig = tmp_path / "rigs" / "rig.blend"
    subprocess.run([sys.executable, "-I", "-c", _RIG_WITH_TEXTURE, str(rig),
                    str(tmp_path / "rigs" / "tex" / "skin.png"), str(HERE)], check=True,
                   env=profile_env(profile), capture_output=True, timeout=120)
    textured = tmp_path / "textured"
    textured.mkdir()
    proc = run_cli(installed, profile, "--audio", tmp_path / "up.wav", "--text",
                   tmp_path / "up.txt", "--blend", rig, "--out", textured, "--samples", "1",
                   "--engine", "numpy")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    blends = (out / "near.blend", out / "up.blend", textured / "up.blend")
    result, _ = run_driver(HERE / "cli_paths_driver.py", blends[0], tmp_path, *blends[1:])
    stored = {name: [p for p, _ in result[str(b)]["paths"] if p.startswith("//")]
              for name, b in zip(("near", "up", "textured"), blends)}
    assert stored == {"near": ["//near.wav"], "up": ["//../up.wav"],
                      "textured": ["//../rigs/tex/skin.png", "//../up.wav"]}, stored
    for b in blends:
        assert all(ok for _, ok in result[str(b)]["paths"]), result[str(b)]
    near = result[str(blends[0])]
    assert near["rate"] == 1 and near["frames"][1] - near["frames"][0] + 1 == 2   # 0 to 2 s
    assert near["keys"][1] - near["keys"][0] >= 1.4 - 1 / 15   # the speech's last frame
    for name in ("near", "up"):   # 1.4 s at the model's 15 fps, as at any scene rate
        assert bvh.read_bvh(out / f"{name}.bvh").frames.shape[0] == 21


def _run_limited(installed, profile, file_limit, *args):
    """`run_cli` under `ulimit -f`: no file may grow past `file_limit` bytes."""
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_limit, file_limit))
    return subprocess.run([sys.executable, "-m", "s2ag_blender", *map(str, args)],
                          cwd=installed, env=profile_env(profile), capture_output=True,
                          text=True, timeout=600, stdin=subprocess.DEVNULL, preexec_fn=limit)


@pytest.mark.skipif(os.name == "nt", reason="ulimit -f")
def test_a_full_disk_fails_with_exit_1_and_replaces_nothing(env, data_dir, tmp_path):
    """Issue 26, item 3: under `ulimit -f 100` the .blend was cut at 102,400 bytes, reported
    done (exit 0), and replaced the good file with --overwrite."""
    installed, profile = env
    audio = data_dir / LJ / "LJ001-0002.wav"
    out = tmp_path / "out"
    out.mkdir()
    good = out / "LJ001-0002.blend"
    good.write_bytes(b"the user's good file")
    args = ("--audio", audio, "--text", audio.with_suffix(".txt"), "--out", out, "--outputs",
            "blend", "--overwrite", "--engine", "numpy")
    # 100 kB: refused before anything is generated (the take needs about 270 kB); 200 kB:
    # passes the estimate, and the .blend is caught cut short before it replaces anything.
    for limit in (100 * 1024, 200 * 1024):
        proc = _run_limited(installed, profile, limit, *args)
        assert proc.returncode == 1, proc.stdout + proc.stderr
        assert "FAILED: the disk is full: 0." in proc.stdout, proc.stdout
        assert "MB needed, 0.10 MB free" in proc.stdout or limit > 102_400, proc.stdout
        assert "Traceback" not in proc.stderr, proc.stderr
        assert good.read_bytes() == b"the user's good file"
        assert sorted(p.name for p in out.iterdir()) == ["LJ001-0002.blend"]


def _cli(installed, profile, *args, **streams) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "s2ag_blender", *map(str, args)],
                            cwd=installed, env=profile_env(profile), stdin=subprocess.DEVNULL,
                            text=True, **streams)


def test_closed_or_unread_streams_end_quietly_with_the_runs_status(env, data_dir, tmp_path):
    """Issue 26, item 7: `| true` gave a BrokenPipeError traceback and exit 120, `>&-` an
    AttributeError, `2>&-` exit 1 and no message anywhere."""
    installed, profile = env
    audio = data_dir / LJ / "LJ001-0002.wav"
    args = ("--audio", audio, "--text", audio.with_suffix(".txt"), "--out", tmp_path,
            "--outputs", "bvh", "--samples", "1", "--engine", "numpy", "--overwrite")
    unread = _cli(installed, profile, *args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    unread.stdout.close()   # `| true`: the reader is gone before the summary comes
    assert unread.wait(timeout=600) == 0
    assert "Traceback" not in unread.stderr.read()
    for fd in (1, 2):   # `>&-`, `2>&-`
        closed = _cli(installed, profile, *args, stdout=subprocess.PIPE,
                      stderr=subprocess.PIPE, preexec_fn=lambda fd=fd: os.close(fd))
        out, err = closed.communicate(timeout=600)
        assert closed.returncode == 0, (fd, out, err)
        assert "Traceback" not in out + err
    assert (tmp_path / "LJ001-0002.bvh").is_file()


def test_names_blender_or_windows_cannot_hold_exit_2(env, data_dir, tmp_path):
    """Issue 26, item 7: a Latin-1 file name gave a traceback and exit 1; names with : * ? "
    < > | were written without a word."""
    installed, profile = env
    source = data_dir / LJ / "LJ001-0002.wav"
    text = source.with_suffix(".txt")
    latin1 = tmp_path / os.fsdecode(b"caf\xe9.wav")
    shutil.copy(source, latin1)
    out = tmp_path / "out"
    out.mkdir()
    proc = run_cli(installed, profile, "--audio", latin1, "--text", text, "--out", out)
    assert proc.returncode == 2 and "not UTF-8" in proc.stderr, proc.stdout + proc.stderr
    colon = tmp_path / "take: 1.wav"
    shutil.copy(source, colon)
    proc = run_cli(installed, profile, "--audio", colon, "--text", text, "--out", out,
                   "--outputs", "bvh", "--portable-names")
    assert proc.returncode == 2 and "Windows cannot" in proc.stderr, proc.stderr
    assert list(out.iterdir()) == []


def test_a_short_file_is_named_as_the_audio_file_with_its_own_length(env, data_dir, tmp_path):
    """Issue 26, item 8: a 50 ms file was 'the sound strip ...: only 42 ms long' (its strip
    cut to whole frames, a strip the user never made)."""
    installed, profile = env
    short = tmp_path / "short.wav"
    with wave.open(str(short), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.sin(np.arange(800) * 0.3) * 10000).astype("<i2").tobytes())
    text = data_dir / LJ / "LJ001-0002.txt"
    proc = run_cli(installed, profile, "--audio", short, "--text", text, "--out", tmp_path,
                   "--outputs", "bvh")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "the audio file" in proc.stdout and "50 ms long" in proc.stdout, proc.stdout
    assert "strip" not in proc.stdout + proc.stderr
