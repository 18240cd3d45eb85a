# SPDX-License-Identifier: GPL-3.0-or-later
"""Text tracks in the formats people have: SRT/WebVTT subtitles, word-timing JSON, plain text.

Each source becomes one `TextTrack`, the three shapes `generate.Request` accepts:

    words  timed words (a Whisper-style JSON)        -> Request(text=words)
    lines  [(start_s, end_s, text)] (subtitles)      -> Request(text=None, line_timings=lines)
    text   an untimed transcript (.txt)              -> Request(text=text), aligned automatically

`check_against_audio` then refuses a track that cannot belong to the speech (no words, timings
past its end, far more words than the speech can hold). No bpy here: the add-on gathers the
scene's text strips into `lines` itself.
"""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import S2AGInputError
from .text import TimedWord, read_transcript, tokenize

# Faster than any real speech (auctioneers reach about 6 words a second): such a text cannot
# be the transcript of the audio.
MAX_WORDS_PER_SECOND = 7.0
# Timings may overrun the audio by this much (subtitles linger, recognisers round up).
END_TOLERANCE_S = 0.5

# The text files read, in one place: suffix -> what it holds. The parser dispatch, the
# folder pairing and every message and help text that lists them come from here.
TEXT_FORMATS = {".txt": "a transcript", ".srt": "subtitles", ".vtt": "subtitles",
                ".json": "word timings"}
TEXT_SUFFIXES = tuple(TEXT_FORMATS)
SUBTITLE_SUFFIXES = tuple(s for s, kind in TEXT_FORMATS.items() if kind == "subtitles")


def described_formats() -> str:
    """'a transcript (.txt), subtitles (.srt, .vtt) or word timings (.json)'."""
    kinds = {}
    for suffix, kind in TEXT_FORMATS.items():
        kinds.setdefault(kind, []).append(suffix)
    parts = [f"{kind} ({', '.join(suffixes)})" for kind, suffixes in kinds.items()]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


_TIMESTAMP = r"(?:(\d+):)?(\d{1,2}):(\d{1,2})(?:[.,](\d{1,3}))?"
_CUE_TIMING = re.compile(rf"^\s*{_TIMESTAMP}\s*-->\s*{_TIMESTAMP}(?=\s|$)")  # then settings
_TAG = re.compile(r"<[^>]*>|\{\\[^}]*\}")  # <i>, <v Name>, <00:01.000>, {\an8}
_VTT_SKIPPED_BLOCKS = ("NOTE", "STYLE", "REGION")


@dataclass(frozen=True)
class TextTrack:
    """One text source, in exactly one of its three shapes, named for messages."""

    words: tuple | None = None       # TimedWord, ...
    lines: tuple | None = None       # (start_s, end_s, text), ...
    text: str | None = None
    source: str = "the text"

    def request_fields(self) -> dict:
        """The `text` and `line_timings` arguments of `generate.Request`."""
        if self.words is not None:
            return {"text": list(self.words), "line_timings": None}
        if self.lines is not None:
            return {"text": None, "line_timings": list(self.lines)}
        return {"text": self.text, "line_timings": None}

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


def parse_subtitles(content: str, source: str = "the subtitles") -> tuple:
    """SRT or WebVTT text -> ((start_s, end_s, text), ...) sorted by start, empty cues dropped.
    A cue whose timing cannot be read is an error naming its line: its words would be lost."""
    rows = content.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    blocks, current = [], []
    for number, row in enumerate(rows, start=1):
        if row.strip():
            current.append((number, row))
        elif current:
            blocks.append(current)
            current = []
    blocks += [current] if current else []
    cues = []
    for block in blocks:
        if block[0][1].strip().startswith(_VTT_SKIPPED_BLOCKS):
            continue
        timing_row = next((i for i, (_, r) in enumerate(block) if "-->" in r), None)
        if timing_row is None:
            continue  # the WEBVTT header, a stray cue number, a comment
        number, row = block[timing_row]
        where = f"{source}, line {number} ({row.strip()!r})"
        timing = _CUE_TIMING.match(row)
        if timing is None:
            raise S2AGInputError(f"{where}: not a cue timing like '00:00:01,000 --> "
                                 "00:00:03,500' (no negative times); fix it, or its words "
                                 "would be lost")
        g = timing.groups()
        start, end = _seconds(*g[:4], where), _seconds(*g[4:], where)
        text = _clean_cue_text([r for _, r in block[timing_row + 1:]])
        if end == start:
            raise S2AGInputError(f"{where}: the cue starts and ends at the same time; give "
                                 "it the time its words are spoken")
        if end < start:
            raise S2AGInputError(f"{where}: the cue ends before it starts; fix its timing")
        if tokenize(text):
            cues.append((start, end, text))
    if not cues:
        raise S2AGInputError(f"{source} holds no timed lines with words (expected cues like "
                             "'00:00:01,000 --> 00:00:03,500' followed by their text)")
    return tuple(sorted(cues, key=lambda c: c[0]))


def looks_like_subtitles(content: str) -> bool:
    head = content.lstrip("\ufeff \t\n")
    return head.startswith("WEBVTT") or any(_CUE_TIMING.match(r) for r in head.split("\n")[:8])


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
    from_segments = [w for seg in segments if isinstance(seg, dict)
                     for w in (seg.get("words") or [])]
    words = from_segments or data.get("words") or []
    if not isinstance(words, list):
        raise S2AGInputError(f"{source}: 'words' must be a list")
    return words, segments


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
            content = json.loads(content)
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


def parse_text_source(content: str, name: str = "") -> TextTrack:
    """Text of a file or a Blender text block -> TextTrack, by extension, else by content."""
    source = f"'{name}'" if name else "the text"
    suffix = Path(name).suffix.lower()
    stripped = content.lstrip("\ufeff \t\r\n")
    if suffix == ".json" or (not suffix and stripped[:1] in "{["):
        return parse_word_json(stripped, source)
    if suffix in SUBTITLE_SUFFIXES or (suffix != ".txt" and looks_like_subtitles(content)):
        return TextTrack(lines=parse_subtitles(content, source), source=source)
    if not tokenize(content):
        raise S2AGInputError(f"{source} has no words in it; put the spoken text in it")
    return TextTrack(text=content, source=source)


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
    return S2AGInputError(
        f"{track.source}: its last {'line' if verb == 'starts' else 'word'} {verb} at "
        f"{at:.2f} s but the speech ends at {duration_s:.2f} s, so the text is longer than the "
        "audio; check that the timings belong to this audio (text strips count from the sound "
        "strip's start)")
