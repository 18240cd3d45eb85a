# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on, installed from its built zip into bpy 5.0.1, driven as a user would drive it.

One bpy session (tests/addon_driver.py) runs every step; these tests check its record. There
are no trained weights yet, so an untrained model saved to a temporary .safetensors file is
chosen as the weights file, as a user would choose one in the panel.
"""

import math
from pathlib import Path

import pytest
from addon_support import build_zip, run_driver

from model_runtime import bundled
from model_runtime.generate import ASSETS_DIR
from model_runtime.text import read_transcript
from model_runtime.untrained import untrained_bundle
from model_runtime.weights import save_bundle

DRIVER = Path(__file__).with_name("addon_driver.py")
SPEECH = ASSETS_DIR / "speech" / "austen_0870.wav"
SECONDS = 7.1
STYLE = "untrained style 0"
SLOTS = ("spine", "neck", "head", "clavicle.L", "upper_arm.L", "forearm.L",
         "clavicle.R", "upper_arm.R", "forearm.R")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("addon")
    weights = save_bundle(untrained_bundle(read_transcript(SPEECH.with_suffix(".txt"))),
                          base / "untrained.safetensors")
    zip_path = build_zip(tmp_path_factory.mktemp("dist"))
    work = base / "work"
    work.mkdir()
    return run_driver(DRIVER, zip_path, work, weights, SPEECH, work)


def take_names(k, audio="austen"):
    return [f"{audio} S2AG style {STYLE} take {i}" for i in range(k)]


def test_mannequin_is_a_rig_with_a_deformed_mesh_and_never_replaces_an_object(run):
    r, _ = run
    assert r["add_mannequin"] == ["FINISHED"] and r["panel_registered"]
    m = r["mannequin"]
    assert m["name"] == "S2AG Mannequin.001" and m["placeholder_kept"], m
    assert m["type"] == "ARMATURE" and m["bones"] == 13
    assert m["children"] == ["MESH"] and m["deform"] == ["ARMATURE"]
    faces, on_head, colours = m["nose"]   # a dark nose on the head shows where it faces
    assert faces == 6 and on_head and colours[1] < colours[0], m["nose"]


def test_detect_bones_maps_every_slot_of_the_mannequin(run):
    r, _ = run
    assert r["detect"] == ["FINISHED"]
    assert set(r["mapping"]) == set(SLOTS)
    assert r["mapping"]["upper_arm.L"] == "upper_arm.L" and r["mapping"]["head"] == "head"


def test_animate_writes_k_named_takes_of_quaternion_keys_on_the_mapped_bones(run):
    r, _ = run
    assert r["animate"] == ["FINISHED"], r["animate_error"]
    assert r["new_actions"] == take_names(8)
    assert r["assigned"] == take_names(1)[0]
    paths = {(p, i) for p, i, _ in r["fcurves"]}
    assert paths == {(f'pose.bones["{b}"].rotation_quaternion', i)
                     for b in r["mapping"].values() for i in range(4)}
    assert set(r["rotation_modes"].values()) == {"QUATERNION"}


def test_takes_start_at_the_strip_and_last_as_long_as_the_speech(run):
    r, _ = run
    start, _ = r["strip_range"]
    first, last = r["frame_range"]
    assert first == start == 10
    assert abs((last - first + 1) - SECONDS * 24) <= 1.0  # 24 fps
    assert {n for _, _, n in r["fcurves"]} == {int(last - first) + 1}
    # The second run: the playhead (frame 40), 30 fps.
    first, last = r["srt_frame_range"]
    assert first == 40 and abs((last - first + 1) - SECONDS * 30) <= 1.0


def test_style_slider_switches_among_the_batch_only(run):
    r, _ = run
    assert r["assigned_after_slider"] == take_names(4)[3]
    assert r["slider_clamped"] == [7, take_names(8)[7]]


def test_bones_point_where_the_motion_points(run):
    """A rotated, scaled, moved rig: every mapped bone within 2 degrees on sampled frames."""
    r, _ = run
    assert r["motion_frames"] == math.ceil(SECONDS * 15)
    assert r["direction_frames"] >= 6
    assert r["direction_error_deg"] < 2.0
    # With Mirror and Expressiveness 1.5 from an SRT file (INVOKE_DEFAULT runs execute here).
    assert r["srt_animate"] == ["FINISHED"], r["srt_error"]
    assert r["srt_new_actions"] == take_names(3)
    assert r["srt_assigned"] == take_names(2)[1]
    assert r["srt_direction_error_deg"] < 2.0
    assert r["strip_text_follows_the_sound"] == [True, True]   # keys at the playhead


def test_one_undo_removes_the_whole_batch(run):
    r, _ = run
    assert r["undo"] == ["FINISHED"], r["undo_error"]
    assert r["actions_after_undo"] == r["actions_before"]
    assert r["assigned_after_undo"] is None and r["takes_after_undo"] == 0
    result, error = r["offset_past_end"]       # a sound offset past the sound's end
    assert result is None and "past the sound's end" in error, r["offset_past_end"]
    assert r["actions_after_offset"] == r["actions_after_undo"]   # nothing written


def test_the_worker_thread_reports_progress_cancels_and_errors(run):
    r, _ = run
    windows, last = r["worker_kinds"]
    assert windows == 4 and last == "done"  # 7.1 s of speech: 4 windows
    assert r["worker_cancelled"] == ["cancelled"] and r["worker_wrote_nothing"]
    assert r["worker_error"] == [["error", "generation failed (ValueError: a bug)"]]


@pytest.mark.parametrize("case, words", [
    ("no_text", "there is no text"),
    ("text_after_audio", "longer than the audio"),
    ("silent_audio", "silent"),
    ("missing_audio", "does not exist"),
    ("corrupt_audio", "corrupt"),
    ("broken_weights", "cannot load weights"),
    ("no_weights_chosen", "no trained weights are bundled in this build; choose a weights "
                          "file (the S2AG panel's Weights"),
    ("not_an_armature", "is a mesh, not an armature"),
    ("linked_rig", "is linked from"),
])
def test_bad_input_is_reported_and_changes_nothing(run, case, words):
    r, _ = run
    outcome = r["bad"][case]
    assert outcome["result"] is None, outcome
    assert words in outcome["error"], outcome["error"]
    if case == "no_text":   # and why the words are not recognised instead
        assert "cannot be recognised instead: pocketsphinx cannot be loaded" in \
            outcome["error"], outcome["error"]
    assert outcome["unchanged"], outcome


def test_missing_slots_animate_the_rest_with_a_warning(run):
    r, log = run
    outcome = r["bad"]["missing_slots"]
    assert outcome["result"] == ["FINISHED"] and outcome["takes"] == 8
    assert not {b for b in outcome["bones"] if b.endswith(".L")}
    assert len(outcome["bones"]) == 6
    assert "no bone mapped for clavicle.L, upper_arm.L, forearm.L" in log


def test_mapping_presets_round_trip_and_never_overwrite_silently(run):
    r, _ = run
    assert r["save_mapping"] == ["FINISHED"] and r["load_mapping"] == ["FINISHED"]
    assert r["save_again"] is None and "already exists" in r["save_again_error"]
    assert r["mapping_round_trip"]


def test_panel_and_mapping_list_draw_with_real_ui_calls(run):
    """Drawn into a stand-in layout that checks each call against Blender's UILayout API."""
    r, _ = run
    idle, running = r["panel"]["idle"], r["panel"]["running"]
    ops = {arg for kind, arg in idle if kind == "operator"}
    assert ops == {"s2ag.animate", "s2ag.transcribe", "s2ag.detect_bones",
                   "s2ag.add_mannequin", "s2ag.load_mapping", "s2ag.save_mapping"}
    props = {arg for kind, arg in idle if kind in ("prop", "prop_search")}
    assert {"sound_strip", "text_source", "target", "style", "n_samples", "seed", "variation",
            "expressiveness", "mirror", "style_sample", "model", "weights_path", "engine",
            "push_to_nla"} <= props
    assert ["template_list", ""] in idle
    assert any(kind == "progress" for kind, _ in running)
    assert ["operator", "s2ag.cancel"] in running and ["operator", "s2ag.animate"] not in running
    assert r["panel"]["list_row"][-1] == ["prop_search", "bone"]


def test_style_picker_lists_the_weights_styles_and_names_the_takes(run):
    r, _ = run
    assert r["style_items"] == [f"untrained style {i}" for i in range(5)]
    assert r["style_animate"] == ["FINISHED"], r["style_error"]
    assert r["style_new_actions"] == ["austen S2AG style untrained style 2 take 0"]
    progress, status = r["job_state"]
    assert progress == 1.0 and status.startswith("S2AG: 3 takes on 'S2AG Mannequin.001'")


def test_the_model_picks_a_bundled_model_when_no_weights_file_is_chosen(run):
    r, _ = run
    assert r["bundled_installed"]          # the zip carries both bundled models
    for model in bundled.NAMES:
        assert r[f"model_{model}"] == [["FINISHED"], None, 1], r[f"model_{model}"]
    assert r["models_key_difference"] > 0.01    # another network, other motion


def test_every_text_source_and_the_audio_file_source_animate(run):
    r, _ = run
    runs = r["sources"]
    for name in ("text_block_srt", "txt_untimed", "words_json"):
        assert runs[name]["result"] == ["FINISHED"], runs[name]["error"]
        assert runs[name]["range"][0] == 10.0  # the strip's start
        # Existing actions are never overwritten: a repeated name gets a suffix.
        assert runs[name]["new"][0].startswith(take_names(1)[0] + ".")
    audio_file = runs["audio_file_at_playhead"]
    assert audio_file["result"] == ["FINISHED"], audio_file["error"]
    assert audio_file["new"] == take_names(1, "austen_0870") and audio_file["range"][0] == 100


def test_a_failure_while_writing_takes_puts_everything_back(run):
    r, _ = run
    failed = r["failed_write"]
    assert failed["result"] is None and "simulated failure" in failed["error"]
    assert failed["calls"] == 3  # two takes were already written when it failed
    assert failed["actions_unchanged"] and failed["assigned_unchanged"]
    assert failed["tracks_unchanged"] and failed["rotation_mode"] == "XYZ"
    assert failed["batch_unchanged"]  # the style slider still plays the previous batch
    assert len(r["nla_tracks_added"]) == 4  # Push to NLA: one track per take


def test_writing_takes_leaves_the_panel_to_the_operator(run):
    r, _ = run
    assert r["write_leaves_the_panel"] == [True, True]   # unchanged; the chosen take plays


def test_a_take_eases_from_and_back_to_the_pose_at_the_start_frame(run):
    r, _ = run
    assert r["seed_pose"] is None          # the model starts in its own talking pose
    # The take starts (and, asked to, ends) in the pose at the strip's frame, not the
    # playhead's (90 degrees apart), and after Blend In follows the motion exactly.
    assert max(r["start_pose_deg"]) < 0.01, r["start_pose_deg"]
    assert r["after_blend_in_deg"] < 1e-3, r["after_blend_in_deg"]
    assert r["neutral_first_vs_start_deg"] > 5      # from the talking pose: no ease
    assert r["shaping"] == [0.5, 0.5] and r["neutral_shaping"] == [0.0]
    assert r["frame_after_prepare"] == 77


def test_detect_bones_reads_a_vrm_humanoid_map(run):
    r, _ = run
    assert r["vrm_detect"] == ["FINISHED"]
    assert r["vrm_mapping"] == {
        "spine": "b_chest", "neck": "b_neck", "head": "b_head", "clavicle.L": "b_l1",
        "upper_arm.L": "b_l2", "forearm.L": "b_l3", "clavicle.R": "b_r1",
        "upper_arm.R": "b_r2", "forearm.R": "b_r3"}


def test_modal_loop_polls_the_worker_shows_progress_and_cancels_on_escape(run):
    """The modal operator's own code, fed events by hand (no event loop in background mode)."""
    r, _ = run
    done, escape = r["modal"]["finish"], r["modal"]["escape"]
    assert done["result"] == ["FINISHED"] and done["new"] == 8
    # the worker solved the takes; their keys equal the synchronous path's for the same inputs
    assert done["keyed_takes_checked"] == 8 and done["keys_vs_sync"] < 1e-6, done
    assert done["passes_other_events"] == ["PASS_THROUGH"]
    # the panel's status followed the worker window by window (each status set, in order)
    progress = [s for s in done["set_statuses"] if s.startswith("Generating: window")]
    assert progress == [f"Generating: window {i} of 4" for i in range(1, 5)], done
    assert done["reports"][0][0] == "INFO"
    assert escape["result"] == ["CANCELLED"] and escape["new"] == 0
    assert "Cancelling..." in escape["statuses"]
    assert escape["reports"] == [["INFO", "S2AG: cancelled; nothing was changed"]]
    for case in (done, escape):
        assert not case["running_after"] and not case["worker_left"]
