# SPDX-License-Identifier: GPL-3.0-or-later
"""Speech without a transcript in the panel: Transcribe writes timed text strips, Animate
with no text recognises the speech first, and speech with no words keys nothing."""

import re

import numpy as np
import pytest
import soundfile
from addon_support import REPO, build_zip, run_driver

from model_runtime.generate import DEFAULT_WEIGHTS

pytest.importorskip("pocketsphinx")
SPEECH = REPO / "model_runtime" / "assets" / "speech" / "austen_0870.wav"
HERE = REPO / "tests"


def test_transcribe_and_animate_without_text(tmp_path):
    (tmp_path / "dist").mkdir()
    zip_path = build_zip(tmp_path / "dist")
    noise = tmp_path / "noise.wav"
    soundfile.write(noise, np.random.default_rng(0).normal(0, 0.1, 16000 * 4), 16000)
    r, log = run_driver(HERE / "transcribe_driver.py", zip_path, tmp_path, SPEECH, noise,
                        DEFAULT_WEIGHTS)
    assert r["transcribe"] == ["FINISHED"], (r["transcribe_error"], log)
    channels = {c for c, _, _ in r["strips"]}
    assert channels == {2} and r["source"] == ["STRIPS", 2]
    words = " ".join(t for _, _, t in r["strips"]).split()
    assert {"john", "leisure", "consider", "power"} <= set(words), words
    assert r["strips"][0][1] >= 10    # timed from the sound strip's first frame
    assert "words recognised by pocketsphinx" in r["status"]
    assert r["animate"] == ["FINISHED"], r["animate_error"]
    assert r["animate_actions"] == 1 and r["animate_strips"] > 0
    assert "words recognised by pocketsphinx, written as text strips" in r["animate_status"]
    assert r["noise"] is None and "no words were recognised" in r["noise_error"]
    assert r["noise_actions"] == 0


def _cli(tmp_path, *args, hide_pocketsphinx=False):
    import subprocess
    import sys
    from addon_support import profile_env
    code = ("import runpy, sys\n"
            + ("sys.modules['pocketsphinx'] = None\n" if hide_pocketsphinx else "")
            + f"sys.argv = ['s2ag', *{[str(a) for a in args]!r}]\n"
            "runpy.run_module('s2ag_blender', run_name='__main__')\n")
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=profile_env(tmp_path),
                          capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)


def test_a_batch_folder_with_a_wav_and_no_text_is_recognised(tmp_path):
    import json
    import shutil
    folder, out = tmp_path / "in", tmp_path / "out"
    folder.mkdir()
    out.mkdir()
    shutil.copy(SPEECH, folder / "voiceover.wav")
    args = ("--input-folder", folder, "--out", out, "--outputs", "bvh", "--samples", "1",
            "--engine", "numpy")
    proc = _cli(tmp_path, *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"voiceover: \d+ words recognised by pocketsphinx", proc.stdout)
    words = json.loads((out / "voiceover.words.json").read_text())["words"]
    assert {"john", "consider"} <= {w["word"] for w in words}
    assert (out / "voiceover.bvh").is_file()
    proc = _cli(tmp_path, *args, "--overwrite", "--require-text")
    assert proc.returncode == 2 and "--require-text" in proc.stdout, proc.stdout


def test_without_pocketsphinx_the_cli_falls_back_and_says_so(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    proc = _cli(tmp_path, "--audio", SPEECH, "--text", SPEECH.with_suffix(".txt"), "--out",
                out, "--outputs", "bvh", "--samples", "1", "--engine", "numpy",
                hide_pocketsphinx=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    both = proc.stdout + proc.stderr
    assert "pocketsphinx cannot be loaded" in both
    assert "words aligned by the energy aligner" in proc.stdout   # the summary
    proc = _cli(tmp_path, "--audio", SPEECH, "--out", out, "--outputs", "bvh", "--overwrite",
                hide_pocketsphinx=True)
    assert proc.returncode == 2 and "cannot be recognised: give its text" in \
        proc.stdout + proc.stderr
