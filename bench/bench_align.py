# SPDX-License-Identifier: GPL-3.0-or-later
"""Word-onset error of the two aligners, recognition, and what recognised words do to the
motion (issue 25). Prints one table per part:

1. espeak-ng speech with the synthesiser's own word events (model_runtime.training.corpus.tts)
   on sentences written for this benchmark (names and numbers among them), spoken by the
   corpus's held-out voices;
2. the shared LibriVox clips and their alignments (made with pocketsphinx: they check the
   wiring, not the accuracy);
3. 60 s of LibriVox speech (the clips repeated, with pauses): alignment time with the
   transcript, recognition time and the share of words recognised in order;
4. the motion: recognised words in place of the true transcript against two noise seeds
   (mean distance between the generated bone directions, bundled model, numpy engine).

    .venv/bin/python bench/bench_align.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LIBRIVOX = REPO.parent / "shared" / "data" / "speech" / "librivox"

from model_runtime import align, audio, sphinx_align  # noqa: E402
from model_runtime.text import tokenize  # noqa: E402

SENTENCES = [
    "The harbour master counted forty two boats before the storm reached the bay.",
    "Marguerite Okonkwo moved to Saskatoon in the spring and opened a bakery.",
    "Please send the report to the third floor before noon on Thursday.",
    "We walked along the river until the lights of the village came into view.",
    "Doctor Vellacott says the new bridge will carry twelve thousand cars a day.",
    "If you listen closely you can hear the train long before you see it.",
    "The committee met on the 21st and voted to keep the library open late.",
    "Grandfather Tobias kept his tools in a wooden chest beneath the stairs.",
    "Nobody expected the quiet student to win the national chess final.",
    "Turn left at the old mill, then follow the signs to Penhallow Farm.",
    "The soup was cold, the bread was stale, and the waiter never came back.",
    "She painted 250 portraits in her lifetime and sold only a handful of them.",
]
VOICES = (("en-us", "f4"), ("en-us", "m6"))


def onset_stats(found, truth) -> dict:
    err = np.abs(np.array([w.start for w in found]) - np.array([w.start for w in truth]))
    return {"n": len(err), "mean": float(err.mean()), "median": float(np.median(err)),
            "p90": float(np.percentile(err, 90)), "within": float(np.mean(err <= 0.1))}


in_order = sphinx_align.words_in_order


def _both(text, wav, truth, rows, used):
    got, how = sphinx_align.align_transcript(text, wav)
    used.append(how.method)
    rows["pocketsphinx"].append((got, truth))
    rows["energy"].append((align.align_words(text, wav), truth))


def _pooled(pairs) -> dict:
    found = [w for got, _ in pairs for w in got]
    truth = [w for _, t in pairs for w in t]
    return onset_stats(found, truth)


def _table(title: str, rows: dict, note: str) -> None:
    print(f"\n{title}")
    print("| aligner | words | mean s | median s | 90th pct s | within 0.1 s |")
    print("|---|---|---|---|---|---|")
    for name, pairs in rows.items():
        s = _pooled(pairs)
        print(f"| {name} | {s['n']} | {s['mean']:.3f} | {s['median']:.3f} | {s['p90']:.3f} | "
              f"{100 * s['within']:.0f} % |")
    print(note)


def espeak_part() -> None:
    from model_runtime.training.corpus import tts
    rows, used, collapsed = {"pocketsphinx": [], "energy": []}, [], 0
    for accent, variant in VOICES:
        for text in SENTENCES:
            utt = tts.synthesize(text, tts.Voice(accent, variant))
            if utt.timing != "espeak-events":
                raise SystemExit("espeak-ng's library is needed for word events")
            onsets = np.array([w.start for w in utt.words])
            if np.any(np.diff(onsets) < 0.03):   # events bunched at one instant: no truth
                collapsed += 1
                continue
            _both(text, utt.wav16k, utt.words, rows, used)
    _table(f"1. espeak-ng, {len(SENTENCES)} sentences x {len(VOICES)} held-out voices "
           f"({', '.join(v for _, v in VOICES)}), truth: espeak's word events", rows,
           f"pocketsphinx aligned {used.count('pocketsphinx')} of {len(used)} utterances "
           "itself (the rest fell back to the energy aligner, counted in its row); "
           f"{collapsed} utterances left out: espeak reported their word events at one "
           "instant (no usable truth)")


def librivox_clips() -> list:
    clips = []
    for path in sorted(LIBRIVOX.glob("*.json")):
        if path.name.endswith(".phone.json"):
            continue
        data = json.loads(path.read_text())
        truth = [sphinx_align.TimedWord(re.sub(r"\(\d+\)$", "", w["t"]), w["b"], w["b"] + w["d"])
                 for w in data["w"] if not re.match(r"^(<.*>|\[.*\])$", w["t"])]
        clips.append((audio.load_speech(path.with_suffix(".wav"))[0], data["t"], truth))
    return clips


def librivox_part(clips) -> None:
    rows, used = {"pocketsphinx": [], "energy": []}, []
    for wav, text, truth in clips:
        _both(text, wav, truth, rows, used)
    _table(f"2. LibriVox, {len(clips)} clips, truth: the shared alignments (themselves "
           "pocketsphinx's: a wiring check)", rows,
           f"pocketsphinx aligned {used.count('pocketsphinx')} of {len(used)} clips")


def long_speech(clips, seconds: float):
    """The clips repeated, 0.6 s apart, up to `seconds`: (wav, transcript, true words)."""
    gap = np.zeros(int(0.6 * 16000), np.float32)
    parts, words, text, t = [], [], [], 0.0
    while t < seconds - 1:
        for wav, line, truth in clips:
            if t + len(wav) / 16000 > seconds:
                break
            parts += [wav, gap]
            words += [sphinx_align.TimedWord(w.word, w.start + t, w.end + t) for w in truth]
            text.append(line)
            t += (len(wav) + len(gap)) / 16000
        else:
            continue
        break
    wav = np.concatenate(parts)
    wav = np.pad(wav, (0, max(0, int(seconds * 16000) - len(wav))))
    return wav, " ".join(text), words


def long_part(clips, seconds: float):
    wav, text, truth = long_speech(clips, seconds)
    t0 = time.perf_counter()
    aligned, how = sphinx_align.align_transcript(text, wav)
    t_align = time.perf_counter() - t0
    t0 = time.perf_counter()
    heard = sphinx_align.recognise(wav)
    t_rec = time.perf_counter() - t0
    share = in_order([w.word for w in heard], [w.word for w in truth])
    s = onset_stats(aligned, truth) if how.method == "pocketsphinx" else None
    print(f"\n3. {len(wav) / 16000:.0f} s of LibriVox speech ({len(truth)} words), this machine")
    print("| what | figure | target |")
    print("|---|---|---|")
    print(f"| alignment with the transcript ({how.method}) | {t_align:.2f} s | <= 3 s |")
    if s:
        print(f"| its onset error, median / within 0.1 s | {s['median']:.3f} s / "
              f"{100 * s['within']:.0f} % | |")
    print(f"| recognition, no transcript | {t_rec:.1f} s | <= 30 s |")
    print(f"| words recognised in order | {100 * share:.0f} % | >= 60 % |")
    return wav, text, heard


def motion_part(wav, text, heard) -> None:
    from model_runtime import backend, synthesis
    from model_runtime.generate import DEFAULT_WEIGHTS, timed_words
    from model_runtime.text import Vocab
    from model_runtime.weights import load_bundle
    bundle = load_bundle(DEFAULT_WEIGHTS)
    engine = backend.load_engine(bundle.config, bundle.generator, "numpy")
    vocab = Vocab.from_list(bundle.vocab)
    from model_runtime.generate import BUNDLED_DEFAULT_STYLE as style
    true_words = timed_words(text, wav)

    def motion(words, seed):
        m = synthesis.synthesize(engine, wav, words, vocab, bundle.mean_dir_vec, 1,
                                 synthesis.Style(speaker=style, seed=seed))
        return m.trimmed()[0].reshape(-1, 9, 3)

    base = motion(true_words, 0)
    d_rec = np.linalg.norm(motion(heard, 0) - base, axis=-1).mean()
    d_seed = np.linalg.norm(motion(true_words, 1) - base, axis=-1).mean()
    words_in = sum(1 for w in tokenize(text) if w in vocab)
    print(f"\n4. motion on the {len(wav) / 16000:.0f} s speech, bundled model, numpy engine, one take "
          f"({words_in} of {len(tokenize(text))} transcript words in the model's vocabulary)")
    print("| compared with the true transcript, seed 0 | mean bone-direction distance |")
    print("|---|---|")
    print(f"| recognised words, seed 0 | {d_rec:.4f} |")
    print(f"| true transcript, seed 1 (noise seeds) | {d_seed:.4f} |")
    print(f"ratio recognised / seeds: {d_rec / d_seed:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args(argv)
    if not sphinx_align.available():
        raise SystemExit(f"pocketsphinx is needed: {sphinx_align.load_error()}")
    espeak_part()
    clips = librivox_clips()
    librivox_part(clips)
    wav, text, heard = long_part(clips, args.seconds)
    motion_part(wav, text, heard)
    return 0


if __name__ == "__main__":
    sys.exit(main())
