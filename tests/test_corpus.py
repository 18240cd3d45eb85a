# SPDX-License-Identifier: GPL-3.0-or-later
"""The corpus builder: BVH reader vs the reference FK, TTS timings, composition, bad inputs."""

import json
import shutil

import numpy as np
import pytest

from model_runtime import mfcc
from model_runtime.audio import speaking_power
from model_runtime.training.corpus import (bandai, build, compose, gesture_space, pauses, prosody,
                                           recording, speech_sources, tts)
from model_runtime.training.corpus.store import Corpus
from model_runtime.timing import WINDOW_SAMPLES
from model_runtime.errors import S2AGInputError
from model_runtime.text import TimedWord, tokenize

BVH_DIR = "motion/bvh_samples"


# --------------------------------------------------------------------------- BVH


@pytest.fixture(scope="module")
def expected(data_dir):
    with np.load(data_dir / "motion" / "bvh_samples_expected.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.mark.parametrize("i", [0, 1, 2])
def test_bvh_reader_matches_reference_fk(data_dir, expected, i):
    bvh = bandai.read_bvh(data_dir / BVH_DIR / str(expected[f"file_{i}"]))
    world, _ = bandai.bvh_forward_kinematics(bvh)
    order = [bvh.names.index(n) for n in expected[f"world_all_names_{i}"]]
    np.testing.assert_allclose(world[:, order], expected[f"world_all_cm_{i}"], atol=1e-3)
    ted = bandai.bvh_to_ted10(bvh)
    np.testing.assert_allclose(ted["world10_cm"], expected[f"world10_cm_{i}"], atol=1e-3)
    np.testing.assert_allclose(ted["yaw_rad"], expected[f"yaw_rad_{i}"], atol=1e-5)
    np.testing.assert_allclose(ted["positions"], expected[f"positions_{i}"], atol=1e-5)


def test_bvh_clip_equals_the_converted_dataset(data_dir):
    name = "dataset-2_raise-up-left-hand_normal_001"
    clip = bandai.load_bvh_clip(data_dir / BVH_DIR / f"{name}.bvh")
    with np.load(data_dir / "motion" / "bandai_upper10_15fps.npz") as d:
        k = list(d["clip_name"]).index(name)
        ref = d["positions"][d["clip_start"][k]:d["clip_start"][k + 1]]
    np.testing.assert_allclose(clip.positions, ref, atol=1e-5)
    assert clip.style_label == "extra-bvh/normal"


def _bvh_without(data_dir, tmp_path, joint):
    src = data_dir / BVH_DIR / "dataset-2_wave-right-hand_feminine_001.bvh"
    text = src.read_text().replace(f"JOINT {joint}\n", "JOINT Renamed\n")
    bad = tmp_path / "dataset-2_wave-right-hand_feminine_099.bvh"
    bad.write_text(text)
    return bad


def test_bvh_missing_joint_is_named(data_dir, tmp_path):
    bad = _bvh_without(data_dir, tmp_path, "Hand_R")
    with pytest.raises(S2AGInputError, match="lacks joint.*Hand_R"):
        bandai.load_bvh_clip(bad)


# --------------------------------------------------------------------------- speech


def test_tts_word_timings_come_from_espeak():
    # (with "Isn't it lovely?" after it espeak-ng leaves the question's words without
    # events: the next test)
    text = "Look over there, the whole sky is full of fireworks!"
    u = tts.synthesize(text, tts.Voice("en-gb-scotland", "f2", rate=170))
    assert u.timing == "espeak-events"
    assert [w.word for w in u.words] == tokenize(text)
    starts = [w.start for w in u.words]
    assert starts == sorted(starts) and starts[0] < 0.3
    assert all(w.end > w.start for w in u.words)
    assert u.words[-1].end <= len(u.wav16k) / 16000 + 1e-6
    # a slower rate stretches the same words
    slow = tts.synthesize(text, tts.Voice("en-gb-scotland", "f2", rate=120))
    assert slow.words[-1].start > u.words[-1].start * 1.2


def test_words_espeak_leaves_untimed_at_the_end_are_aligned_instead():
    # with this voice espeak-ng reports no WORD events for the closing words: mapped from the
    # events they would all sit in the last millisecond of the audio
    text = ("Incredible, the rocket is lifting off right now! Can you imagine, a whole week at "
            "the seaside! Stop right there, do not touch that button!")
    u = tts.synthesize(text, tts.Voice("en-029", "m5", rate=217, pitch=70, range=66,
                                       volume=156))
    seconds = len(u.wav16k) / 16000
    assert [w.word for w in u.words] == tokenize(text)
    assert not tts.piled_at_the_end(u.words, seconds)
    assert u.words[-1].end - u.words[-1].start > 0.1   # "button" has a real span
    piled = [TimedWord("that", seconds - 1e-5, seconds), TimedWord("button", seconds, seconds)]
    assert tts.piled_at_the_end(piled, seconds)


def test_transcript_that_cannot_fit_is_rejected(data_dir):
    wav_path = data_dir / "speech" / "ljspeech" / "LJ001-0001.wav"
    clip = speech_sources.load_clip(wav_path)
    with pytest.raises(S2AGInputError, match="syllables/s"):
        speech_sources.check_fits(tokenize("and the word " * 120), clip.wav16k, "x.wav")


# --------------------------------------------------------------------------- composition


def test_anchors_put_peaks_on_strokes_with_speeds_in_bounds():
    peaks = np.array([10, 22, 31, 47, 60, 75])
    strokes = np.array([8, 20, 35, 41, 58, 70, 85, 99])
    chain = compose.anchors(peaks, strokes, 90, 110, 1.2)
    assert chain[0] == (0, 0) and chain[-1] == (89, 109)
    rate = np.ones(90)
    rate[40:50] = compose.PAUSE_RATE
    at = compose.warp(chain, rate)
    assert len(at) == 90 and np.all(np.diff(at) >= 0)
    for (t0, s0), (t1, s1) in zip(chain[:-1], chain[1:]):
        assert compose.MIN_SPEED <= (s1 - s0) / (t1 - t0) <= compose.MAX_SPEED
    hit = [p for p in peaks if np.min(np.abs(at[p] - strokes)) < 1e-9]
    assert len(hit) >= 4
    # inside a silent stretch of a unit the source advances at PAUSE_RATE of the speech's
    # pace (the hands keep gesturing, slower), on time: the step into frame t follows rate[t]
    step = np.diff(at)   # step[t - 1] is the step into frame t
    seg = next((a, b) for a, b in zip(chain[:-1], chain[1:]) if a[0] < 40 <= b[0])
    assert step[39] == pytest.approx(compose.PAUSE_RATE * step[38], rel=1e-6) or seg[0][0] >= 39
    seg = next((a, b) for a, b in zip(chain[:-1], chain[1:]) if a[0] < 50 <= b[0])
    assert step[49] == pytest.approx(step[48] / compose.PAUSE_RATE, rel=1e-6) or seg[0][0] >= 49


def test_gesture_space_keeps_the_captured_size_where_a_speaker_reaches(data_dir):
    clips = bandai.load_npz_clips(data_dir / "motion" / "bandai_upper10_15fps.npz")
    src = next(c for c in clips if c.content == "raise-up-both-hands").positions
    sw = gesture_space.shoulder_width(src)
    centre = gesture_space.style_centre(sw, np.zeros((2, 3)))
    out = gesture_space.into_gesture_space(src, gesture_space.clip_centre(src), centre)
    for s, e, w, _ in gesture_space.ARMS:
        for a, b in ((s, e), (e, w)):
            length = np.linalg.norm(out[:, b] - out[:, a], axis=-1)
            assert np.ptp(length) < 1e-4
    # the captured hands go over the head; moved, they stay under it and in front
    assert (src[:, [6, 9], 1] < src[:, [3], 1]).any()
    assert (out[:, [6, 9], 1] > out[:, [3], 1]).all()
    assert (out[:, [6, 9], 2] - out[:, [4, 7], 2] > gesture_space.BEHIND - 1e-6).all()
    # centred on the TED mean pose: the hands apart about 1.5 shoulder widths, not together
    apart = np.linalg.norm(out[:, 6] - out[:, 9], axis=-1).mean() / sw
    assert 1.2 < apart < 2.2
    # the raise keeps most of its captured height above the clip's centre (only the head
    # top limits it), where the old gesture space kept 0.4 of it
    rise = lambda p: np.percentile(p[:, 9, 1] - p[:, 7, 1], 5)   # noqa: E731 (y is down)
    mean = lambda p: (p[:, 9, 1] - p[:, 7, 1]).mean()             # noqa: E731
    assert mean(out) - rise(out) > 0.6 * min(mean(src) - rise(src),
                                             mean(out) - (out[:, 3, 1] - out[:, 7, 1]).mean())


@pytest.fixture(scope="module")
def unit_pool(data_dir):
    clips = bandai.load_npz_clips(data_dir / "motion" / "bandai_upper10_15fps.npz")[:600]
    return compose.UnitPool.of(clips)


@pytest.fixture(scope="module")
def two_sentences():
    """Two spoken sentences with a long silence (3.5 s of digital silence) between them."""
    voice = tts.Voice("en-us", "m2", rate=190)
    a = tts.synthesize("We did it, the bridge is finally open for everyone!", voice)
    b = tts.synthesize("Tomorrow we will walk across it together.", voice)
    gap = np.zeros(56000, np.float32)
    wav = np.concatenate([a.wav16k, gap, b.wav16k])
    shift = (len(a.wav16k) + len(gap)) / 16000
    words = list(a.words) + [type(w)(w.word, w.start + shift, w.end + shift) for w in b.words]
    return wav, words, len(a.wav16k) / 16000, shift


def test_composition_settles_in_a_long_silence_and_gestures_in_speech(unit_pool, two_sentences):
    wav, words, silence_start, silence_end = two_sentences
    sp = prosody.speech_prosody(wav, words)
    c = compose.compose(sp, 0.6, unit_pool, np.random.default_rng(1))
    speed = prosody.wrist_speed(c.positions)
    t = np.arange(len(speed)) / 15
    last_word = max(w.end for w in words if w.start < silence_start)
    pause = (t > last_word + 1.0) & (t < silence_end - 0.4)
    speaking = (t > 0.5) & (t < last_word)
    assert pause.sum() > 10
    assert speed[pause].mean() < 0.1 * speed[speaking].mean()
    assert speed[pause][4:].max() < 1e-6           # then the hands hold still at rest
    assert 0.1 < c.rest_share < 0.7
    w = c.positions[:, [6, 9]]
    assert (w[..., 1] > c.positions[:, [3], 1]).all()          # never above the head
    sw = gesture_space.shoulder_width(c.positions)
    assert np.linalg.norm(w[:, 0] - w[:, 1], axis=-1).mean() > 1.1 * sw   # hands apart
    # the same draw on the same speech is the same motion; the speech reversed is not
    again = compose.compose(sp, 0.6, unit_pool, np.random.default_rng(1))
    np.testing.assert_array_equal(again.positions, c.positions)
    rev = compose.compose(prosody.speech_prosody(wav[::-1].copy(), words), 0.6, unit_pool,
                          np.random.default_rng(1), style=c.style)
    assert np.abs(rev.positions - c.positions).mean() > 0.01


def test_composition_follows_arousal(unit_pool, two_sentences):
    wav, words, _, _ = two_sentences
    sp = prosody.speech_prosody(wav, words)
    rng = np.random.default_rng(0)
    energy = {a: np.mean([prosody.wrist_speed(compose.compose(sp, a, unit_pool, rng,
                                                              style="d2-hdrA/active")
                                              .positions).mean() for _ in range(8)])
              for a in (0.05, 0.95)}
    assert energy[0.95] > energy[0.05]


def test_pauses_are_lengthened_at_the_speech_own_silences(two_sentences):
    wav, words, silence_start, silence_end = two_sentences
    rng = np.random.default_rng(0)
    for _ in range(10):  # the share is random: some draw lengthens the long pause
        out, moved = pauses.lengthen_pauses(wav, words, rng)
        if len(out) > len(wav):
            break
    extra = (len(out) - len(wav)) / 16000
    assert pauses.EXTRA_S[0] - 1e-3 <= extra
    assert [w.word for w in moved] == [w.word for w in words]
    # words keep their order and lengths; the ones after an added pause move by it
    for a, b in zip(words, moved):
        assert b.end - b.start == pytest.approx(a.end - a.start)
        assert b.start >= a.start
    assert moved[-1].start - words[-1].start == pytest.approx(extra, abs=1e-4)
    # what was added is silence (espeak-ng's own floor is digital zero)
    n_before = int(silence_start * 16000)
    assert np.abs(out[n_before:n_before + 16000]).max() < 1e-3


def test_some_utterances_get_one_long_silence_to_rest_in(two_sentences):
    wav, words, _, _ = two_sentences
    rng = np.random.default_rng(0)
    added = [(len(pauses.lengthen_pauses(wav, words, rng)[0]) - len(wav)) / 16000
             for _ in range(40)]
    long_ones = [a for a in added if a >= pauses.LONG_EXTRA_S[0]]
    # about LONG_SHARE of the draws, each within the long range (one pause between the two
    # sentences: it is either long or at most EXTRA_S)
    assert 0.15 <= len(long_ones) / len(added) <= 0.6
    assert all(a <= pauses.LONG_EXTRA_S[1] + 1e-3 for a in long_ones)
    assert all(a <= pauses.EXTRA_S[1] + 1e-3 for a in added if a not in long_ones)


def test_noise_floor_sits_at_its_level_under_the_speech(two_sentences):
    wav, words, silence_start, silence_end = two_sentences
    speech = speaking_power(wav)
    gap = slice(int(silence_start * 16000) + 1600, int(silence_end * 16000) - 1600)
    assert np.abs(wav[gap]).max() == 0.0           # espeak-ng: digital silence
    for colour in recording.COLOURS:
        out = recording.with_floor(wav, 20.0, colour, np.random.default_rng(0))
        floor_db = 10 * np.log10(speech / np.mean(out[gap] ** 2))
        assert floor_db == pytest.approx(20.0, abs=1.5), colour
        assert out.dtype == np.float32 and np.abs(out).max() <= 1.0
    # the colours differ where they should: low (20-200 Hz) over high (4-8 kHz) power
    # grows white < pink < brown, and nothing is left below 20 Hz
    rng = np.random.default_rng(1)
    tilt = {}
    for c, e in recording.COLOURS.items():
        power = np.abs(np.fft.rfft(recording.coloured_noise(16000, e, rng))) ** 2  # 1 Hz bins
        assert power[:20].max() < 1e-12
        tilt[c] = power[20:200].mean() / power[4000:].mean()
    assert tilt["white"] < tilt["pink"] < tilt["brown"]


def test_half_the_training_speech_is_recorded_over_a_floor():
    rng = np.random.default_rng(0)
    wav = np.sin(np.arange(16000) / 5.0).astype(np.float32) * 0.3
    done = [recording.as_recorded(wav, rng) for _ in range(400)]
    clean = [out for out, what in done if what == "clean"]
    assert 0.4 < len(clean) / len(done) < 0.6
    assert all(out is wav for out in clean)          # untouched, not copied
    noisy = [(out, what) for out, what in done if what != "clean"]
    assert all("dB under the speech" in what for _, what in noisy)
    assert all(not np.array_equal(out, wav) for out, _ in noisy)


# --------------------------------------------------------------------------- the builder


@pytest.fixture(scope="module")
def tiny_data(data_dir, tmp_path_factory):
    """A data folder with a few good inputs and one of each kind of bad input."""
    root = tmp_path_factory.mktemp("data")
    (root / "motion").mkdir()
    with np.load(data_dir / "motion" / "bandai_upper10_15fps.npz") as d:
        pick = [i for i, a in enumerate(d["actor"]) if a == "d2-hdrA"][:12] + \
               [i for i, a in enumerate(d["actor"]) if a == "d2-hdrB"][:8] + \
               [i for i, a in enumerate(d["actor"]) if a == "d1-hdrB"][:4]
        cs = d["clip_start"]
        parts = [d["positions"][cs[i]:cs[i + 1]] for i in pick]
        starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
        np.savez(root / "motion" / "bandai_upper10_15fps.npz",
                 positions=np.concatenate(parts), clip_start=starts,
                 **{k: d[k][pick] for k in ("clip_name", "content", "style", "actor")})
    speech = root / "speech"
    for corpus, stem in (("librivox", "sense_and_sensibility_01_austen_64kb-0870"),
                         ("ljspeech", "LJ001-0001")):
        (speech / corpus).mkdir(parents=True)
        for ext in (".wav", ".txt", ".json"):
            src = data_dir / "speech" / corpus / f"{stem}{ext}"
            if src.exists():
                shutil.copy(src, speech / corpus / src.name)
    bad = speech / "bad"
    bad.mkdir()
    (bad / "corrupt.wav").write_bytes(b"RIFF\x10\x00\x00\x00WAVEjunk" + bytes(40))
    (bad / "corrupt.txt").write_text("hello there")
    shutil.copy(data_dir / "speech" / "ljspeech" / "LJ001-0003.wav", bad / "mismatch.wav")
    (bad / "mismatch.txt").write_text(" ".join(["extraordinarily"] * 200))
    bvh = root / "bvh"
    bvh.mkdir()
    shutil.copy(data_dir / BVH_DIR / "dataset-2_raise-up-left-hand_normal_001.bvh", bvh)
    _bvh_without(data_dir, bvh, "LowerArm_L")
    return root


@pytest.fixture(scope="module")
def tiny_corpus(tiny_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("corpus")
    build.build(out, minutes=1.5, seed=3, data=tiny_data, bvh_dir=tiny_data / "bvh",
                workers=2, shard_windows=64)
    return Corpus(out)


@pytest.mark.slow
def test_builder_reports_and_skips_bad_inputs(tiny_corpus):
    skipped = {s["file"].split("/")[-1]: s["reason"] for s in tiny_corpus.manifest["skipped"]}
    assert "corrupt.wav" in skipped and "corrupt" in skipped["corrupt.wav"].lower()
    assert "mismatch.wav" in skipped and "syllables/s" in skipped["mismatch.wav"]
    bad_bvh = "dataset-2_wave-right-hand_feminine_099.bvh"
    assert bad_bvh in skipped and "LowerArm_L" in skipped[bad_bvh]
    assert len(skipped) == 3  # and nothing else was lost
    assert tiny_corpus.manifest["stats"]["windows"] > 50


@pytest.mark.slow
def test_only_the_training_speech_gets_a_noise_floor(tiny_corpus):
    recs = tiny_corpus.utterances()
    floored = {r["split"] for r in recs if "dB under the speech" in r["source"]}
    assert floored and floored <= set(build.TRAINING_SPLITS)


@pytest.mark.slow
def test_corpus_windows_are_ready_for_training(tiny_corpus):
    m = tiny_corpus.manifest
    assert set(m["splits"]) == set(build.SPLITS)
    per = m["stats"]["per_split"]
    assert per["train"]["windows"] > 0 and per["test_actor"]["windows"] > 0
    assert m["speakers"] and all(not s.startswith("d2-hdrB") for s in m["speakers"])
    w = tiny_corpus.windows("train")
    n = len(w["target"])
    assert w["target"].shape == (n, 34, 27) and w["mfcc"].shape == (n, 37, 71)
    np.testing.assert_array_equal(w["seed"], w["target"][:, :4])
    mean = tiny_corpus.mean_dir_vec
    norms = np.linalg.norm((w["target"] + mean).reshape(n, 34, 9, 3), axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-4)
    assert (w["speaker"] >= 0).all() and w["speaker"].max() < len(m["speakers"])
    assert w["words"].max() < len(m["vocab"])
    # windows without words are kept (pauses), most windows hold some
    assert ((w["words"] > 0).sum(1) >= 2).mean() > 0.5
    wave = tiny_corpus.wave()
    k = n // 2
    clip = wave[w["wave_start"][k]:w["wave_start"][k] + WINDOW_SAMPLES] / 32768.0
    np.testing.assert_allclose(mfcc.window_features(clip, [0])[0], w["mfcc"][k], atol=1e-4)
    held = tiny_corpus.windows("test_actor")
    assert (held["speaker"] == -1).all()
    voices = {v["name"]: v["heldout"] for v in m["voices"]}
    assert voices.get("real:librivox") is True and voices.get("real:ljspeech") is False


@pytest.mark.slow
def test_utterances_round_trip(tiny_corpus):
    rec = tiny_corpus.utterances()[0]
    u = tiny_corpus.utterance(rec["id"])
    assert abs(len(u["wav16k"]) / 16000 - rec["seconds"]) < 1e-3
    assert len(u["dir_vec"]) == int(len(u["wav16k"]) / 16000 * 15)
    json.dumps(tiny_corpus.manifest)  # plain JSON all through


@pytest.mark.slow
def test_gesture_figures_cli_on_a_tiny_split(tiny_corpus, tiny_data, tmp_path, capsys):
    """The evaluation of the gesture figures, end to end: the bundled weights and the
    rule-based baseline on the speech of a folder (its bad files named and skipped) and on
    the corpus' held-out voices, the jerk against the corpus' own motion."""
    from model_runtime.training.evaluation import gesture_figures, human_scale
    from model_runtime.generate import DEFAULT_WEIGHTS

    out = tmp_path / "figures"
    argv = ["--model", f"bundled={DEFAULT_WEIGHTS}", "--rules", "--corpus",
            str(tiny_corpus.root), "--speech", str(tiny_data / "speech"),
            "--motion", str(tiny_data / "motion" / "bandai_upper10_15fps.npz"),
            "--styles", "0", "--takes", "2", "--voices", "2", "--out", str(out)]
    assert gesture_figures.main(argv) == 0
    captured = capsys.readouterr()
    assert "corrupt.wav" in captured.err and "reversed speech / seed" in captured.out
    results = json.loads((out / "gesture_figures.json").read_text())
    assert set(results) == {f"{m} ({s})" for m in ("bundled", "rules")
                            for s in ("shared speech", "held-out voices")}
    for name, fig in results.items():
        assert fig["seed_wrist_cm"] >= 0 and fig["jerk_ratio"] > 0
        assert 0 <= fig["in_gesture_space"] <= 1
        assert 0 < fig["beat_margin_every_onset"] < 1
        # every target is judged where its figure exists: one style has no style pairs,
        # and the rules have no synthesis windows, so no joins
        expected = {k for k, _, _ in gesture_figures.TARGETS} - {
            "aroused_over_calm", *human_scale.STYLE_RANK_KEYS.values()}
        if name.startswith("rules"):
            expected -= {"join_jerk_ratio"}
        assert set(fig["targets_met"]) == expected, name
    # by construction the rules settle in a long silence and keep gesturing through a pause
    rules = results["rules (shared speech)"]
    assert rules["long_silence_over_speaking"] < 0.3
    assert rules["pause_over_speaking"] > 2 * rules["long_silence_over_speaking"]
    assert (out / "gesture_figures.md").read_text().startswith("| figure |")
