# SPDX-License-Identifier: GPL-3.0-or-later
"""Text input for S2AG: transcripts, tokens, the word vocabulary and the per-frame word ids.

The text encoder sees one word id per pose frame: the id of a word sits at the frame of the
word's onset and PAD (0) fills the rest. `words_to_frames` builds that row for one window with
exactly the reference's arithmetic (GTC `synthesize.py` / S2AG `Processor.render_clip`).
"""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import S2AGInputError

UTF8_BOM = b"\xef\xbb\xbf"

# Apostrophe look-alikes that people (and word processors) type inside "don't".
_APOSTROPHES = {"'", "\u2019", "\u2018", "\u02bc", "\u2032", "`"}
# Invisible marks that web pages and word processors leave inside words ("imme\u00addiate"):
# the soft hyphen, the zero-width space, the word joiner and a stray BOM. Removed, not spaces.
_INVISIBLE = dict.fromkeys(map(ord, "\u00ad\u200b\u2060\ufeff"))


@dataclass(frozen=True)
class TimedWord:
    """One word with its onset and offset in seconds."""

    word: str
    start: float
    end: float


def as_timed_word(item) -> TimedWord:
    """Accept a TimedWord, a (word, start, end) tuple/list or a {"word", "start", "end"} dict."""
    if isinstance(item, TimedWord):
        return item
    if isinstance(item, Mapping):
        return TimedWord(str(item["word"]), float(item["start"]), float(item["end"]))
    try:
        word, start, end = item
    except (TypeError, ValueError):
        raise S2AGInputError(
            f"a timed word must be (word, start_s, end_s), got {item!r}"
        ) from None
    return TimedWord(str(word), float(start), float(end))


# --------------------------------------------------------------------------------------------
# Transcript files


def read_transcript(path) -> str:
    """Read a UTF-8 .txt transcript (BOM allowed) and return its text."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise S2AGInputError(f"cannot read the transcript {path}: {exc.strerror or exc}") from exc
    offset = 0
    if raw.startswith(UTF8_BOM):
        raw, offset = raw[len(UTF8_BOM):], len(UTF8_BOM)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise S2AGInputError(
            f"the transcript {path} is not valid UTF-8 (bad byte 0x{raw[exc.start]:02x} at byte "
            f"offset {exc.start + offset}); re-save it as UTF-8 in your text editor"
        ) from None
    if not text.strip():
        raise S2AGInputError(f"the transcript is empty: {path}; put the spoken words in it")
    return text


# --------------------------------------------------------------------------------------------
# Tokens


def _is_word_char(ch: str) -> bool:
    # Letters, digits and combining marks (so "cafe\u0301" and Devanagari stay whole words).
    return unicodedata.category(ch)[0] in "LNM"


def _keep_char(text: str, i: int) -> bool:
    """Whether text[i] belongs to a token (apostrophes and decimal points only inside one)."""
    ch = text[i]
    if _is_word_char(ch):
        return True
    inside = 0 < i < len(text) - 1
    if ch in _APOSTROPHES:
        return inside and _is_word_char(text[i - 1]) and _is_word_char(text[i + 1])
    if ch in ".,":  # "3.5", "1,000": one spoken number, one token
        return inside and text[i - 1].isdigit() and text[i + 1].isdigit()
    return False


def tokenize(text: str) -> list[str]:
    """Lower-case words: punctuation dropped, inner apostrophes kept, numbers kept.

    Like GTC's `normalize_string` it lower-cases and breaks words at punctuation and hyphens.
    Unlike it, "don't" keeps its apostrophe (GTC writes "dont"), and digits and non-ASCII
    letters ("café") survive instead of turning into spaces.
    """
    text = unicodedata.normalize("NFC", text.translate(_INVISIBLE)).lower()
    chars = []
    for i, ch in enumerate(text):
        if not _keep_char(text, i):
            chars.append(" ")
        elif ch in _APOSTROPHES:
            chars.append("'")
        else:
            chars.append(ch)
    return "".join(chars).split()


# --------------------------------------------------------------------------------------------
# Vocabulary


class Vocab:
    """Word <-> index table with the reference's four special tokens first.

    Stored as its index->word list (`to_list`), which is plain JSON. As in the reference
    (`Vocab.get_word_index`), the special tokens are not looked up as words: `index("<PAD>")`
    is UNK, so a transcript can never inject a PAD or SOS id.
    """

    PAD = 0
    SOS = 1
    EOS = 2
    UNK = 3
    SPECIAL_TOKENS = ("<PAD>", "<SOS>", "<EOS>", "<UNK>")

    def __init__(self, words: Iterable[str] = ()):
        self._words: list[str] = list(self.SPECIAL_TOKENS)
        self._index: dict[str, int] = {}
        for word in words:
            self.add(word)

    def add(self, word: str) -> int:
        """Index a word (once) and return its id."""
        if not isinstance(word, str) or not word or word in self.SPECIAL_TOKENS:
            raise S2AGInputError(
                f"vocabulary words must be non-empty strings other than the special tokens, "
                f"got {word!r}"
            )
        if word not in self._index:
            self._index[word] = len(self._words)
            self._words.append(word)
        return self._index[word]

    @classmethod
    def from_words(cls, words: Iterable[str]) -> Vocab:
        """Words get ids 4, 5, ... in order of first appearance; repeats are ignored."""
        return cls(words)

    @classmethod
    def from_list(cls, index_to_word: Sequence[str]) -> Vocab:
        """Rebuild from `to_list()` output, checking that it is one."""
        items = list(index_to_word)
        if tuple(items[:4]) != cls.SPECIAL_TOKENS:
            raise S2AGInputError(
                f"a stored vocabulary must start with {list(cls.SPECIAL_TOKENS)}, "
                f"got {items[:4]!r}"
            )
        words = items[4:]
        for w in words:
            if not isinstance(w, str) or not w or w in cls.SPECIAL_TOKENS:
                cls().add(w)   # raises add's message about this word
        vocab = cls()
        # one dict build, not 20,000 add() calls: the add-on rebuilds it on every run
        vocab._words, vocab._index = items, {w: i for i, w in enumerate(words, 4)}
        if len(vocab._index) != len(words):
            raise S2AGInputError("the stored vocabulary lists a word twice")
        return vocab

    def to_list(self) -> list[str]:
        """The index->word list, special tokens included: `to_list()[i]` is word i."""
        return list(self._words)

    def index(self, word: str) -> int:
        return self._index.get(word, self.UNK)

    def word(self, index: int) -> str:
        return self._words[index]

    def __contains__(self, word) -> bool:
        return word in self._index

    def __len__(self) -> int:
        return len(self._words)

    def __eq__(self, other) -> bool:
        return isinstance(other, Vocab) and self._words == other._words

    def __repr__(self) -> str:
        return f"Vocab({len(self)} entries)"


# --------------------------------------------------------------------------------------------
# Per-frame word ids


def words_in_window(words, start_s: float, end_s: float) -> list[TimedWord]:
    """Words overlapping [start_s, end_s): word_start < end_s and word_end > start_s."""
    timed = (as_timed_word(w) for w in words)
    return [w for w in timed if w.start < end_s and w.end > start_s]


def words_to_frames(words, start_s: float, end_s: float, vocab: Vocab,
                    n_frames: int = 34) -> np.ndarray:
    """The text input of one window: (n_frames,) int64 word ids at onset frames, PAD elsewhere.

    `start_s`/`end_s` are the window's span in the words' time base. The frame arithmetic
    is the reference's, in float64 and in the same order: (3.6 - 2.0) / (2.2667 / 34) is
    23.9999..., so that word lands on frame 23, not 24. A shortened last window spreads its
    words over all n_frames frames, as the reference does.
    """
    if n_frames < 1:
        raise S2AGInputError(f"n_frames must be at least 1, got {n_frames}")
    start_s, end_s = float(start_s), float(end_s)
    if not end_s > start_s:
        raise S2AGInputError(f"the window must end after it starts, got [{start_s}, {end_s})")
    frame_duration = (end_s - start_s) / n_frames
    row = np.full(n_frames, Vocab.PAD, dtype=np.int64)
    for word in words_in_window(words, start_s, end_s):  # later words overwrite earlier
        frame = max(0, math.floor((word.start - start_s) / frame_duration))
        # Rounding can put a word starting a hair before end_s on frame n_frames.
        row[min(frame, n_frames - 1)] = vocab.index(word.word)
    return row
