# SPDX-License-Identifier: GPL-3.0-or-later
"""The bundled models, listed once: the panel's Model list, the command line's --model and
its help, the build tool, the Makefile and the tests all read `MODELS`.

Adding a model is one entry here and its file in `models/` (the full build ships every file
listed; the platform build none).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent / "models"


@dataclass(frozen=True)
class BundledModel:
    name: str          # --model NAME, the panel's identifier
    label: str         # what the panel shows
    description: str   # the panel's tooltip and the command line's help
    file: str          # in MODELS_DIR
    variant: str       # the config variant its file holds (a test checks it)

    @property
    def path(self) -> Path:
        return MODELS_DIR / self.file


MODELS = (
    BundledModel("s2ag", "S2AG", "the paper's model (MFCC audio encoder)",
                 "s2ag_compact.safetensors", "s2ag"),
    BundledModel("raw_wave", "S2AG Raw Wave",
                 "the paper's w/o-MFCC ablation (a raw-waveform audio encoder): follows the "
                 "speech's loudness more closely, but moves little on quiet recordings",
                 "s2ag_compact_raw_wave.safetensors", "no_mfcc"),
)
DEFAULT_MODEL = MODELS[0].name
NAMES = tuple(m.name for m in MODELS)


def by_name(name: str) -> BundledModel:
    """The bundled model called `name`; KeyError for any other."""
    for m in MODELS:
        if m.name == name:
            return m
    raise KeyError(name)


def described() -> str:
    """'s2ag, the paper's model (...) (default); raw_wave, ...': for help texts."""
    return "; ".join(f"{m.name}, {m.description}" + (" (default)" if m.name == DEFAULT_MODEL
                                                      else "") for m in MODELS)


if __name__ == "__main__":   # the Makefile's way to the files: `python -m model_runtime.bundled`
    import sys
    root = MODELS_DIR.parents[1]
    print(" ".join(by_name(n).path.relative_to(root).as_posix() for n in sys.argv[1:] or NAMES))
