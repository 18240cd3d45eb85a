# SPDX-License-Identifier: GPL-3.0-or-later
"""Transcripts, tokens, the vocabulary and per-frame word ids (against the reference fixture)."""

import json
import math

import numpy as np
import pytest

from model_runtime.errors import S2AGInputError
from model_runtime.text import (
    TimedWord,
    Vocab,
    read_transcript,
    tokenize,
    words_in_window,
    words_to_frames,
)

# ------------------------------------------------------------------------------------------
# read_transcript


def test_read_transcript_plain_and_bom(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_bytes("Hello, café!\n".encode())
    assert read_transcript(plain) == "Hello, café!\n"
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbfHello")
    assert read_transcript(bom) == "Hello"


@pytest.mark.parametrize("prefix, offset", [(b"", 9), (b"\xef\xbb\xbf", 12)])
def test_read_transcript_rejects_non_utf8_with_offset(tmp_path, prefix, offset):
    path = tmp_path / "latin1.txt"
    path.write_bytes(prefix + "hello café".encode("latin-1"))  # é is 0xe9 at offset 9
    with pytest.raises(S2AGInputError) as info:
        read_transcript(path)
    message = str(info.value)
    assert "latin1.txt" in message and "UTF-8" in message
    assert f"offset {offset}" in message and "0xe9" in message
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("content", [b"", b"   \n\t\r\n", b"\xef\xbb\xbf \n"])
def test_read_transcript_rejects_empty(tmp_path, content):
    path = tmp_path / "empty.txt"
    path.write_bytes(content)
    with pytest.raises(S2AGInputError, match="the transcript is empty: .*empty.txt"):
        read_transcript(path)


def test_read_transcript_missing_file(tmp_path):
    with pytest.raises(S2AGInputError, match="nothere.txt"):
        read_transcript(tmp_path / "nothere.txt")


# ------------------------------------------------------------------------------------------
# tokenize


@pytest.mark.parametrize("text, tokens", [
    ("Hello, World!", ["hello", "world"]),
    ("I don't know.", ["i", "don't", "know"]),
    ("It\u2019s 'quoted' text", ["it's", "quoted", "text"]),  # curly apostrophe, edge quotes
    ("rock 'n' roll", ["rock", "n", "roll"]),
    ("forty-two line Bible", ["forty", "two", "line", "bible"]),
    ("about 1455, 3.5 or 1,000 times", ["about", "1455", "3.5", "or", "1,000", "times"]),
    ("Café NAÏVE Straße", ["café", "naïve", "straße"]),
    ("cafe\u0301", ["caf\u00e9"]),  # decomposed accent composes to one letter
    ("हिन्दी भाषा", ["हिन्दी", "भाषा"]),  # combining vowel signs stay inside the word
    ("end.", ["end"]),
    ("...?! -- ;", []),
    ("", []),
    ("line one\nline\ttwo", ["line", "one", "line", "two"]),
    ("imme\u00addiate", ["immediate"]),  # a soft hyphen (word processors, web pages)
    ("imme\u200bdiate zero\u2060width\ufeff", ["immediate", "zerowidth"]),  # invisible
])
def test_tokenize(text, tokens):
    assert tokenize(text) == tokens


# ------------------------------------------------------------------------------------------
# Vocab


def test_vocab_specials_and_unknown():
    vocab = Vocab.from_words(["hello", "this", "hello", "is"])
    assert (Vocab.PAD, Vocab.SOS, Vocab.EOS, Vocab.UNK) == (0, 1, 2, 3)
    assert vocab.to_list() == ["<PAD>", "<SOS>", "<EOS>", "<UNK>", "hello", "this", "is"]
    assert len(vocab) == 7
    assert [vocab.index(w) for w in ["hello", "this", "is"]] == [4, 5, 6]
    assert vocab.index("unseen") == Vocab.UNK
    assert vocab.index("<PAD>") == Vocab.UNK  # as the reference: specials are not words
    assert "hello" in vocab and "unseen" not in vocab
    assert vocab.word(4) == "hello"


def test_vocab_json_round_trip():
    vocab = Vocab.from_words(tokenize("Hello this is a café, don't you think? 1455"))
    stored = json.dumps(vocab.to_list())
    again = Vocab.from_list(json.loads(stored))
    assert again == vocab
    assert again.index("café") == vocab.index("café") == 8


@pytest.mark.parametrize("stored", [
    ["hello"],
    ["<PAD>", "<SOS>", "<EOS>"],
    ["<PAD>", "<SOS>", "<EOS>", "<UNK>", "a", "a"],
    ["<PAD>", "<SOS>", "<EOS>", "<UNK>", "<PAD>"],
    ["<PAD>", "<SOS>", "<EOS>", "<UNK>", ""],
])
def test_vocab_from_list_rejects_bad_lists(stored):
    with pytest.raises(S2AGInputError):
        Vocab.from_list(stored)


# ------------------------------------------------------------------------------------------
# words_to_frames against the reference's render_clip run

# The fixture's 12 words, ids 4..15 in order of first use. Only hello, this, with and end are
# named in the reference README; the others stand in for the ids. Times are absolute (the
# clip starts at 10 s) and chosen inside the frames the fixture shows; the reference rebases
# them by subtracting the clip start, which turns 13.6 into 3.5999999999999996.
CLIP_START_S = 10.0
FIXTURE_WORDS = [
    ("hello", 10.10, 10.35), ("this", 10.43, 10.60), ("w6", 10.63, 10.69),
    ("w7", 10.70, 10.80), ("w8", 10.83, 11.50), ("w9", 11.90, 12.05),
    ("w10", 12.10, 12.40), ("w11", 12.55, 12.90), ("with", 13.60, 13.75),
    ("w13", 13.82, 14.10), ("w14", 14.36, 14.90), ("end", 15.05, 15.25),
]


@pytest.fixture(scope="module")
def long_reference(reference_dir):
    meta = json.loads((reference_dir / "long_synthesis_reference.json").read_text())
    arrays = np.load(reference_dir / "long_synthesis_reference.npz")
    return meta["example"], arrays["window_text"]


def _rebased_fixture_words():
    return [TimedWord(w, s - CLIP_START_S, e - CLIP_START_S) for w, s, e in FIXTURE_WORDS]


def test_words_to_frames_matches_reference_windows(long_reference):
    example, window_text = long_reference
    vocab = Vocab.from_words(w for w, _, _ in FIXTURE_WORDS)
    assert vocab.index("hello") == 4 and vocab.index("with") == 12 and vocab.index("end") == 15
    words = _rebased_fixture_words()
    assert window_text.shape == (len(example["per_window"]), 34)
    for window in example["per_window"]:
        row = words_to_frames(words, window["start_time"], window["end_time"], vocab)
        assert row.dtype == np.int64 and row.shape == (34,)
        np.testing.assert_array_equal(row, window_text[window["window"]])
        nonzero = {str(i): int(v) for i, v in enumerate(row) if v}
        assert nonzero == window["text_nonzero"]


def test_words_to_frames_float_quirk(long_reference):
    """'with' lands on frame 23 of window 1, not 24.

    The 23.99999... comes from the rebase 13.6 - 10.0 = 3.5999999999999996: an onset of
    exactly 3.6 gives 24.0, and so does a rearranged formula on the rebased onset.
    """
    example, _ = long_reference
    window = example["per_window"][1]
    start, end = window["start_time"], window["end_time"]
    onset = 13.6 - CLIP_START_S
    assert math.floor((3.6 - start) / ((end - start) / 34)) == 24
    assert math.floor(onset * 34 / (end - start) - start * 34 / (end - start)) == 24
    vocab = Vocab.from_words(["with"])
    row = words_to_frames([("with", onset, onset + 0.1)], start, end, vocab)
    assert int(np.flatnonzero(row)[0]) == 23


def test_words_to_frames_rules():
    vocab = Vocab.from_words(["a", "b", "c", "d"])
    words = [
        ("a", -0.5, 0.2),  # started before the window: frame 0
        TimedWord("b", 1.0, 1.1),
        {"word": "c", "start": 1.01, "end": 1.2},  # same frame as b: overwrites it
        ("d", 2.0, 2.5),  # starts at the window's end: left out
        ("zzz", 0.5, 0.6),  # unknown: UNK
        ("a", -1.0, 0.0),  # ends at the window's start: left out
    ]
    row = words_to_frames(words, 0.0, 2.0, vocab, n_frames=20)
    expected = np.zeros(20, dtype=np.int64)
    expected[[0, 5, 10]] = [4, Vocab.UNK, 6]
    np.testing.assert_array_equal(row, expected)
    assert [w.word for w in words_in_window(words, 0.0, 2.0)] == ["a", "b", "c", "zzz"]


def test_words_to_frames_empty_and_bad_window():
    vocab = Vocab()
    np.testing.assert_array_equal(words_to_frames([], 0.0, 1.0, vocab), np.zeros(34))
    with pytest.raises(S2AGInputError):
        words_to_frames([], 1.0, 1.0, vocab)
    with pytest.raises(S2AGInputError):
        words_to_frames([("a", 0.1)], 0.0, 1.0, vocab)
