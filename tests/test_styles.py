# SPDX-License-Identifier: GPL-3.0-or-later
"""Style names people can read, the default style and finding a style by what a user typed
(bpy-free)."""

import pytest

from model_runtime import styles
from model_runtime.errors import S2AGInputError
from model_runtime.generate import BUNDLED_DEFAULT_STYLE, BUNDLED_WEIGHTS
from model_runtime.weights import load_bundle, style_index

BUNDLED = ["d1-hdrA/active", "d1-hdrA/chimpira", "d1-hdrB/angry", "d1-hdrB/not-confident",
           "d1-hdrB/sad", "d1-hdrC/normal", "d1-hdrD/normal", "d2-hdrA/active",
           "d2-hdrA/elderly", "d2-hdrC/normal"]


def test_display_names_keep_bandais_words_and_name_the_performer():
    assert styles.display_name("d1-hdrB/angry") == "Angry (performer B)"
    assert styles.display_name("d1-hdrB/not-confident") == "Not confident (performer B)"
    assert styles.display_name("d1-hdrA/chimpira") == "Chimpira (performer A)"
    # Dataset 2's groups are not known to be dataset 1's people: never the same name.
    assert styles.display_name("d2-hdrA/elderly") == "Elderly (performer 2A)"
    assert styles.display_name("d1-hdrA/active") != styles.display_name("d2-hdrA/active")


@pytest.mark.parametrize("label", ["untrained style 0", "speaker 3", "d1-hdrB", "", "x/angry",
                                   "d1-hdrBB/angry"])
def test_a_label_of_another_form_is_its_own_name(label):
    assert styles.display_name(label) == label


def test_names_are_unique_across_a_bundle():
    speakers = ["d1-hdrB/angry", "Angry (performer B)", "d1-hdrB/sad", "same", "same"]
    names = styles.display_names(speakers)
    assert len(set(names)) == len(names), names
    assert names[2] == "Sad (performer B)"
    for model, path in BUNDLED_WEIGHTS.items():
        speakers = load_bundle(path).speakers
        names = styles.display_names(speakers)
        assert len({n.casefold() for n in names}) == len(speakers), model
        assert not any("/" in n or "hdr" in n for n in names), names


def test_the_default_is_the_most_captured_normal_style():
    assert styles.default_style(BUNDLED) == BUNDLED.index("d2-hdrC/normal")
    assert styles.default_style(["d1-hdrB/angry", "d1-hdrD/normal"]) == 1
    assert styles.default_style(["untrained style 0", "untrained style 1"]) == 0
    assert styles.default_style([]) == 0
    for path in BUNDLED_WEIGHTS.values():
        speakers = load_bundle(path).speakers
        assert speakers[styles.default_style(speakers)] == "d2-hdrC/normal"
        assert styles.default_style(speakers) == BUNDLED_DEFAULT_STYLE   # the panel's default


def test_a_style_is_found_by_index_label_name_or_word():
    find = styles.style_index
    angry = BUNDLED.index("d1-hdrB/angry")
    for text in (angry, str(angry), " d1-hdrB/angry", "D1-HDRB/ANGRY", "Angry (performer B)",
                 "angry (PERFORMER b)", "angry", "Angry"):
        assert find(BUNDLED, text) == angry, text
    unsure = BUNDLED.index("d1-hdrB/not-confident")
    assert find(BUNDLED, "not confident") == find(BUNDLED, "Not-Confident") == unsure
    assert find(BUNDLED, None) == styles.default_style(BUNDLED)
    # A word several performers share: the default when it is one of them.
    assert find(BUNDLED, "normal") == BUNDLED.index("d2-hdrC/normal")
    assert find(BUNDLED, "Normal (performer D)") == BUNDLED.index("d1-hdrD/normal")


def test_a_shared_word_without_the_default_lists_the_performers():
    with pytest.raises(S2AGInputError, match="several performers") as err:
        styles.style_index(BUNDLED, "active")
    assert "Active (performer A), Active (performer 2A)" in str(err.value)


@pytest.mark.parametrize("text", ["nobody", "", "99", "-1", "performer B", "d1-hdrB/happy"])
def test_an_unknown_style_names_the_problem_and_the_valid_names(text):
    with pytest.raises(S2AGInputError, match="no style") as err:
        styles.style_index(BUNDLED, text)
    message = str(err.value)
    assert f"'{text.strip()}'" in message
    assert "Angry (performer B), Not confident (performer B)" in message
    assert "index 0-9" in message and "d1-hdrA/active" in message


def test_a_list_of_styles_keeps_its_order_and_refuses_repeats():
    assert styles.style_indices(BUNDLED, "angry, sad,0") == [2, 4, 0]
    assert styles.style_indices(BUNDLED, "Sad (performer B)") == [4]
    with pytest.raises(S2AGInputError, match="more than once"):
        styles.style_indices(BUNDLED, "angry,d1-hdrB/angry")
    for text in ("", ",", "angry,,sad"):
        with pytest.raises(S2AGInputError, match="not a list of styles"):
            styles.style_indices(BUNDLED, text)
    with pytest.raises(S2AGInputError, match="no style 'nobody'"):
        styles.style_indices(BUNDLED, "angry,nobody")


def test_weights_style_index_defaults_to_the_neutral_style():
    bundle = load_bundle(BUNDLED_WEIGHTS["s2ag"])
    assert bundle.speakers[style_index(bundle)] == "d2-hdrC/normal"
    assert bundle.speakers[style_index(bundle, "Elderly (performer 2A)")] == "d2-hdrA/elderly"


def test_one_take_per_style_is_each_style_on_its_own():
    """Styles side by side: take i of styles (a, b) is take i of style b alone, and so on."""
    import numpy as np

    from model_runtime import demo
    from model_runtime.generate import Request, generate, load_speech
    from model_runtime.synthesis import Style
    from model_runtime.untrained import untrained_bundle
    from model_runtime import backend
    bundle = untrained_bundle("hello there", seed=0, n_speakers=3)
    engine = backend.load_engine(bundle.config, bundle.generator, "numpy")
    speech = load_speech(demo.DEMO_SPEECH)[:32000]   # 2 s at 16 kHz
    words = [("hello", 0.2, 0.6), ("there", 0.7, 1.2)]

    def run(speaker, k=2):
        return generate(bundle, Request(speech, words, n_samples=k,
                                        style=Style(speaker=speaker, seed=5)), engine=engine)
    both = run((2, 0))
    for i, speaker in enumerate((2, 0)):
        np.testing.assert_allclose(both.dir_vec[i], run(speaker).dir_vec[i], atol=1e-5)
    for bad, message in (((0, 1, 2), "one for each of the 2"), ((0, 3), "style 3 does not")):
        with pytest.raises(S2AGInputError, match=message):
            run(bad)
