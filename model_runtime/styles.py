# SPDX-License-Identifier: GPL-3.0-or-later
"""Style names people can read, the default style, and finding a style from what a user typed.

The bundled weights label their styles `<dataset><n>-hdr<group>/<style>`, e.g. `d1-hdrB/angry`:
Bandai's own style word, after the performer group of the capture. The dataset gives no
performer ids; the groups are inferred from the capture files' headers, one group per
performer or session. Within a dataset they are named by their letter ("performer B");
dataset 2's groups carry the dataset's number ("performer 2A"), since it is not known whether
they are dataset 1's people. `d1-hdrC` and `d1-hdrD` are probably one performer, but are kept
apart, as the files are: a name never puts two different people together.
"""

from __future__ import annotations

import re

from .errors import S2AGInputError

_LABEL = re.compile(r"^d(\d+)-hdr([A-Za-z])/([A-Za-z][\w-]*)$")
# d2-hdrC/normal has 331 captured clips; d1-hdrC/normal 4 and d1-hdrD/normal 3.
MOST_CAPTURED_NORMAL = "d2-hdrC/normal"
NEUTRAL_WORDS = ("normal", "neutral")


def _parts(label: str):
    """(dataset number, group letter, style word), or None for a label of another form."""
    m = _LABEL.match(str(label).strip())
    return (int(m.group(1)), m.group(2).upper(), m.group(3)) if m else None


def _fold(text) -> str:
    """Case, hyphens, underscores and runs of spaces do not matter when matching a name."""
    return " ".join(str(text).replace("-", " ").replace("_", " ").casefold().split())


def display_name(label: str) -> str:
    """'d1-hdrB/angry' -> 'Angry (performer B)', 'd2-hdrA/elderly' -> 'Elderly (performer
    2A)'; a label of any other form is returned as it is."""
    parts = _parts(label)
    if parts is None:
        return str(label)
    dataset, group, word = parts
    performer = group if dataset == 1 else f"{dataset}{group}"
    return f"{_fold(word).capitalize()} (performer {performer})"


def display_names(speakers) -> list[str]:
    """Each style's display name, made unique: a name two labels share gets its index."""
    names = [display_name(s) for s in speakers]
    folded = [_fold(n) for n in names]
    return [f"{n} [style {i}]" if folded.count(_fold(n)) > 1 else n
            for i, n in enumerate(names)]


def default_style(speakers) -> int:
    """A neutral conversational style: the normal style with the most captured data, else
    another normal (or neutral) style, else the first."""
    speakers = [str(s) for s in speakers]
    if MOST_CAPTURED_NORMAL in speakers:
        return speakers.index(MOST_CAPTURED_NORMAL)
    for i, label in enumerate(speakers):
        if _word(label) in NEUTRAL_WORDS:
            return i
    return 0


def _word(label: str) -> str:
    parts = _parts(label)
    return _fold(parts[2]) if parts else _fold(label)


def style_index(speakers, text=None) -> int:
    """The style `text` names: an index (an int or its digits), a label, a display name or
    a style word (case-insensitive); None is the default style. A style word several
    performers share means the default style when it is one of them, else it is an error
    that lists them. Anything else is an error that lists the styles there are."""
    speakers = [str(s) for s in speakers]
    if text is None:
        return default_style(speakers)
    wanted = str(text).strip()
    if wanted.isdigit() and int(wanted) < len(speakers):
        return int(wanted)
    names = display_names(speakers)
    for i, (label, name) in enumerate(zip(speakers, names)):
        if wanted.casefold() == label.casefold() or _fold(wanted) == _fold(name):
            return i
    same_word = [i for i, s in enumerate(speakers) if wanted and _word(s) == _fold(wanted)]
    if len(same_word) == 1:
        return same_word[0]
    if default_style(speakers) in same_word:
        return default_style(speakers)
    if same_word:
        raise S2AGInputError(f"the style '{wanted}' is played by several performers: "
                             f"{', '.join(names[i] for i in same_word)}; give one of these "
                             "names")
    labelled = next((s for s in speakers if _parts(s)), None)
    examples = (f"by labels such as {labelled}, by a style word such as '{_word(labelled)}' "
                if labelled else "")
    raise S2AGInputError(f"the weights have no style '{wanted}'; they have: {', '.join(names)} "
                         f"(by these names, {examples}or by an index 0-{len(speakers) - 1})")


def style_indices(speakers, text: str) -> list[int]:
    """A comma-separated list of styles (each as `style_index` takes it), in its order; an
    empty list or one naming a style twice is an error."""
    items = [t.strip() for t in str(text).split(",")]
    if not any(items) or not all(items):
        raise S2AGInputError(f"'{text}' is not a list of styles: give names, labels or indices "
                             "separated by commas, such as angry,happy,sad")
    found = [style_index(speakers, t) for t in items]
    names = display_names(speakers)
    twice = sorted({names[i] for i in found if found.count(i) > 1})
    if twice:
        raise S2AGInputError(f"the list '{text}' names {', '.join(twice)} more than once: "
                             "give each style once")
    return found
