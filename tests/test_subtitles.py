# SPDX-License-Identifier: GPL-3.0-or-later
"""Text tracks: SRT, WebVTT, Whisper-style word JSON, plain text, and the fit to the audio."""

import json

import pytest

from model_runtime import subtitles
from model_runtime.errors import S2AGInputError
from model_runtime.generate import ASSETS_DIR

SRT = """\ufeff1
00:00:00,200 --> 00:00:02,210
<i>and mister John</i> Dashwood had then

2
00:00:02,250 --> 00:00:04,000
{\\an8}leisure to consider

3
00:00:04,500 --> 00:00:05,000
...
"""

VTT = """WEBVTT - a header comment

NOTE this is skipped
00:00:00.000 --> 00:00:01.000 is not a cue here

intro
00:00.200 --> 00:02.210 align:start position:10%
<v Narrator>and mister john</v>
<00:00:01.000>dashwood had then

00:00:02.250 --> 00:00:04.000
leisure to consider
"""


def test_srt_cues_become_timed_lines_without_tags():
    track = subtitles.parse_text_source(SRT, "talk.srt")
    assert track.lines == ((0.2, 2.21, "and mister John Dashwood had then"),
                           (2.25, 4.0, "leisure to consider"))
    assert track.words is None and track.text is None
    assert track.request_fields() == {"text": None, "line_timings": list(track.lines)}
    assert track.word_count == 9


def test_vtt_skips_header_notes_and_cue_settings():
    track = subtitles.parse_text_source(VTT, "talk.vtt")
    assert track.lines == ((0.2, 2.21, "and mister john dashwood had then"),
                           (2.25, 4.0, "leisure to consider"))


def test_subtitles_are_sniffed_without_an_extension():
    assert subtitles.parse_text_source(VTT, "Text").lines is not None
    assert subtitles.parse_text_source(SRT.lstrip("\ufeff"), "").lines is not None


def test_broken_subtitles_say_what_is_wrong():
    with pytest.raises(S2AGInputError, match="ends before it starts"):
        subtitles.parse_subtitles("1\n00:00:03,000 --> 00:00:01,000\nhello\n")
    with pytest.raises(S2AGInputError, match="no timed lines"):
        subtitles.parse_text_source("just words, no cues", "x.srt")


def test_whisper_segments_and_flat_word_lists():
    nested = {"text": " Hello there.", "segments": [
        {"start": 0.0, "end": 1.0, "text": " Hello there.",
         "words": [{"word": " Hello", "start": 0.1, "end": 0.4},
                   {"word": " there.", "start": 0.45, "end": 0.9}]},
        {"start": 1.0, "end": 2.0, "text": " Well-known",
         "words": [{"word": " Well-known", "start": 1.0, "end": 1.6},
                   {"word": " 42", "score": 0.3}]}]}
    words = subtitles.parse_word_json(json.dumps(nested)).words
    assert [(w.word, round(w.start, 2), round(w.end, 2)) for w in words] == [
        ("hello", 0.1, 0.4), ("there", 0.45, 0.9), ("well", 1.0, 1.3), ("known", 1.3, 1.6),
        ("42", 1.6, 1.6)]  # an untimed word takes the previous word's end
    flat = subtitles.parse_text_source(json.dumps({"words": [
        {"word": "a", "start": 0.0, "end": 0.2}]}), "w.json")
    assert flat.request_fields()["text"][0].word == "a"


def test_segments_without_word_timings_become_lines():
    data = {"segments": [{"start": 0.0, "end": 2.0, "text": "one two"},
                         {"start": 2.0, "end": 3.0, "text": "three"}]}
    assert subtitles.parse_word_json(data).lines == ((0.0, 2.0, "one two"), (2.0, 3.0, "three"))


def test_bundled_word_timings_and_transcript_read(tmp_path):
    speech = ASSETS_DIR / "speech"
    words = subtitles.read_text_file(speech / "austen_0870.words.json").words
    assert len(words) == 22 and words[0].word == "and"
    plain = subtitles.read_text_file(speech / "austen_0870.txt")
    assert plain.text.startswith("and mister john") and plain.word_count == 22
    with pytest.raises(S2AGInputError, match="does not exist"):
        subtitles.read_text_file(tmp_path / "missing.srt")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(S2AGInputError, match="not valid JSON"):
        subtitles.read_text_file(tmp_path / "bad.json")
    (tmp_path / "empty.txt").write_text("  \n")
    with pytest.raises(S2AGInputError, match="empty"):
        subtitles.read_text_file(tmp_path / "empty.txt")


def test_text_strips_become_sorted_lines_without_empty_ones():
    track = subtitles.lines_track([(2.0, 3.0, "second"), (0.0, 1.5, "first"), (1.5, 2, " ")])
    assert track.lines == ((0.0, 1.5, "first"), (2.0, 3.0, "second"))
    with pytest.raises(S2AGInputError, match="hold no words"):
        subtitles.lines_track([(0.0, 1.0, "")])


def test_text_longer_than_the_audio_is_refused():
    lines = subtitles.TextTrack(lines=((0.0, 2.0, "hello there"), (7.5, 9.0, "late line")))
    with pytest.raises(S2AGInputError, match="longer than the audio"):
        subtitles.check_against_audio(lines, 7.1)
    words = subtitles.parse_word_json({"words": [{"word": "a", "start": 0, "end": 9.0}]})
    with pytest.raises(S2AGInputError, match="longer than the audio"):
        subtitles.check_against_audio(words, 7.1)
    wordy = subtitles.TextTrack(text="word " * 100)
    with pytest.raises(S2AGInputError, match="100 words.*longer than the audio"):
        subtitles.check_against_audio(wordy, 7.1)
    with pytest.raises(S2AGInputError, match="no words"):
        subtitles.check_against_audio(subtitles.TextTrack(text=" ... "), 7.1)


def test_a_lingering_last_subtitle_is_clipped_to_the_speech():
    track = subtitles.TextTrack(lines=((0.0, 2.0, "hello"), (6.0, 9.0, "bye")))
    assert subtitles.check_against_audio(track, 7.1).lines[-1] == (6.0, 7.1, "bye")


# --------------------------------------------------------------------------- words never lost

def test_a_cue_with_an_unreadable_timing_is_named_not_dropped():
    srt = ("1\n00:00:00,000 --> 00:00:01,000\nhello there\n\n"
           "2\n-00:00:01,000 --> 00:00:02,000\nthese words\n\n"
           "3\n00:00:02,000 --> 00:00:03,000\nagain\n")
    with pytest.raises(S2AGInputError, match=r"line 6 .*not a cue timing.*would be lost"):
        subtitles.parse_subtitles(srt, "'talk.srt'")
    bad = "1\n00:00:01,000 --> 00:00:0x,000\nwords\n"
    with pytest.raises(S2AGInputError, match="line 2 .*not a cue timing"):
        subtitles.parse_subtitles(bad)
    with pytest.raises(S2AGInputError, match="run from 00 to 59"):
        subtitles.parse_subtitles("1\n00:00:75,000 --> 00:00:80,000\nwords\n")


def test_equal_and_reversed_cue_timings_say_which():
    with pytest.raises(S2AGInputError, match="line 2 .*starts and ends at the same time"):
        subtitles.parse_subtitles("1\n00:00:01,000 --> 00:00:01,000\nwords\n")
    with pytest.raises(S2AGInputError, match="line 2 .*ends before it starts"):
        subtitles.parse_subtitles("1\n00:00:02,000 --> 00:00:01,000\nwords\n")


def test_webvtt_character_references_are_decoded():
    vtt = "WEBVTT\n\n00:00.000 --> 00:02.000\nFish &amp; chips &lt;3 &#233;t&eacute;\n"
    ((_, _, text),) = subtitles.parse_subtitles(vtt)
    assert text == "Fish & chips <3 été"


def test_word_timings_that_are_all_null_are_aligned_like_a_transcript():
    data = {"words": [{"word": "hello", "start": None, "end": None},
                      {"word": "world", "start": None, "end": None}]}
    track = subtitles.parse_word_json(data)
    assert track.text == "hello world" and track.words is None   # aligned to the speech


def test_bad_word_entries_are_errors_that_name_the_word():
    def words(*entries):
        return {"words": list(entries)}
    ok = {"word": "fine", "start": 0.0, "end": 0.4}
    with pytest.raises(S2AGInputError, match="word 2: 'word' must be text, got null"):
        subtitles.parse_word_json(words(ok, {"word": None, "start": 0.5, "end": 0.9}))
    for bad in (float("nan"), -1.0, "1.5", float("inf")):
        with pytest.raises(S2AGInputError, match="word 2: 'start' must be a time in seconds"):
            subtitles.parse_word_json(words(ok, {"word": "x", "start": bad, "end": 2.0}))


def test_word_timings_nested_too_deeply_are_refused_with_a_message():
    with pytest.raises(S2AGInputError, match="nested too deeply"):
        subtitles.parse_word_json("[" * 100_000 + "]" * 100_000)


def test_one_list_of_text_formats_serves_dispatch_pairing_and_messages():
    from model_runtime import batch
    described = subtitles.described_formats()
    assert all(s in described for s in subtitles.TEXT_FORMATS)
    assert batch.TEXT_SUFFIXES is subtitles.TEXT_SUFFIXES
    samples = {"a transcript": "hello there", "subtitles": "1\n00:00:00,000 --> 00:00:01,000\n"
               "hello there\n", "word timings": '[{"word": "hello", "start": 0, "end": 0.4}]'}
    for suffix, kind in subtitles.TEXT_FORMATS.items():
        content = samples[kind]
        if suffix == ".vtt":
            content = "WEBVTT\n\n00:00.000 --> 00:01.000\nhello there\n"
        track = subtitles.parse_text_source(content, "clip" + suffix)
        shape = {"a transcript": track.text, "subtitles": track.lines,
                 "word timings": track.words}[kind]
        assert shape, suffix
