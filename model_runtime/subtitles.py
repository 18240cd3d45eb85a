# SPDX-License-Identifier: GPL-3.0-or-later
"""Text tracks in the formats people have: SRT/WebVTT subtitles, word-timing JSON, plain text.

Each source becomes one `TextTrack` in one of three shapes, which `generate.Request(text=track)`
takes as it is:

    words  timed words (a Whisper-style JSON)
    lines  [(start_s, end_s, text)] (subtitles): aligned line by line
    text   an untimed transcript (.txt): aligned automatically

`check_against_audio` then refuses a track that cannot belong to the speech (no words, timings
past its end, far more words than the speech can hold). No bpy here: the add-on gathers the
scene's text strips into `lines` itself.
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import S2AGInputError
from .text import TimedWord, as_timed_word, read_transcript, tokenize

# Faster than any real speech (auctioneers reach about 6 words a second): such a text cannot
# be the transcript of the audio.
MAX_WORDS_PER_SECOND = 7.0
# Timings may overrun the audio by this much (subtitles linger, recognisers round up).
END_TOLERANCE_S = 0.5

_TIMESTAMP = r"(?:(\d+):)?(\d{1,2}):(\d{1,2})(?:[.,](\d{1,3}))?"
_CUE_TIMING = re.compile(rf"^\s*{_TIMESTAMP}\s*-->\s*{_TIMESTAMP}(?=\s|$)")  # then settings
_TAG = re.compile(r"<[^>]*>|\{\\[^}]*\}")  # <i>, <v Name>, <00:01.000>, {\an8}
# A WebVTT comment, style or region block: the keyword alone or followed by a space at the
# block's start, with no cue timing on the next line (then it begins a cue id: "NOTE 1").
_VTT_SKIPPED_BLOCK = re.compile(r"^(?:NOTE|STYLE|REGION)(?:[ \t]|$)")
_CUE_NUMBER = re.compile(r"^\s*\d+\s*$")
_EXPECTED_CUES = "cues like '00:00:01,000 --> 00:00:03,500' followed by their text"


@dataclass(frozen=True)
class TextTrack:
    """One text source, in exactly one of its three shapes, named for messages."""

    words: tuple | None = None       # TimedWord, ...
    lines: tuple | None = None       # (start_s, end_s, text), ...
    text: str | None = None
    source: str = "the text"
    notes: tuple = ()                # what the user should know about how it was read

    @classmethod
    def of(cls, text, source: str = "the text") -> TextTrack | None:
        """A track as it is; plain text (untimed) or timed words ((word, start_s, end_s),
        dicts or TimedWords) as one; None stays None."""
        if text is None or isinstance(text, TextTrack):
            return text
        if isinstance(text, str):
            return cls(text=text, source=source)
        return cls(words=tuple(as_timed_word(w) for w in text), source=source)

    @property
    def word_count(self) -> int:
        if self.words is not None:
            return len(self.words)
        if self.lines is not None:
            return sum(len(tokenize(line)) for _, _, line in self.lines)
        return len(tokenize(self.text or ""))


# --------------------------------------------------------------------------------------------
# Subtitles (SRT and WebVTT share the cue syntax: "start --> end" then the text lines)


def _seconds(hours, minutes, seconds, millis, where: str) -> float:
    if int(minutes) >= 60 or int(seconds) >= 60:
        raise S2AGInputError(f"{where}: minutes and seconds run from 00 to 59; fix its timing")
    frac = (millis or "0").ljust(3, "0")  # "00:01.5" means 1.500 s
    return int(hours or 0) * 3600 + int(minutes) * 60 + int(seconds) + int(frac) / 1000


def _clean_cue_text(lines: list[str]) -> str:
    """Tags out, character references decoded (WebVTT writes & as &amp;)."""
    return " ".join(html.unescape(_TAG.sub("", line)).strip() for line in lines).strip()


def _blocks(content: str) -> list:
    """The runs of non-blank rows, each [(line number, row), ...]."""
    rows = content.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    blocks, current = [], []
    for number, row in enumerate(rows, start=1):
        if row.strip():
            current.append((number, row))
        elif current:
            blocks.append(current)
            current = []
    return blocks + ([current] if current else [])


def _cue_timing(number: int, row: str, source: str) -> tuple:
    """(where, start_s, end_s) of a cue's timing row, or an error naming the line."""
    where = f"{source}, line {number} ({row.strip()!r})"
    timing = _CUE_TIMING.match(row)
    if timing is None:
        raise S2AGInputError(f"{where}: not a cue timing like '00:00:01,000 --> "
                             "00:00:03,500' (no negative times); fix it, or its words "
                             "would be lost")
    g = timing.groups()
    return where, _seconds(*g[:4], where), _seconds(*g[4:], where)


def _timed_lines(cues, source: str, expected: str = _EXPECTED_CUES) -> tuple:
    """(where, start_s, end_s, text) cues -> ((start_s, end_s, text), ...) sorted by start,
    those without words dropped; a cue that ends before it starts is an error."""
    kept = []
    for where, start, end, text in cues:
        if end == start:
            raise S2AGInputError(f"{where}: the cue starts and ends at the same time; give "
                                 "it the time its words are spoken")
        if end < start:
            raise S2AGInputError(f"{where}: the cue ends before it starts; fix its timing")
        if tokenize(text):
            kept.append((start, end, text))
    if not kept:
        raise S2AGInputError(f"{source} holds no timed lines with words (expected {expected})")
    return tuple(sorted(kept, key=lambda c: c[0]))


def _lone_cue_number(block: list, following: list) -> bool:
    """A cue number on its own, its timing after a blank line (or nothing after it)."""
    return len(block) == 1 and bool(_CUE_NUMBER.match(block[0][1])) and (
        not following or "-->" in following[0][0][1])


def parse_subtitles(content: str, source: str = "the subtitles") -> tuple:
    """SRT or WebVTT text -> ((start_s, end_s, text), ...) sorted by start, empty cues dropped.
    A cue whose timing cannot be read is an error naming its line: its words would be lost.
    Text after a blank line inside a cue stays in the cue; a timing row with no blank line
    before it starts the next cue (its number, on the row above, is not a word)."""
    vtt = content.lstrip("\ufeff \t\r\n").startswith("WEBVTT")
    blocks = _blocks(content)
    cues = []   # [where, start, end, text rows]
    for k, block in enumerate(blocks):
        if vtt and _VTT_SKIPPED_BLOCK.match(block[0][1].strip()) and not (
                len(block) > 1 and "-->" in block[1][1]):
            continue
        first = next((i for i, (_, r) in enumerate(block) if "-->" in r), None)
        if first is None:   # the WEBVTT header, or words after a blank line inside a cue
            if cues and not _lone_cue_number(block, blocks[k + 1:]):
                cues[-1][3].extend(r for _, r in block)
            continue
        for j, (number, row) in enumerate(block[first:]):
            if j and not _CUE_TIMING.match(row):
                cues[-1][3].append(row)
                continue
            if j and cues[-1][3] and _CUE_NUMBER.match(cues[-1][3][-1]):
                cues[-1][3].pop()   # the number of the cue that starts here
            cues.append([*_cue_timing(number, row, source), []])
    return _timed_lines(((w, s, e, _clean_cue_text(rows)) for w, s, e, rows in cues), source)


def looks_like_subtitles(content: str) -> bool:
    head = content.lstrip("\ufeff \t\n")
    return head.startswith("WEBVTT") or any(_CUE_TIMING.match(r) for r in head.split("\n")[:8])


# YouTube's .sbv: "0:00:00.599,0:00:04.160" then the text, cues apart by blank lines.
_SBV_STAMP = r"\d+:\d{1,2}:\d{1,2}(?:\.\d{1,3})?"
_SBV_TIMING = re.compile(rf"^[ \t]*({_SBV_STAMP})[ \t]*,[ \t]*({_SBV_STAMP})[ \t]*$", re.M)


def looks_like_sbv(content: str) -> bool:
    return any(_SBV_TIMING.match(r) for r in content.lstrip("\ufeff \t\r\n").split("\n")[:8])


def parse_sbv(content: str, source: str = "the subtitles") -> tuple:
    """YouTube SBV -> lines: its timing rows written as SRT timings (same line numbers)."""
    return parse_subtitles(_SBV_TIMING.sub(r"\1 --> \2", content), source)


# Advanced SubStation Alpha (.ass, Aegisub): "Dialogue:" rows of the [Events] section, their
# fields named by its "Format:" row; "{\i1}" overrides and "\N" line breaks in the text.
_ASS_SECTION = re.compile(r"^[ \t]*\[(?:Script Info|Events|V4\+? Styles)\][ \t]*$",
                          re.M | re.I)
_ASS_FORMAT = "layer, start, end, style, name, marginl, marginr, marginv, effect, text"
_ASS_TIME = re.compile(r"^\s*(\d+):(\d{1,2}):(\d{1,2})(?:\.(\d{1,3}))?\s*$")
_ASS_CODES = re.compile(r"\{[^}]*\}|\\[Nnh]")


def looks_like_ass(content: str) -> bool:
    return bool(_ASS_SECTION.search(content[:4096]))


def parse_ass(content: str, source: str = "the subtitles") -> tuple:
    """ASS/SSA subtitles -> lines (Comment rows and other sections skipped)."""
    fields, in_events, cues = _ASS_FORMAT.split(", "), False, []
    for number, row in enumerate(content.replace("\r\n", "\n").split("\n"), start=1):
        line = row.strip().lstrip("\ufeff")
        if line.startswith("["):
            in_events = line.lower() == "[events]"
            continue
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if not in_events or key not in ("format", "dialogue"):
            continue
        if key == "format":
            fields = [f.strip().lower() for f in value.split(",")]
            continue
        where = f"{source}, line {number} ({line[:60]!r})"
        entry = dict(zip(fields, value.split(",", len(fields) - 1)))
        times = [_ASS_TIME.match(entry.get(k, "")) for k in ("start", "end")]
        if "text" not in entry or not all(times):
            raise S2AGInputError(f"{where}: not a Dialogue row with the fields of its Format "
                                 "row (Start and End like 0:00:01.50, the Text last); fix "
                                 "it, or its words would be lost")
        start, end = (_seconds(*t.groups(), where) for t in times)
        text = " ".join(_clean_cue_text([_ASS_CODES.sub(" ", entry["text"])]).split())
        cues.append((where, start, end, text))
    return _timed_lines(cues, source, "'Dialogue: 0,0:00:01.00,0:00:03.50,...' rows in an "
                        "[Events] section")


# --------------------------------------------------------------------------------------------
# Word timings (Whisper, whisperX, faster-whisper, stable-ts all write this shape)


def _word_entries(data, source: str) -> tuple[list, list]:
    """(word dicts, segment dicts) from {"segments": [{"words": [...]}]}, {"words": [...]}
    or a bare list of words."""
    if isinstance(data, list):
        return data, []
    if not isinstance(data, dict):
        raise S2AGInputError(f"{source} is JSON but not an object with 'segments' or 'words'")
    segments = data.get("segments") or []
    if not isinstance(segments, list):
        raise S2AGInputError(f"{source}: 'segments' must be a list")
    segments = [seg for seg in segments if isinstance(seg, dict)]
    from_segments = []
    if any(seg.get("words") for seg in segments):
        # whisperX leaves "words": [] where it cannot align a segment: its text still counts
        from_segments = [w for seg in segments
                         for w in (seg.get("words") or _spread_segment(seg, source))]
    words = from_segments or data.get("words") or []
    if not isinstance(words, list):
        raise S2AGInputError(f"{source}: 'words' must be a list")
    return words, segments


def _spread_segment(segment: dict, source: str) -> list:
    """A segment's text as word entries spread over its span, each word's share as long as
    its letters; without a span, untimed words (they take the previous word's end)."""
    text = segment.get("text")
    tokens = tokenize(text) if isinstance(text, str) else []
    where = f"{source}, the segment at {segment.get('start')!r}"
    start, end = _number(segment, "start", where), _number(segment, "end", where)
    if start is None or end is None or end < start:
        return [{"word": t} for t in tokens]
    weights = [len(t) for t in tokens]
    edges = [start + (end - start) * sum(weights[:i]) / max(sum(weights), 1)
             for i in range(len(tokens) + 1)]
    return [{"word": t, "start": a, "end": b} for t, a, b in zip(tokens, edges, edges[1:])]


def _number(entry: dict, key: str, where: str = ""):
    """A time in seconds, or None where the entry has none (null or missing); anything else
    that is not a finite time, 0 or more, is an error naming the entry."""
    value = entry.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value < 0:
        raise S2AGInputError(f"{where}: '{key}' must be a time in seconds (a number, 0 or "
                             f"more), got {value!r}")
    return float(value)


def _timed_tokens(entries: list, source: str) -> list[TimedWord]:
    """Entries -> one TimedWord per token; an entry of several tokens ("well-known") shares
    its span, and an entry without timings (recognisers skip some numerals) takes the
    previous word's end."""
    out: list[TimedWord] = []
    for i, entry in enumerate(entries, start=1):
        where = f"{source}, word {i}"
        if not isinstance(entry, dict):
            raise S2AGInputError(f"{source}: each word must be an object with 'word', 'start' "
                                 f"and 'end', got {entry!r}")
        word = entry.get("word", entry.get("text", ""))
        if not isinstance(word, str):
            raise S2AGInputError(f"{where}: 'word' must be text, got {json.dumps(word)}")
        tokens = tokenize(word)
        if not tokens:
            continue
        start, end = _number(entry, "start", where), _number(entry, "end", where)
        previous_end = out[-1].end if out else 0.0
        start = previous_end if start is None else start
        end = start if end is None or end < start else end
        step = (end - start) / len(tokens)
        out.extend(TimedWord(t, start + i * step, start + (i + 1) * step)
                   for i, t in enumerate(tokens))
    return out


def parse_word_json(content, source: str = "the word timings") -> TextTrack:
    """Whisper-style JSON (text or already parsed) -> timed words, or subtitle-like lines when
    it has segments without word timings."""
    if isinstance(content, str):
        try:
            content = json.loads(content.lstrip("\ufeff"))
        except json.JSONDecodeError as exc:
            raise S2AGInputError(f"{source} is not valid JSON ({exc.msg} at line {exc.lineno}); "
                                 "export the word timings again") from None
        except RecursionError:
            raise S2AGInputError(f"{source} is nested too deeply to be word timings "
                                 "(lists inside lists thousands deep); export them again") \
                from None
    entries, segments = _word_entries(content, source)
    words = _timed_tokens(entries, source)
    if words and not any(isinstance(e, dict) and (e.get("start") is not None
                                                  or e.get("end") is not None)
                         for e in entries):
        # words without a single timing: a transcript, aligned to the speech like a .txt
        return TextTrack(text=" ".join(w.word for w in words), source=source)
    if words:
        return TextTrack(words=tuple(sorted(words, key=lambda w: w.start)), source=source)
    lines = tuple((float(s["start"]), float(s["end"]), str(s["text"]))
                  for i, s in enumerate(segments, start=1)
                  if isinstance(s, dict) and _number(s, "start", f"{source}, segment {i}")
                  is not None and _number(s, "end", f"{source}, segment {i}") is not None
                  and tokenize(str(s.get("text", ""))))
    if lines:
        return TextTrack(lines=lines, source=source)
    raise S2AGInputError(f"{source} holds no words (expected {{\"segments\": [{{\"words\": "
                         "[{\"word\", \"start\", \"end\"}]}]} or {\"words\": [...]})")


# --------------------------------------------------------------------------------------------
# Any source


def _refuse_rtf(content: str, source: str):
    raise S2AGInputError(f"{source} is an RTF document (formatted text, as TextEdit and WordPad "
                         "save it), not plain text: its formatting codes would be read as "
                         "words; save it as plain text (TextEdit: Format > Make Plain Text; "
                         "WordPad: Save as > Plain text document) and choose that file")


def _plain_text(content: str, source: str) -> TextTrack:
    if not tokenize(content):
        raise S2AGInputError(f"{source} has no words in it; put the spoken text in it")
    return TextTrack(text=content, source=source)


def _lines(parse):
    return lambda content, source: TextTrack(lines=parse(content, source), source=source)


@dataclass(frozen=True)
class TextFormat:
    """One kind of text file: its suffixes, whether some content holds it (`detect`, for files
    whose suffix does not say, or that share it), and its parser (content, source name) ->
    TextTrack. `pairing`: in a folder, of several text files named after one audio file the
    one of the lowest is read (None: never paired); `endings` (a.words.json, the words the
    command line saves) go before the plain suffixes of the same rank."""

    name: str
    kind: str            # what it holds, for messages: "subtitles", "a transcript", ...
    suffixes: tuple
    detect: Callable[[str], bool]
    parse: Callable[[str, str], TextTrack]
    pairing: int | None = None
    endings: tuple = ()


_JSON_START = re.compile(r"^[\[{]\s*(?:[\"{\[\]}\d-]|$)")
_RTF = TextFormat("RTF", "", (), lambda c: c.startswith("{\\rtf"), _refuse_rtf)
_PLAIN = TextFormat("plain text", "a transcript", (".txt",), lambda c: True, _plain_text,
                    pairing=2)
# Detection order: the first whose `detect` says yes reads a file its suffix does not name.
FORMATS = (
    _RTF,
    TextFormat("subtitles", "subtitles", (".srt", ".vtt"), looks_like_subtitles,
               _lines(parse_subtitles), pairing=1),
    TextFormat("YouTube subtitles", "subtitles", (".sbv",), looks_like_sbv, _lines(parse_sbv),
               pairing=1),
    TextFormat("ASS subtitles", "subtitles", (".ass", ".ssa"), looks_like_ass,
               _lines(parse_ass), pairing=1),
    TextFormat("word timings", "word timings", (".json",), lambda c: bool(_JSON_START.match(c)),
               parse_word_json, pairing=0, endings=(".words.json",)),
    _PLAIN,
)
# The text files read, in one place: suffix -> what it holds. The folder pairing and every
# message and help text that lists them come from here.
TEXT_FORMATS = {suffix: f.kind for f in FORMATS for suffix in f.suffixes}
TEXT_SUFFIXES = tuple(TEXT_FORMATS)
# Name ending -> its rank beside an audio file (lowest read), longest ending first.
PAIRED_ENDINGS = dict(sorted(
    {ending: (f.pairing, ending not in f.endings) for f in FORMATS if f.pairing is not None
     for ending in (*f.endings, *f.suffixes)}.items(), key=lambda e: -len(e[0])))


def described_formats() -> str:
    """'subtitles (.srt, .vtt, .sbv, .ass, .ssa), word timings (.json) or a transcript
    (.txt)'."""
    kinds = {}
    for suffix, kind in TEXT_FORMATS.items():
        kinds.setdefault(kind, []).append(suffix)
    parts = [f"{kind} ({', '.join(suffixes)})" for kind, suffixes in kinds.items()]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


def parse_text_source(content: str, name: str = "") -> TextTrack:
    """Text of a file or a Blender text block -> TextTrack: by its suffix, else (and for a
    .txt, with a note) by what it holds. RTF is refused whatever its name."""
    source = f"'{name}'" if name else "the text"
    suffix = Path(name).suffix.lower()
    head = content.lstrip("\ufeff \t\r\n")
    sharing = [f for f in FORMATS if suffix in f.suffixes]   # dialects may share a suffix
    named = next((f for f in sharing if f.detect(head)), sharing[0] if sharing else None)
    if named not in (None, _PLAIN) and not _RTF.detect(head):
        return named.parse(content, source)
    found = next(f for f in FORMATS if f.detect(head))
    track = found.parse(content, source)
    if named is _PLAIN and found is not _PLAIN:
        track = replace(track, notes=(*track.notes, f"{source} holds {found.name}, not plain "
                                      f"text: it was read as {found.name}"))
    return track


def read_text_file(path) -> TextTrack:
    """One of the TEXT_FORMATS files (UTF-8, BOM allowed) -> TextTrack."""
    path = Path(path)
    if not path.is_file():
        raise S2AGInputError(f"the text file {path} does not exist; choose the transcript or "
                             "subtitle file that goes with the speech")
    return parse_text_source(read_transcript(path), path.name)


def lines_track(lines, source: str = "the text strips") -> TextTrack:
    """Subtitle-like (start_s, end_s, text) entries gathered elsewhere (the scene's text
    strips): sorted, those without words dropped."""
    kept = tuple(sorted(((float(s), float(e), str(t)) for s, e, t in lines if tokenize(str(t))),
                        key=lambda c: c[0]))
    if not kept:
        raise S2AGInputError(f"{source} hold no words; add text strips with the spoken words "
                             "or choose another text source")
    return TextTrack(lines=kept, source=source)


# --------------------------------------------------------------------------------------------
# Does it fit the speech?


def check_against_audio(track: TextTrack, duration_s: float) -> TextTrack:
    """Refuse text that cannot belong to `duration_s` of speech; clip timings that overrun it
    a little (a lingering last subtitle) to the speech's end."""
    count = track.word_count
    if count == 0:
        raise S2AGInputError(f"{track.source} has no words; give the transcript of the speech")
    if count > MAX_WORDS_PER_SECOND * max(duration_s, 1.0):
        raise S2AGInputError(
            f"{track.source} has {count} words but the speech is only {duration_s:.1f} s long "
            f"(more than {MAX_WORDS_PER_SECOND:.0f} words a second): the text is longer than "
            "the audio; check that they belong together or trim the text")
    if track.lines is not None:
        # A subtitle may linger on screen after its words: only a line that starts after the
        # speech is text the audio does not have.
        last = max(start for start, _, _ in track.lines)
        if last >= duration_s:
            raise _past_the_end(track, last, duration_s, "starts")
        lines = tuple((s, min(e, duration_s), t) for s, e, t in track.lines
                      if min(e, duration_s) - s > 0.01)
        return replace(track, lines=lines)
    if track.words is not None:
        last = max(w.end for w in track.words)
        if last > duration_s + END_TOLERANCE_S:
            raise _past_the_end(track, last, duration_s, "ends")
        words = tuple(TimedWord(w.word, w.start, min(w.end, duration_s)) for w in track.words
                      if w.start < duration_s)
        return replace(track, words=words)
    return track


def _past_the_end(track: TextTrack, at: float, duration_s: float, verb: str):
    if duration_s / 10 <= at / 1000 <= duration_s + END_TOLERANCE_S:   # read as ms, it fits
        hint = ("; its times look like milliseconds (AssemblyAI and some other services write "
                "them so, Whisper writes seconds): convert them to seconds")
    elif "text strips" in track.source:
        hint = " (text strips count from the sound strip's start)"
    else:
        hint = ""
    return S2AGInputError(
        f"{track.source}: its last {'line' if verb == 'starts' else 'word'} {verb} at "
        f"{at:.2f} s but the speech ends at {duration_s:.2f} s, so the text is longer than the "
        f"audio; check that the timings belong to this audio{hint}")
