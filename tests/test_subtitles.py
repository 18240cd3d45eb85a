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
    assert subtitles.TextTrack.of(track) is track   # what generate.Request takes as it is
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
    assert flat.words[0].word == "a"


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
    assert batch.PAIRED_ENDINGS is subtitles.PAIRED_ENDINGS
    samples = {".txt": "hello there", ".srt": "1\n00:00:00,000 --> 00:00:01,000\nhello there\n",
               ".vtt": "WEBVTT\n\n00:00.000 --> 00:01.000\nhello there\n",
               ".sbv": "0:00:00.000,0:00:01.000\nhello there\n",
               ".ass": "[Events]\nDialogue: 0,0:00:00.00,0:00:01.00,Default,,0,0,0,,hello there\n",
               ".json": '[{"word": "hello", "start": 0, "end": 0.4}]'}
    samples[".ssa"] = samples[".ass"]
    for suffix, kind in subtitles.TEXT_FORMATS.items():
        content = samples[suffix]
        track = subtitles.parse_text_source(content, "clip" + suffix)
        shape = {"a transcript": track.text, "subtitles": track.lines,
                 "word timings": track.words}[kind]
        assert shape, suffix


# --------------------------------------------------------------------------- files as people have them

def test_a_whisperx_segment_without_words_keeps_its_text_within_its_times():
    data = {"segments": [
        {"start": 0.0, "end": 1.0, "text": " Hello there.",
         "words": [{"word": "Hello", "start": 0.1, "end": 0.4},
                   {"word": "there.", "start": 0.45, "end": 0.9}]},
        {"start": 1.0, "end": 3.0, "text": " one two three four", "words": []}]}
    words = subtitles.parse_word_json(data).words
    assert [w.word for w in words] == ["hello", "there", "one", "two", "three", "four"]
    spread = words[2:]
    assert spread[0].start == 1.0 and spread[-1].end == 3.0
    assert all(a.end <= b.start + 1e-9 for a, b in zip(spread, spread[1:]))


def test_a_blank_line_inside_an_srt_cue_keeps_its_second_line():
    srt = ("1\n00:00:00,000 --> 00:00:02,000\nfirst line\n\nsecond line\n\n"
           "2\n00:00:02,000 --> 00:00:03,000\nnext cue\n")
    assert subtitles.parse_subtitles(srt) == ((0.0, 2.0, "first line second line"),
                                              (2.0, 3.0, "next cue"))


@pytest.mark.parametrize("content", [
    "1\n00:00:00,000 --> 00:00:01,000\nhello there\n2\n00:00:01,000 --> 00:00:02,000\n"
    "general kenobi\n",
    "WEBVTT\n00:00.000 --> 00:01.000\nhello there\n00:01.000 --> 00:02.000\ngeneral kenobi\n",
])
def test_cues_without_a_blank_line_between_them_stay_apart(content):
    assert subtitles.parse_subtitles(content) == ((0.0, 1.0, "hello there"),
                                                  (1.0, 2.0, "general kenobi"))


def test_an_rtf_file_is_refused_with_save_as_plain_text():
    rtf = ("{\\rtf1\\ansi\\ansicpg1252\\cocoartf2639\n{\\fonttbl\\f0\\fswiss Helvetica;}\n"
           "\\f0\\fs24 \\cf0 and mister john dashwood}")
    for name in ("talk.rtf", "talk.txt", ""):
        with pytest.raises(S2AGInputError, match="RTF.*save it as plain text"):
            subtitles.parse_text_source(rtf, name)


SBV = """0:00:00.200,0:00:02.210
and mister John Dashwood, had then

0:00:02.250,0:00:04.000
leisure to consider
"""

ASS = """[Script Info]
Title: talk
ScriptType: v4.00+

[V4+ Styles]
Format: Name, Fontname, Fontsize
Style: Default,Arial,20

[Events]
Format: Layer, Start, End, Style, Name, MarginL, MarginR, MarginV, Effect, Text
Dialogue: 0,0:00:00.20,0:00:02.21,Default,,0,0,0,,{\\i1}and mister John{\\i0}\\NDashwood, had then
Comment: 0,0:00:01.00,0:00:02.00,Default,,0,0,0,,not spoken
Dialogue: 0,0:00:02.25,0:00:04.00,Default,,0,0,0,,leisure to consider
"""


@pytest.mark.parametrize("content, name", [(SBV, "talk.sbv"), (SBV, ""), (ASS, "talk.ass"),
                                           (ASS, "Text")])
def test_youtube_sbv_and_ass_subtitles_are_read_as_cues(content, name):
    track = subtitles.parse_text_source(content, name)
    assert track.lines == ((0.2, 2.21, "and mister John Dashwood, had then"),
                           (2.25, 4.0, "leisure to consider"))


def test_a_txt_holding_srt_is_read_as_srt_with_a_note():
    track = subtitles.parse_text_source(SRT, "talk.txt")
    assert track.lines == ((0.2, 2.21, "and mister John Dashwood had then"),
                           (2.25, 4.0, "leisure to consider"))
    assert any("talk.txt" in n and "subtitles" in n for n in track.notes), track.notes
    assert subtitles.parse_text_source("just words", "plain.txt").notes == ()


def test_vtt_cue_ids_that_begin_with_note_or_style_are_cues():
    vtt = ("WEBVTT\n\nNOTE a real comment\nspanning two lines\n\n"
           "NOTE 1\n00:00.000 --> 00:01.000\nhello there\n\n"
           "STYLE-intro\n00:01.000 --> 00:02.000\ngeneral kenobi\n\n"
           "NOTEBOOK\n00:02.000 --> 00:03.000\nyou are a bold one\n\n"
           "STYLE\n::cue { color: yellow }\n")
    assert subtitles.parse_subtitles(vtt) == ((0.0, 1.0, "hello there"),
                                              (1.0, 2.0, "general kenobi"),
                                              (2.0, 3.0, "you are a bold one"))


def test_word_times_in_milliseconds_get_a_hint_about_units():
    assembly = {"text": "hello there", "words": [
        {"text": "hello", "start": 250, "end": 650, "confidence": 0.9},
        {"text": "there", "start": 700, "end": 1100, "confidence": 0.9}]}
    track = subtitles.parse_text_source(json.dumps(assembly), "talk.json")
    with pytest.raises(S2AGInputError, match="milliseconds"):
        subtitles.check_against_audio(track, 1.5)
    late = subtitles.parse_word_json({"words": [{"word": "a", "start": 0, "end": 9.0}]})
    with pytest.raises(S2AGInputError) as info:
        subtitles.check_against_audio(late, 7.1)
    assert "milliseconds" not in str(info.value)


def test_file_text_past_the_end_does_not_speak_of_strips():
    track = subtitles.parse_text_source(SRT, "talk.srt")
    with pytest.raises(S2AGInputError) as info:
        subtitles.check_against_audio(track, 2.0)
    assert "longer than the audio" in str(info.value) and "strip" not in str(info.value)
    strips = subtitles.lines_track([(0.0, 1.0, "a"), (3.0, 4.0, "b")])
    with pytest.raises(S2AGInputError, match="text strips count from the sound strip"):
        subtitles.check_against_audio(strips, 2.0)


def test_a_second_json_dialect_shares_the_suffix_by_its_detector(monkeypatch):
    # an editor's transcript export: {"transcript": [{"t": seconds, "w": word}]}
    def parse(content, source):
        rows = json.loads(content)["transcript"]
        return subtitles.TextTrack(words=tuple(
            subtitles.TimedWord(r["w"], r["t"], r["t"] + 0.2) for r in rows), source=source)

    editor = subtitles.TextFormat("editor transcript", "word timings", (".json",),
                                  lambda c: '"transcript"' in c[:200], parse, pairing=0)
    monkeypatch.setattr(subtitles, "FORMATS", (editor, *subtitles.FORMATS))
    track = subtitles.parse_text_source('{"transcript": [{"t": 0.5, "w": "hi"}]}', "e.json")
    assert [(w.word, w.start) for w in track.words] == [("hi", 0.5)]
    whisper = subtitles.parse_text_source('{"words": [{"word": "a", "start": 0, "end": 1}]}',
                                          "w.json")
    assert whisper.words[0].word == "a"


def test_the_folder_pairing_order_is_the_formats():
    ranks = subtitles.PAIRED_ENDINGS
    assert list(ranks)[0] == ".words.json"   # longest ending first, so a.words.json pairs a
    order = sorted(ranks, key=ranks.get)
    assert order[:2] == [".words.json", ".json"] and order[-1] == ".txt"
    assert set(ranks) == {".words.json", *subtitles.TEXT_SUFFIXES}
