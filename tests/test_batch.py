# SPDX-License-Identifier: GPL-3.0-or-later
"""model_runtime.batch: pairing, manifests, output plans, refusals."""

import json
import os
import stat
import subprocess
import sys

import pytest

from model_runtime import batch
from model_runtime.errors import S2AGInputError


def _touch(folder, *names):
    for n in names:
        (folder / n).write_bytes(b"x")


def test_folder_pairs_by_name_and_keeps_unpaired_audio(tmp_path):
    _touch(tmp_path, "a.wav", "a.txt", "b.flac", "b.srt", "b.words.json", "c.wav", "notes.md")
    pairs = batch.pairs_from_folder(tmp_path)
    assert [(p.name, p.audio.name, p.text and p.text.name) for p in pairs] == [
        ("a", "a.wav", "a.txt"), ("b", "b.flac", "b.words.json"), ("c", "c.wav", None)]
    # no text: its speech is recognised (or refused with --require-text), never dropped


def test_a_pair_without_text_also_writes_its_recognised_words(tmp_path):
    _touch(tmp_path, "a.wav", "a.txt", "c.wav")
    out = tmp_path / "out"
    out.mkdir()
    plan = batch.plan_outputs(batch.pairs_from_folder(tmp_path), out, ["bvh"], False)
    assert plan["a"] == {"bvh": out / "a.bvh"}
    assert plan["c"] == {"bvh": out / "c.bvh", "words": out / "c.words.json"}
    (out / "c.words.json").write_text('{"words": []}')
    assert batch.output_problem("words", out / "c.words.json") is None
    (out / "c.words.json").write_text('[1, 2')
    assert "not a word-timing JSON" in batch.output_problem("words", out / "c.words.json")


def test_manifests_csv_and_json(tmp_path):
    _touch(tmp_path, "x.wav", "x.txt")
    (tmp_path / "sub").mkdir()
    _touch(tmp_path / "sub", "y.wav", "y.srt")
    (tmp_path / "m.csv").write_text("audio,text,name\nx.wav,x.txt,\nsub/y.wav,sub/y.srt,line2\n")
    (tmp_path / "m.json").write_text(json.dumps([{"audio": "x.wav", "text": "x.txt"}]))
    assert [p.name for p in batch.pairs_from_manifest(tmp_path / "m.csv")] == ["x", "line2"]
    assert batch.pairs_from_manifest(tmp_path / "m.json")[0].audio == tmp_path / "x.wav"
    (tmp_path / "m.json").write_text(json.dumps([{"audio": "x.wav"}]))   # recognised
    assert batch.pairs_from_manifest(tmp_path / "m.json")[0].text is None


@pytest.mark.parametrize("row, message", [
    ({"audio": "../x.wav", "text": "x.txt"}, "outside"),
    ({"audio": "/etc/passwd", "text": "x.txt"}, "outside"),
    ({"audio": "x.wav", "text": "x.txt", "name": "../up"}, "cannot be a file name"),
    ({"text": "x.txt"}, "needs 'audio'"),
])
def test_manifest_entries_that_escape_or_lack_fields_are_refused(tmp_path, row, message):
    (tmp_path / "m.json").write_text(json.dumps([row]))
    with pytest.raises(S2AGInputError, match=message):
        batch.pairs_from_manifest(tmp_path / "m.json")


def test_symlink_out_of_the_manifest_folder_is_refused(tmp_path):
    inner = tmp_path / "inner"
    inner.mkdir()
    _touch(tmp_path, "secret.wav")
    (inner / "link.wav").symlink_to(tmp_path / "secret.wav")
    (inner / "m.csv").write_text("audio,text\nlink.wav,t.txt\n")
    with pytest.raises(S2AGInputError, match="outside"):
        batch.pairs_from_manifest(inner / "m.csv")


def test_output_plan_refuses_existing_files_unless_overwrite(tmp_path):
    pairs = [batch.Pair("a", tmp_path / "a.wav", tmp_path / "a.txt")]
    (tmp_path / "a.bvh").write_text("mine")
    with pytest.raises(S2AGInputError, match="already holds a.bvh: pass --overwrite"):
        batch.plan_outputs(pairs, tmp_path, ["blend", "bvh"], overwrite=False)
    plan = batch.plan_outputs(pairs, tmp_path, ["blend", "bvh", "rig_bvh", "mp4"], True)
    assert [p.name for p in plan["a"].values()] == ["a.blend", "a.bvh", "a.rig.bvh", "a.mp4"]
    folder = batch.private_folder(tmp_path)
    assert folder.parent == tmp_path and folder.name.startswith(f".s2ag-run-{os.getpid()}-")
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700      # nobody else can plant links
    partial = batch.partial_path(plan["a"]["rig_bvh"], folder)
    assert partial == folder / "a.rig.bvh"
    assert "#" not in batch.partial_path(tmp_path / "take#1.mp4", folder).name  # frame mark


def test_output_folder_must_exist_and_take_a_file(tmp_path):
    with pytest.raises(S2AGInputError, match="does not exist"):
        batch.check_output_folder(tmp_path / "nope")
    with pytest.raises(S2AGInputError, match="not writable"):
        batch.check_output_folder("/sys")
    assert batch.check_output_folder(tmp_path) == tmp_path.resolve()
    assert list(tmp_path.iterdir()) == []   # the write probe leaves nothing


def test_outputs_that_collide_or_hit_an_input_are_refused(tmp_path):
    _touch(tmp_path, "a.wav", "a.flac", "a.txt")
    with pytest.raises(S2AGInputError, match="several audio files named a"):
        batch.pairs_from_folder(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    x = batch.Pair("x", tmp_path / "a.wav", tmp_path / "a.txt")
    x_rig = batch.Pair("x.rig", tmp_path / "a.wav", tmp_path / "a.txt")
    with pytest.raises(S2AGInputError, match="would both write x.rig.bvh"):
        batch.plan_outputs([x, x_rig], out, ["bvh", "rig_bvh"], overwrite=True)
    upper = batch.Pair("X", tmp_path / "a.wav", tmp_path / "a.txt")
    with pytest.raises(S2AGInputError, match="would both write"):
        batch.plan_outputs([x, upper], out, ["blend"], overwrite=True)   # case-blind
    seed = out / "x.bvh"
    seed.write_text("the user's seed")
    with pytest.raises(S2AGInputError, match="is one of the inputs"):
        batch.plan_outputs([x], out, ["bvh"], overwrite=True, inputs=[seed])
    (out / "x.mp4").mkdir()
    with pytest.raises(S2AGInputError, match="not plain files"):
        batch.plan_outputs([x], out, ["mp4"], overwrite=True)


def _partials(tmp_path, finals, text="new"):
    folder = batch.private_folder(tmp_path)
    partials = {k: batch.partial_path(p, folder) for k, p in finals.items()}
    for p in partials.values():
        p.write_text(text)
    return folder, partials


def test_commit_is_all_or_nothing(tmp_path):
    finals = {k: tmp_path / f"t.{k}" for k in ("blend", "bvh")}
    for p in finals.values():
        p.write_text("old")
    folder, partials = _partials(tmp_path, finals)
    partials["bvh"].unlink()                     # the bvh partial is missing: the commit fails
    with pytest.raises(OSError):
        batch.commit(partials, finals, replaceable=finals.values())
    assert [p.read_text() for p in finals.values()] == ["old", "old"]
    for p in partials.values():
        p.write_text("new")
    batch.commit(partials, finals, replaceable=finals.values())   # --overwrite
    assert [p.read_text() for p in finals.values()] == ["new", "new"]
    batch.remove_folder(folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.blend", "t.bvh"]


def test_a_file_that_appears_during_the_run_is_never_replaced(tmp_path):
    """Without --overwrite nothing was at the output paths when the run started; a file
    saved there meanwhile is kept, and none of the pair's outputs are placed."""
    finals = {k: tmp_path / f"t.{k}" for k in ("blend", "bvh", "mp4")}
    folder, partials = _partials(tmp_path, finals)
    finals["bvh"].write_text("the user's file, saved during the run")
    with pytest.raises(batch.OutputAppeared, match="t.bvh appeared while this run was going"):
        batch.commit(partials, finals)
    assert finals["bvh"].read_text() == "the user's file, saved during the run"
    assert not finals["blend"].exists() and not finals["mp4"].exists()   # taken back
    batch.remove_folder(folder)
    assert [p.name for p in tmp_path.iterdir()] == ["t.bvh"]


def test_two_runs_writing_one_name_the_second_fails(tmp_path):
    finals = {"bvh": tmp_path / "t.bvh"}
    first, second = _partials(tmp_path, finals, "first")[1], _partials(tmp_path, finals,
                                                                         "second")[1]
    batch.commit(first, finals)
    with pytest.raises(batch.OutputAppeared):
        batch.commit(second, finals)
    assert finals["bvh"].read_text() == "first"


_HOLD_LOCK = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR)
fcntl.flock(fd, fcntl.LOCK_EX)
print("locked", flush=True)
sys.stdin.read()
"""


@pytest.mark.skipif(os.name == "nt", reason="fcntl locks; Windows uses msvcrt.locking")
def test_stale_cleanup_judges_run_folders_by_their_lock_never_by_pid(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    # A run that died: its folder's lock is free.
    stale = tmp_path / f".s2ag-run-{pid}-abc"
    stale.mkdir()
    (stale / batch.LOCK_NAME).touch()
    (stale / "x.mp4").write_bytes(b"half a video")
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (stale / "x.blend@").symlink_to(victim)              # links are removed, not followed
    # A live run in another container: its pid means nothing here (it is not running in
    # this namespace), but it holds its folder's lock.
    other = tmp_path / f".s2ag-run-{pid}-live"
    other.mkdir()
    (other / batch.LOCK_NAME).touch()
    (other / "x.blend").write_bytes(b"being written")
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(other / batch.LOCK_NAME)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        # Nothing to judge by: an older version's folder and partial file (left, named).
        old = tmp_path / f".s2ag-run-{pid}-old"
        old.mkdir()
        os.utime(old, (1e9, 1e9))
        legacy = tmp_path / f".x.{pid}.partial.mp4"
        legacy.write_bytes(b"from an older version")
        mine = batch.private_folder(tmp_path)             # this run's own: locked, kept
        found = batch.clean_stale(tmp_path)
    finally:
        holder.communicate("")
    assert found.removed == [stale.name]
    assert sorted(found.left) == sorted([old.name, legacy.name])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [mine.name, other.name, old.name, legacy.name, "victim.txt"])
    assert (other / "x.blend").read_bytes() == b"being written"
    assert victim.read_text() == "keep"
    batch.remove_folder(mine)
    assert batch.clean_stale(tmp_path).removed == [other.name]   # its run has ended now


def test_csv_manifest_with_a_byte_order_mark(tmp_path):
    _touch(tmp_path, "x.wav", "x.txt")
    (tmp_path / "m.csv").write_bytes("\ufeffaudio,text\nx.wav,x.txt\n".encode("utf-8"))
    assert [p.name for p in batch.pairs_from_manifest(tmp_path / "m.csv")] == ["x"]


def test_an_output_name_too_long_for_the_file_system_is_refused_up_front(tmp_path):
    pairs = [batch.Pair("x" * 250, tmp_path / "a.wav", tmp_path / "a.txt")]
    with pytest.raises(S2AGInputError, match=r"bytes long, more than the 255 .* shorter name"):
        batch.plan_outputs(pairs, tmp_path, ["blend", "rig_bvh"], overwrite=False)


def test_a_manifest_nested_too_deeply_is_refused_with_a_message(tmp_path):
    (tmp_path / "m.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(S2AGInputError, match="nested too deeply"):
        batch.pairs_from_manifest(tmp_path / "m.json")


def test_inputs_that_are_not_files_say_what_they_are(tmp_path):
    (tmp_path / "f.wav").write_bytes(b"x")
    os.mkfifo(tmp_path / "pipe.wav")
    (tmp_path / "dangling.wav").symlink_to(tmp_path / "gone.wav")
    assert batch.not_a_file(tmp_path / "f.wav") is None
    assert batch.not_a_file(tmp_path) == "is a folder, not a file"
    assert "not a regular file" in batch.not_a_file(tmp_path / "pipe.wav")
    assert "link to something that does not exist" in batch.not_a_file(tmp_path / "dangling.wav")
    assert batch.not_a_file(tmp_path / "nope.wav") == "does not exist"


def test_an_output_that_is_a_link_out_of_the_folder_is_named_as_such(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.bvh").symlink_to(tmp_path / "elsewhere.bvh")
    pairs = [batch.Pair("a", tmp_path / "a.wav", tmp_path / "a.txt")]
    with pytest.raises(S2AGInputError, match="a link that leads out of the output folder") as e:
        batch.plan_outputs(pairs, out, ["bvh"], overwrite=True)
    assert "manifest" not in str(e.value)


def test_a_folder_of_m4a_and_opus_speech_is_paired(tmp_path):
    _touch(tmp_path, "a.m4a", "a.txt", "b.opus", "b.txt")
    assert [p.name for p in batch.pairs_from_folder(tmp_path)] == ["a", "b"]


# --------------------------------------------------------------------------- folders as people have them

def test_every_audio_type_is_paired_video_included(tmp_path):
    _touch(tmp_path, "b.mp4", "b.txt", "c.webm", "c.txt")
    assert [(p.name, p.audio.name, p.text.name) for p in batch.pairs_from_folder(tmp_path)] == [
        ("b", "b.mp4", "b.txt"), ("c", "c.webm", "c.txt")]
    for suffix in batch.AUDIO_SUFFIXES:
        one = tmp_path / suffix.strip(".")
        one.mkdir()
        _touch(one, f"x{suffix}", "x.txt")
        assert [p.audio.name for p in batch.pairs_from_folder(one)] == [f"x{suffix}"]


def test_a_sound_file_beside_its_preview_video_is_the_speech(tmp_path):
    _touch(tmp_path, "a.wav", "a.mp4", "a.txt")   # a.mp4: an earlier run's preview
    notes = []
    assert [p.audio.name for p in batch.pairs_from_folder(tmp_path, notes)] == ["a.wav"]
    assert any("a.wav" in n and "a.mp4" in n for n in notes), notes


def test_the_text_used_among_several_is_named(tmp_path):
    _touch(tmp_path, "a.wav", "a.txt", "a.srt")
    notes = []
    (pair,) = batch.pairs_from_folder(tmp_path, notes)
    assert pair.text.name == "a.srt"
    assert any("a.srt is used" in n and "a.txt" in n for n in notes), notes


def test_whisper_cpp_names_are_paired(tmp_path):
    _touch(tmp_path, "a.wav", "a.wav.srt", "b.mp3", "b.mp3.json")
    assert [(p.name, p.text.name) for p in batch.pairs_from_folder(tmp_path)] == [
        ("a", "a.wav.srt"), ("b", "b.mp3.json")]


def test_a_text_file_without_audio_is_named(tmp_path):
    _touch(tmp_path, "a.wav", "a.txt", "orphan.srt")
    notes = []
    assert [p.name for p in batch.pairs_from_folder(tmp_path, notes)] == ["a"]
    assert any("orphan.srt" in n and "no audio" in n for n in notes), notes


@pytest.mark.parametrize("content", ["audio;text;name\nx.wav;x.txt;one\n",
                                     "sep=;\naudio;text;name\nx.wav;x.txt;one\n",
                                     "audio\ttext\tname\nx.wav\tx.txt\tone\n"])
def test_a_csv_manifest_with_semicolons_or_tabs_is_read(tmp_path, content):
    _touch(tmp_path, "x.wav", "x.txt")
    (tmp_path / "m.csv").write_text(content)
    (pair,) = batch.pairs_from_manifest(tmp_path / "m.csv")
    assert (pair.name, pair.audio.name, pair.text.name) == ("one", "x.wav", "x.txt")


def test_file_names_blender_cannot_open_are_named(tmp_path):
    latin1 = tmp_path / os.fsdecode(b"caf\xe9.wav")
    assert batch.not_utf8([tmp_path / "fine é.wav", latin1]) == [os.fsencode(latin1).decode(
        "utf-8", "replace")]


def test_output_names_windows_cannot_hold_are_found(tmp_path):
    pairs = [batch.Pair(n, tmp_path / "a.wav", tmp_path / "a.txt")
             for n in ("fine", "take: 1", 'say "hi"', "a|b", "why?", "x*y", "<z>")]
    assert batch.unportable_names(pairs) == ["take: 1", 'say "hi"', "a|b", "why?", "x*y", "<z>"]


_SAVE_BLENDS = """
import sys, bpy
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.mesh.primitive_monkey_add()
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1], compress=True)
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[2], compress=False)
"""


@pytest.fixture(scope="module")
def written_outputs(tmp_path_factory):
    """Whole outputs as Blender, FFmpeg and the BVH writer write them."""
    import numpy as np

    from model_runtime import bvh, skeleton
    folder = tmp_path_factory.mktemp("outputs")
    files = {"blend": folder / "zstd.blend", "blend_plain": folder / "plain.blend",
             "bvh": folder / "ten.bvh", "mp4": folder / "clip.mp4"}
    subprocess.run([sys.executable, "-I", "-c", _SAVE_BLENDS, str(files["blend"]),
                    str(files["blend_plain"])], check=True, capture_output=True, timeout=300)
    dirs = np.tile(np.asarray(skeleton.TED_MEAN_DIR_VEC, np.float64).reshape(1, 27), (30, 1))
    bvh.write_text(files["bvh"], bvh.ten_joint_bvh_text(dirs, 15))
    subprocess.run(["ffmpeg", "-v", "error", "-f", "lavfi", "-i", "testsrc=size=64x48:rate=10",
                    "-f", "lavfi", "-i", "sine=duration=1", "-t", "1", "-pix_fmt", "yuv420p",
                    "-c:v", "libx264", "-c:a", "aac", str(files["mp4"])], check=True,
                   capture_output=True, timeout=120)
    return files


def _cut(path, tmp_path, keep):
    cut = tmp_path / f"cut-{path.name}"
    cut.write_bytes(path.read_bytes()[:keep])
    return cut


@pytest.mark.bpy   # written_outputs runs Blender to save its .blend files
@pytest.mark.parametrize("name", ["blend", "blend_plain", "bvh", "mp4"])
def test_written_outputs_are_read_back_and_cut_ones_refused(written_outputs, tmp_path, name):
    path, kind = written_outputs[name], name.split("_")[0]
    assert batch.output_problem(kind, path) is None
    size = path.stat().st_size
    for keep in (0, 100, size // 2, size - 7):
        assert batch.output_problem(kind, _cut(path, tmp_path, keep)) is not None, keep


@pytest.mark.bpy
def test_a_cut_output_on_a_full_disk_is_named_and_nothing_is_replaced(written_outputs,
                                                                      tmp_path, monkeypatch):
    cut = _cut(written_outputs["blend_plain"], tmp_path, 102_400)   # `ulimit -f 100` cut it
    monkeypatch.setattr(batch, "file_size_limit", lambda: 102_400)
    with pytest.raises(batch.DiskFull, match=r"the disk is full: 0\.30 MB needed, 0\.10 MB free"):
        batch.check_outputs({"blend": cut}, tmp_path, 300_000)
    monkeypatch.setattr(batch, "file_size_limit", lambda: None)
    with pytest.raises(batch.OutputFailed, match="written broken") as err:   # room enough:
        batch.check_outputs({"blend": cut}, tmp_path, 300_000)            # some other fault
    assert not isinstance(err.value, (batch.DiskFull, S2AGInputError))    # not input: exit 1


def test_outputs_that_clearly_will_not_fit_are_refused_up_front(tmp_path, monkeypatch):
    sizes = batch.disk_estimate(["blend", "bvh", "rig_bvh", "mp4"], 1.9, 24, 8, 9, 22,
                                480 * 270, model_fps=15)
    assert 100_000 < sizes["blend"] < 270_000          # the mannequin's take: 269 kB
    assert sizes["mp4"] < 50_000 and sizes["bvh"] < 9_000 and sizes["rig_bvh"] < 24_000
    monkeypatch.setattr(batch, "file_size_limit", lambda: None)
    monkeypatch.setattr(batch, "free_space", lambda folder: 10**9)
    batch.check_disk(tmp_path, sizes)
    monkeypatch.setattr(batch, "free_space", lambda folder: 50_000)
    with pytest.raises(batch.DiskFull, match=r"the disk is full: 0\.\d\d MB needed, 0\.05 MB free"):
        batch.check_disk(tmp_path, sizes)
    monkeypatch.setattr(batch, "free_space", lambda folder: 10**9)
    monkeypatch.setattr(batch, "file_size_limit", lambda: 102_400)
    with pytest.raises(batch.DiskFull, match="ulimit -f"):
        batch.check_disk(tmp_path, sizes)


def test_disk_errors_are_known_from_python_and_from_blenders_messages():
    import errno
    assert batch.is_disk_error(OSError(errno.ENOSPC, "No space left on device"))
    assert batch.is_disk_error(OSError(errno.EFBIG, "File too large"))
    assert batch.is_disk_error(RuntimeError("Error: Python: OSError: [Errno 27] File too large"))
    assert not batch.is_disk_error(OSError(errno.EACCES, "Permission denied"))
