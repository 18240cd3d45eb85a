# SPDX-License-Identifier: GPL-3.0-or-later
"""What a run does when nothing is chosen, written once: the panel's properties, the command
line's options, `pipeline.Choices`, `take_keys.Shaping` and `generate.Request` read `DEFAULTS`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .bundled import DEFAULT_MODEL


@dataclass(frozen=True)
class Defaults:
    n_samples: int = 8              # takes made in one pass
    sample: int = 0                 # the take the rig plays
    seed: int = 0
    variation: float = 1.0
    expressiveness: float = 1.0
    mirror: bool = False
    start_from_current: bool = True  # ease from the rig's pose (False: the model's own pose)
    blend_in_s: float = 0.5
    return_to_start: bool = False
    blend_out_s: float = 0.5
    model: str = DEFAULT_MODEL
    engine: str = "auto"


DEFAULTS = Defaults()
