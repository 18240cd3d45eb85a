# SPDX-License-Identifier: GPL-3.0-or-later
"""pocketsphinx forced alignment and recognition (model_runtime.sphinx_align), bpy-free:
the demo speech aligned, a short clip recognised, words the dictionary lacks, subtitle cues,
bad input (noise, a transcript of other words, the time limit) and pocketsphinx missing."""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from model_runtime import audio, sphinx_align
from model_runtime.generate import aligned_words
from model_runtime.text import TimedWord

pytest.importorskip("pocketsphinx")

REPO = Path(__file__).resolve().parents[1]
SPEECH = REPO / "model_runtime" / "assets" / "speech" / "austen_0870.wav"


@pytest.fixture(scope="module")
def demo():
    wav = audio.load_speech(SPEECH)[0]
    ref = json.loads(SPEECH.with_suffix(".words.json").read_text())["words"]
    return wav, SPEECH.with_suffix(".txt").read_text(), ref


def _onsets(words):
    return np.array([w.start if isinstance(w, TimedWord) else w["start"] for w in words])


in_order = sphinx_align.words_in_order


def test_the_demo_speech_is_force_aligned_within_its_reference(demo):
    wav, text, ref = demo
    words, how = aligned_words(text, wav)
    assert how.method == "pocketsphinx" and how.notes == []
    assert how.describe() == "words aligned by pocketsphinx"
    assert [w.word for w in words] == [r["word"] for r in ref]
    err = np.abs(_onsets(words) - _onsets(ref))
    assert np.median(err) <= 0.02 and err.max() <= 0.11, err


def test_subtitle_lines_are_aligned_inside_their_cues(demo):
    wav, _, ref = demo
    lines = [(0.0, 3.43, "and mister john dashwood had then leisure to consider"),
             (3.43, 7.1, "how much there might be prudently in his power to do for them")]
    words, how = sphinx_align.align_transcript(None, wav, lines)
    assert how.method == "pocketsphinx" and how.lines_fallback == 0
    err = np.abs(_onsets(words) - _onsets(ref))
    assert np.median(err) <= 0.03 and err.max() <= 0.11, err
    assert all(w.start >= 3.43 - sphinx_align.CUE_PAD_S for w in words[9:])


@pytest.mark.slow
def test_a_short_clip_is_recognised(data_dir):
    clip = data_dir / "speech" / "librivox" / "sense_and_sensibility_01_austen_64kb-0880.wav"
    truth = clip.with_suffix(".txt").read_text().split()
    seen = []
    words = sphinx_align.recognise(audio.load_speech(clip)[0],
                                   progress=lambda d, t: seen.append(d / t))
    assert in_order([w.word for w in words], truth) >= 0.6, words
    assert seen and seen[-1] == 1.0 and seen == sorted(seen)
    assert all(b.start >= a.start for a, b in zip(words, words[1:]))


def _first_synthesis_in_a_process(text, tmp_path):
    """espeak-ng speech as a fresh library renders it: libespeak-ng keeps state between
    utterances, so in a process that spoke before the same text comes out a few samples
    different, and on this sentence that is enough for the forced alignment to lose its
    path and fall back to the energy aligner (a known fragility, in the README)."""
    out = tmp_path / "speech.npz"
    code = ("import sys, numpy as np; from model_runtime.training.corpus import tts; "
            "u = tts.synthesize(sys.argv[1], tts.Voice('en-us', 'm3')); "
            "np.savez(sys.argv[2], wav=u.wav16k, words=[w.word for w in u.words], "
            "start=[w.start for w in u.words], end=[w.end for w in u.words])")
    proc = subprocess.run([sys.executable, "-c", code, text, str(out)], cwd=REPO,
                          capture_output=True, text=True)
    if proc.returncode != 0 and "espeak" in proc.stderr.lower():   # no espeak-ng here
        pytest.skip(f"espeak-ng: {proc.stderr[-300:]}")
    assert proc.returncode == 0, proc.stderr
    d = np.load(out)
    return d["wav"], [TimedWord(str(w), float(a), float(b))
                      for w, a, b in zip(d["words"], d["start"], d["end"])]


def test_words_the_dictionary_lacks_still_get_times(tmp_path):
    pytest.importorskip("model_runtime.training.corpus.tts")
    text = "Zorblax Quenby paid 42 dollars for the 3rd Vexalith in Ptarmigan Street"
    wav, truth = _first_synthesis_in_a_process(text, tmp_path)
    words, how = aligned_words(text, wav)
    assert how.method == "pocketsphinx", how.notes
    assert [w.word for w in words] == [w.word for w in truth]
    err = np.abs(_onsets(words) - _onsets(truth))
    assert np.median(err) <= 0.05 and np.mean(err <= 0.1) >= 0.8, err


def test_unknown_word_pronunciations():
    assert sphinx_align.number_words("1984") == ["nineteen", "eighty", "four"]
    assert sphinx_align.number_words("250") == ["two", "hundred", "fifty"]
    assert sphinx_align.number_words("2005") == ["two", "thousand", "five"]
    assert sphinx_align.number_words("007") == ["zero", "zero", "seven"]
    assert sphinx_align.ordinal_words("3") == ["third"]
    assert sphinx_align.ordinal_words("40") == ["fortieth"]
    assert sphinx_align.spelled_phones("zorblax") == ["Z", "AO", "R", "B", "L", "AE", "K", "S"]
    assert sphinx_align.spelled_phones("xkcd")[:3] == ["EH", "K", "S"]   # spelled out


def test_a_transcript_of_other_words_falls_back_with_the_reason(demo):
    wav, _, _ = demo
    words, how = aligned_words("seven silver swans swam silently seaward " * 6, wav)
    assert how.method == "energy" and len(words) == 36
    assert "could not match the words to the audio" in how.notes[0]
    assert "energy aligner" in how.describe()


def test_the_time_limit_stops_a_decode(demo):
    wav, text, _ = demo
    with pytest.raises(sphinx_align.AlignFailed, match="took longer than"):
        sphinx_align.force_align(text.split(), wav, limit_s=0.0)


@pytest.mark.slow
def test_the_time_limit_counts_decoding_not_waiting(demo):
    """A busy machine makes a decode wait for the processor; only the decoding counts."""
    wav, text, _ = demo

    def waits():   # asked before each 1 s block: 8 blocks wait 1.6 s in all
        time.sleep(0.2)
        return False
    words = sphinx_align.force_align(text.split(), wav, cancelled=waits, limit_s=1.0)
    assert [w.word for w in words] == text.split()


@pytest.mark.slow
def test_noise_music_and_silence_recognise_nothing():
    rng = np.random.default_rng(0)
    t = np.arange(5 * 16000) / 16000
    for sound in (rng.normal(0, 0.1, t.size), 0.3 * np.sin(2 * np.pi * 440 * t),
                  np.zeros(t.size)):
        with pytest.raises(sphinx_align.S2AGInputError, match="no words were recognised"):
            sphinx_align.recognise(sound.astype(np.float32))


def test_cancel_stops_recognition(demo):
    wav, _, _ = demo
    with pytest.raises(sphinx_align.Cancelled):
        sphinx_align.recognise(wav, cancelled=lambda: True)


def test_recognised_words_become_lines_and_json():
    words = [TimedWord("a", 0.0, 0.2), TimedWord("b", 0.3, 0.5), TimedWord("c", 1.5, 1.7)]
    assert sphinx_align.word_lines(words) == [(0.0, 0.5, "a b"), (1.5, 1.7, "c")]
    assert sphinx_align.words_json(words)["words"][2] == {"word": "c", "start": 1.5, "end": 1.7}


def test_without_pocketsphinx_the_energy_aligner_is_used_and_says_so():
    code = ("import sys; sys.modules['pocketsphinx'] = None\n"
            "from model_runtime import audio, sphinx_align\n"
            f"wav = audio.load_speech({str(SPEECH)!r})[0]\n"
            "words, how = sphinx_align.align_transcript('and mister john dashwood', wav)\n"
            "print(how.method, '|', how.notes[0], '|', how.describe())\n"
            "try:\n    sphinx_align.recognise(wav)\n"
            "except sphinx_align.S2AGInputError as exc:\n    print(exc)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    first, second = proc.stdout.splitlines()
    assert first.startswith("energy | pocketsphinx cannot be loaded"), first
    assert "energy aligner" in first
    assert "cannot be recognised: give its text" in second
