# SPDX-License-Identifier: GPL-3.0-or-later
"""Word timings from pocketsphinx: forced alignment of a transcript, and recognition of
speech that has none.

pocketsphinx (BSD-2-Clause, with its US English acoustic model, dictionary and language
model) is imported lazily: the full builds bundle its wheels, and where it cannot load
(the platform build, an unlisted platform) `align_transcript` falls back to the energy aligner
(`align.align_words`) and says so in its `Alignment`.

- `force_align(words, wav16k)`: the words' onsets and offsets; words the dictionary lacks
  (names, numbers) get pronunciations (numbers spelled out, other words by spelling rules).
- `align_transcript(text, wav16k, line_timings)`: what `generate` and the add-on use: an untimed
  transcript force-aligned as a whole, subtitle lines each inside their cue, the energy
  aligner wherever pocketsphinx is missing or cannot match the words to the audio.
- `recognise(wav16k)`: the words pocketsphinx hears, with times (progress, cancel).

Every decode is fed in blocks and stops past a time limit proportional to the audio's
length, so a transcript that does not match cannot hang a run. The limit counts the
decoding thread's processor time, not the clock's: on a busy machine (Blender rendering,
other jobs) a decode gets less of the processor and takes longer, without doing more work.
"""

from __future__ import annotations

import functools
import re
import time
import unicodedata
from dataclasses import dataclass, field

import numpy as np

from . import align
from .errors import S2AGInputError
from .text import TimedWord, tokenize
from .timing import SAMPLE_RATE

ENGINE = "pocketsphinx"
FALLBACK = "energy"
FRAME_RATE = 100          # pocketsphinx frames per second
BLOCK_S = 1.0             # audio fed per call: progress and cancel granularity
# Decoding time allowed (the decoding thread's processor time), in seconds per second of
# audio, plus a constant. Alignment needs about 0.03 s per second of audio, recognition 0.3 s.
ALIGN_LIMIT_PER_S = 0.5
RECOGNISE_LIMIT_PER_S = 2.0
LIMIT_BASE_S = 5.0
# Recognised words less likely than this (posterior) are dropped: noise heard as "huh".
MIN_WORD_PROB = 0.05
WIDE_BEAMS = {"beam": 1e-80, "wbeam": 1e-60, "pbeam": 1e-80}   # the second attempt's search
ALIGN_PAD_S = 0.25        # silence put around the speech for it
CUE_PAD_S = 0.15          # a cue's audio is cut this much wider (subtitles start late)
_FILLERS = re.compile(r"^(<s>|</s>|<sil>|\[.*\]|\+\+.*\+\+)$")


class Cancelled(Exception):
    """The user cancelled (Esc in Blender, Ctrl-C on the command line)."""


@dataclass
class Alignment:
    """How a transcript got its times: `method` is "pocketsphinx", "energy" (the fallback)
    or "given" (the text was timed already); `notes` say why a fallback was taken."""

    method: str
    notes: list = field(default_factory=list)
    lines_fallback: int = 0      # subtitle lines the energy aligner placed

    def describe(self) -> str:
        if self.method == "given":
            return "words timed by the text itself"
        if self.method == ENGINE:
            extra = (f" ({self.lines_fallback} lines by the energy aligner)"
                     if self.lines_fallback else "")
            return f"words aligned by pocketsphinx{extra}"
        return "words aligned by the energy aligner (pocketsphinx was not used)"


# --------------------------------------------------------------------------------------------
# Loading


@functools.cache
def load_error() -> str | None:
    """Why pocketsphinx cannot be used here, or None when it can (asked once a process)."""
    try:
        _module()
    except ImportError as exc:
        return str(exc)
    return None


def available() -> bool:
    return load_error() is None


def _module():
    try:
        import pocketsphinx
    except ImportError as exc:   # also the OSError of a broken native library, re-raised
        raise ImportError(f"pocketsphinx cannot be loaded ({exc})") from None
    except OSError as exc:
        raise ImportError(f"pocketsphinx cannot be loaded ({exc})") from None
    return pocketsphinx


def _decoder(**options):
    ps = _module()
    return ps.Decoder(samprate=SAMPLE_RATE, loglevel="FATAL", **options)


def _pcm(wav16k) -> bytes:
    wav = np.asarray(wav16k, dtype=np.float32)
    return (np.clip(np.nan_to_num(wav), -1.0, 1.0) * 32767.0).astype("<i2").tobytes()


def _decode(decoder, wav16k, limit_s: float, progress=None, cancelled=None) -> bool:
    """Feed the audio in blocks; False when the time limit (this thread's processor time)
    ran out."""
    pcm = _pcm(wav16k)
    block = int(BLOCK_S * SAMPLE_RATE) * 2
    t0 = time.thread_time()
    decoder.start_utt()
    try:
        for i in range(0, len(pcm), block):
            if cancelled is not None and cancelled():
                raise Cancelled
            if time.thread_time() - t0 > limit_s:
                return False
            decoder.process_raw(pcm[i:i + block], full_utt=False)
            if progress is not None:
                progress(min(i + block, len(pcm)), len(pcm))
    finally:
        decoder.end_utt()
    return True


def _segments(decoder, min_prob: float = 0.0) -> list[tuple[str, float, float]]:
    out = []
    for seg in decoder.seg() or ():
        word = re.sub(r"\(\d+\)$", "", seg.word)
        if _FILLERS.match(word) or seg.prob < min_prob:
            continue
        out.append((word, seg.start_frame / FRAME_RATE, (seg.end_frame + 1) / FRAME_RATE))
    return out


# --------------------------------------------------------------------------------------------
# Words the dictionary does not know

_ONES = ("zero one two three four five six seven eight nine ten eleven twelve thirteen "
         "fourteen fifteen sixteen seventeen eighteen nineteen").split()
_TENS = "_ _ twenty thirty forty fifty sixty seventy eighty ninety".split()
_ORDINAL = re.compile(r"^(\d+)(st|nd|rd|th)$")


def number_words(digits: str) -> list[str]:
    """English words for an integer written in digits: '1984' -> nineteen eighty four
    (years as people say them), '250' -> two hundred fifty, '007' -> zero zero seven."""
    if not digits.isdigit():
        raise ValueError(digits)
    if len(digits) > 1 and digits[0] == "0" or len(digits) > 12:
        return [_ONES[int(d)] for d in digits]
    n = int(digits)
    if len(digits) == 4 and 1100 <= n <= 2099 and n % 100 and not 2000 <= n <= 2009:
        return _below_100(n // 100) + _below_100(n % 100)   # a year
    return _cardinal(n)


_ORDINALS = {"one": "first", "two": "second", "three": "third", "five": "fifth",
             "eight": "eighth", "nine": "ninth", "twelve": "twelfth"}


def ordinal_words(digits: str) -> list[str]:
    """'3' -> third, '21' -> twenty first, '40' -> fortieth."""
    words = _cardinal(int(digits))
    last = words[-1]
    last = _ORDINALS.get(last) or (last[:-1] + "ieth" if last.endswith("y") else last + "th")
    return words[:-1] + [last]


def _below_100(n: int) -> list[str]:
    if n < 20:
        return [_ONES[n]]
    return [_TENS[n // 10]] + ([_ONES[n % 10]] if n % 10 else [])


def _cardinal(n: int) -> list[str]:
    if n < 100:
        return _below_100(n)
    for size, name in ((10 ** 9, "billion"), (10 ** 6, "million"), (1000, "thousand"),
                       (100, "hundred")):
        if n >= size:
            rest = _cardinal(n % size) if n % size else []
            return _cardinal(n // size) + [name] + rest
    return []


# Spelling rules: longest match first, a few contexts. Rough, but a forced aligner only needs
# a plausible length and a few anchoring consonants to place a name between known words.
_RULES = [
    ("tion", "SH AH N"), ("sion", "ZH AH N"), ("ough", "AO"), ("eigh", "EY"), ("igh", "AY"),
    ("tch", "CH"), ("sch", "S K"), ("ch", "CH"), ("sh", "SH"), ("th", "TH"), ("ph", "F"),
    ("gh", ""), ("ng", "NG"), ("ck", "K"), ("qu", "K W"), ("wh", "W"), ("kn", "N"),
    ("wr", "R"), ("ee", "IY"), ("ea", "IY"), ("oo", "UW"), ("ou", "AW"), ("ow", "OW"),
    ("oi", "OY"), ("oy", "OY"), ("ai", "EY"), ("ay", "EY"), ("au", "AO"), ("aw", "AO"),
    ("ie", "IY"), ("ei", "EY"), ("ey", "EY"), ("ue", "UW"), ("ew", "UW"), ("oa", "OW"),
    ("er", "ER"), ("ir", "ER"), ("ur", "ER"), ("ar", "AA R"), ("or", "AO R"),
    ("a", "AE"), ("b", "B"), ("d", "D"), ("e", "EH"), ("f", "F"), ("h", "HH"), ("i", "IH"),
    ("j", "JH"), ("k", "K"), ("l", "L"), ("m", "M"), ("n", "N"), ("o", "AA"), ("p", "P"),
    ("q", "K"), ("r", "R"), ("s", "S"), ("t", "T"), ("u", "AH"), ("v", "V"), ("w", "W"),
    ("x", "K S"), ("z", "Z"),
]
_LETTER_NAMES = {
    "a": "EY", "b": "B IY", "c": "S IY", "d": "D IY", "e": "IY", "f": "EH F", "g": "JH IY",
    "h": "EY CH", "i": "AY", "j": "JH EY", "k": "K EY", "l": "EH L", "m": "EH M", "n": "EH N",
    "o": "OW", "p": "P IY", "q": "K Y UW", "r": "AA R", "s": "EH S", "t": "T IY", "u": "Y UW",
    "v": "V IY", "w": "D AH B AH L Y UW", "x": "EH K S", "y": "W AY", "z": "Z IY",
}


def _fold(word: str) -> str:
    decomposed = unicodedata.normalize("NFKD", word.lower())
    return "".join(ch for ch in decomposed if not unicodedata.combining(ch))


def spelled_phones(word: str) -> list[str]:
    """CMU phones for a word by spelling rules (no vowel at all: spelled letter by letter)."""
    w = re.sub(r"[^a-z]", "", _fold(word))
    if not w:
        return []
    if not re.search(r"[aeiouy]", w):
        return " ".join(_LETTER_NAMES[ch] for ch in w).split()
    if len(w) > 3 and w.endswith("e") and w[-2] not in "aeiouy":
        w = w[:-1]                                   # silent final e
    w = re.sub(r"([b-df-hj-np-tv-z])\1", r"\1", w)   # double consonants
    phones: list[str] = []
    i = 0
    while i < len(w):
        ch = w[i]
        nxt = w[i + 1] if i + 1 < len(w) else ""
        if ch == "c":
            phones.append("S" if nxt in ("e", "i", "y") else "K")
            i += 1
            continue
        if ch == "g":
            phones.append("JH" if nxt in ("e", "i", "y") and i else "G")
            i += 1
            continue
        if ch == "y":
            phones.append("Y" if i == 0 else ("AY" if i == len(w) - 1 and len(w) <= 3
                                              else "IY"))
            i += 1
            continue
        for letters, ph in _RULES:
            if w.startswith(letters, i):
                phones.extend(ph.split())
                i += len(letters)
                break
        else:
            i += 1
    return phones


def pronunciation(decoder, word: str) -> str | None:
    """Phones for a token: the dictionary's, numbers spelled out, else spelling rules."""
    if (known := decoder.lookup_word(word)) is not None:
        return known
    folded = _fold(word)
    if folded != word and (known := decoder.lookup_word(folded)) is not None:
        return known
    parts = []
    for piece in re.findall(r"\d+(?:st|nd|rd|th)?|[^\d]+", folded):
        if (m := _ORDINAL.match(piece)) or piece.isdigit():
            spoken = ordinal_words(m.group(1)) if m else number_words(piece)
            sub = [decoder.lookup_word(w) for w in spoken]
            parts.extend(p for p in sub if p)
        else:
            known = decoder.lookup_word(piece.strip("'"))
            parts.append(known if known else " ".join(spelled_phones(piece)))
    phones = " ".join(p for p in parts if p).split()
    return " ".join(phones) if phones else None


# --------------------------------------------------------------------------------------------
# Forced alignment


class AlignFailed(Exception):
    """pocketsphinx could not match the words to the audio; the reason is the message."""


def force_align(words: list[str], wav16k, *, decoder=None, cancelled=None,
                limit_s: float | None = None) -> list[TimedWord]:
    """Each word's (start, end) in the audio; AlignFailed when the words do not match it."""
    if not words:
        raise AlignFailed("there are no words to align")
    duration = len(wav16k) / SAMPLE_RATE
    decoder = decoder or _decoder(lm=None)
    names = []
    for i, word in enumerate(words):
        phones = pronunciation(decoder, word)
        if phones is None:
            raise AlignFailed(f"no pronunciation for '{word}'")
        if decoder.lookup_word(word) == phones:
            names.append(word)
        else:   # added under a plain name: the dictionary takes ASCII words
            name = f"s2agword{i}"
            decoder.add_word(name, phones, True)
            names.append(name)
    limit = limit_s if limit_s is not None else LIMIT_BASE_S + ALIGN_LIMIT_PER_S * duration
    t0 = time.thread_time()
    # The default search first; where it loses the path (a pronunciation off, speech up to
    # the last sample), wider beams with a little silence around the speech.
    for attempt, pad in enumerate((0.0, ALIGN_PAD_S)):
        if attempt:
            decoder = _decoder(lm=None, **WIDE_BEAMS)
            for name, word in zip(names, words):
                if name != word:
                    decoder.add_word(name, pronunciation(decoder, word), True)
        decoder.set_align_text(" ".join(names))
        quiet = np.zeros(int(pad * SAMPLE_RATE), np.float32)
        left = limit - (time.thread_time() - t0)
        if not _decode(decoder, np.concatenate([quiet, wav16k, quiet]), left,
                       cancelled=cancelled):
            raise AlignFailed(f"pocketsphinx took longer than {limit:.0f} s of processor time")
        segs = _segments(decoder)
        if len(segs) == len(words):
            return [TimedWord(w, round(max(a - pad, 0.0), 3),
                              round(min(max(b - pad, 0.0), duration), 3))
                    for w, (_, a, b) in zip(words, segs)]
    raise AlignFailed("pocketsphinx could not match the words to the audio")


def _line_timings(line_timings) -> list[tuple[float, float, str]]:
    out = []
    for entry in line_timings:
        try:
            start, end, line = entry
        except (TypeError, ValueError):
            raise S2AGInputError(
                f"each line timing must be (start_s, end_s, text), got {entry!r}") from None
        out.append((float(start), float(end), str(line)))
    return out


def _align_lines(lines, wav16k, report: Alignment, cancelled=None) -> list[TimedWord]:
    """Each cue's words inside its own span of audio (a little wider: cues start late)."""
    duration = len(wav16k) / SAMPLE_RATE
    decoder = _decoder(lm=None)
    placed: list[TimedWord] = []
    for k, (start, end, line) in enumerate(lines):
        words = tokenize(line)
        if not words:
            continue
        lo = max(0.0, start - CUE_PAD_S, lines[k - 1][1] if k else 0.0)
        hi = min(duration, end + CUE_PAD_S,
                 lines[k + 1][0] if k + 1 < len(lines) else duration)
        hi = max(hi, min(duration, end))
        a, b = int(lo * SAMPLE_RATE), int(hi * SAMPLE_RATE)
        try:
            if b - a < 0.1 * SAMPLE_RATE:
                raise AlignFailed("the cue is too short")
            got = force_align(words, wav16k[a:b], decoder=decoder, cancelled=cancelled)
            placed.extend(TimedWord(w.word, round(w.start + lo, 3), round(w.end + lo, 3))
                          for w in got)
        except AlignFailed:
            report.lines_fallback += 1
            placed.extend(align.align_words(None, wav16k, line_timings=[(start, end, line)]))
    if report.lines_fallback:
        report.notes.append(f"{report.lines_fallback} of {len(lines)} subtitle lines could "
                            "not be matched to the audio by pocketsphinx; the energy aligner "
                            "placed them inside their cues")
    return placed


def align_transcript(text, wav16k, line_timings=None, *, cancelled=None,
                     use_sphinx: bool = True) -> tuple[list[TimedWord], Alignment]:
    """Untimed text or subtitle lines -> (timed words, how). pocketsphinx where it loads
    and matches, the energy aligner otherwise (the Alignment's notes say why)."""
    reason = None if use_sphinx else "pocketsphinx was not asked for"
    if reason is None:
        reason = load_error()
    if line_timings is not None:
        lines = _line_timings(line_timings)
        if text is not None and align.as_tokens(text) != [w for _, _, s in lines for w in
                                                     tokenize(s)]:
            raise S2AGInputError("the transcript and the subtitle lines hold different "
                                 "words; pass only the lines (transcript None)")
        if reason is None:
            report = Alignment(ENGINE)
            placed = _align_lines(lines, wav16k, report, cancelled)
            if not placed:
                raise S2AGInputError("the subtitle lines hold no words; nothing to align")
            if report.lines_fallback == len([x for x in lines if tokenize(x[2])]):
                report.method = FALLBACK
            return placed, report
        return (align.align_words(None, wav16k, line_timings=lines),
                Alignment(FALLBACK, [f"{reason}: the energy aligner placed the words"]))
    words = align.as_tokens(text)
    if not words:
        raise S2AGInputError("the transcript has no words to align; write the spoken text in it")
    if reason is None:
        try:
            return force_align(words, wav16k, cancelled=cancelled), Alignment(ENGINE)
        except AlignFailed as exc:
            reason = str(exc)
    return (align.align_words(words, wav16k),
            Alignment(FALLBACK, [f"{reason}: the energy aligner placed the words"]))


# --------------------------------------------------------------------------------------------
# Recognition


def recognise(wav16k, progress=None, cancelled=None) -> list[TimedWord]:
    """The words pocketsphinx hears in the speech, timed. S2AGInputError when it cannot load,
    runs out of time, or hears nothing (music, noise, another language)."""
    if (reason := load_error()) is not None:
        raise S2AGInputError(f"the speech has no transcript and {reason}, so it cannot be "
                             "recognised: give its text (the full builds bundle "
                             "pocketsphinx)")
    duration = len(wav16k) / SAMPLE_RATE
    decoder = _decoder()
    limit = LIMIT_BASE_S + RECOGNISE_LIMIT_PER_S * duration
    if not _decode(decoder, wav16k, limit, progress, cancelled):
        raise S2AGInputError(f"recognising the speech took longer than {limit:.0f} s of "
                             "processor time; give its transcript instead")
    words = []
    if align.speech_segments(wav16k):   # steady noise or silence: whatever it "heard" is not
        for word, start, end in _segments(decoder, min_prob=MIN_WORD_PROB):
            words.extend(TimedWord(w, round(start, 3), round(min(end, duration), 3))
                         for w in tokenize(word)[:1])
    if not words:
        raise S2AGInputError("no words were recognised in the speech (music, noise or a "
                             "language other than English?); nothing is keyed: give its "
                             "transcript")
    return words


def words_json(words, source: str = "pocketsphinx recognition") -> dict:
    """The word-timing JSON `subtitles` reads back (Whisper-style `words`)."""
    return {"source": source,
            "words": [{"word": w.word, "start": w.start, "end": w.end} for w in words]}


def word_lines(words, max_gap_s: float = 0.5, max_words: int = 8) -> list[tuple]:
    """Recognised words grouped into subtitle-like lines (start_s, end_s, text): a new line
    after a pause or every `max_words` words, for text strips an animator can correct."""
    lines: list[list] = []
    for w in words:
        if lines and w.start - lines[-1][-1].end <= max_gap_s and len(lines[-1]) < max_words:
            lines[-1].append(w)
        else:
            lines.append([w])
    return [(line[0].start, line[-1].end, " ".join(w.word for w in line)) for line in lines]


def words_in_order(found, truth) -> float:
    """The share of the true words found in order (their longest common subsequence): how
    much of a transcript recognition recovered."""
    found, truth = [w.lower() for w in found], [w.lower() for w in truth]
    row = [0] * (len(truth) + 1)
    for x in found:
        prev = 0
        for j, y in enumerate(truth, start=1):
            prev, row[j] = row[j], prev + 1 if x == y else max(row[j], row[j - 1])
    return row[-1] / max(len(truth), 1)
