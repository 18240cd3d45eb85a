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
    assert [(p.name, p.audio.name, p.text.name) for p in pairs] == [
        ("a", "a.wav", "a.txt"), ("b", "b.flac", "b.words.json"), ("c", "c.wav", "c.txt")]
    assert not pairs[2].text.exists()   # reported by the run, not dropped silently


def test_manifests_csv_and_json(tmp_path):
    _touch(tmp_path, "x.wav", "x.txt")
    (tmp_path / "sub").mkdir()
    _touch(tmp_path / "sub", "y.wav", "y.srt")
    (tmp_path / "m.csv").write_text("audio,text,name\nx.wav,x.txt,\nsub/y.wav,sub/y.srt,line2\n")
    (tmp_path / "m.json").write_text(json.dumps([{"audio": "x.wav", "text": "x.txt"}]))
    assert [p.name for p in batch.pairs_from_manifest(tmp_path / "m.csv")] == ["x", "line2"]
    assert batch.pairs_from_manifest(tmp_path / "m.json")[0].audio == tmp_path / "x.wav"


@pytest.mark.parametrize("row, message", [
    ({"audio": "../x.wav", "text": "x.txt"}, "outside"),
    ({"audio": "/etc/passwd", "text": "x.txt"}, "outside"),
    ({"audio": "x.wav", "text": "x.txt", "name": "../up"}, "cannot be a file name"),
    ({"audio": "x.wav"}, "needs both"),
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


def test_stale_run_folders_of_dead_processes_are_cleaned(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".s2ag-run-{pid}-abc"
    stale.mkdir()
    (stale / "x.mp4").write_bytes(b"half a video")
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (stale / "x.blend@").symlink_to(victim)              # links are removed, not followed
    legacy = tmp_path / f".x.{pid}.partial.mp4"
    legacy.write_bytes(b"from an older version")
    mine = batch.private_folder(tmp_path)                 # this process is alive: kept
    (tmp_path / ".s2ag-run-notapid-x").mkdir()            # not ours to judge: kept
    removed = batch.clean_stale(tmp_path)
    assert sorted(removed) == sorted([stale.name, legacy.name])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [mine.name, ".s2ag-run-notapid-x", "victim.txt"])
    assert victim.read_text() == "keep"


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
