# SPDX-License-Identifier: GPL-3.0-or-later
"""Will a batch of takes fit in memory? Estimated before any key is written.

Blender holds every key of every take as a Bezier point (72 bytes, its `BezTriple`, plus
the F-Curve's bookkeeping), so the keys dominate long speech: K takes x frames at the scene
rate x 4 quaternion channels per mapped bone. Saving a .blend needs about as much again
while it writes. Keys that alone exceed the free memory get the process killed, so such a
run is refused up front with the figure and what to lower; past half of it (counting the
save), a warning.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

from .errors import S2AGInputError

BYTES_PER_KEY = 80          # a BezTriple and its share of the F-Curve arrays
SAVE_FACTOR = 2.0           # keys in memory while Blender writes them to a .blend
WARN_SHARE = 0.5            # warn past this share of the free memory


@dataclass(frozen=True)
class Estimate:
    keys: int
    held: int       # bytes while the keys exist
    peak: int       # bytes at the worst moment (saving a .blend, if one is saved)


def estimate(seconds: float, fps: float, takes: int, bones: int, saving: bool) -> Estimate:
    """Memory for `takes` takes of `seconds` of speech keyed at `fps` on `bones` bones."""
    frames = math.floor(max(seconds, 0.0) * fps) + 1
    keys = int(takes) * frames * int(bones) * 4
    held = keys * BYTES_PER_KEY
    return Estimate(keys, held, int(held * (SAVE_FACTOR if saving else 1.0)))


def free_memory() -> int | None:
    """Bytes this process may still allocate: the machine's available memory, or less under
    a cgroup (container) limit; None where neither can be read."""
    found = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = Path("/sys/fs/cgroup/memory.current").read_text().strip()
        if limit != "max":
            found.append(max(int(limit) - int(used), 0))
    except (OSError, ValueError):
        pass
    if not found and hasattr(os, "sysconf"):
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError):
            pass
    return min(found) if found else None


def check(est: Estimate, seconds: float, fps: float, takes: int,
          free: int | None = None) -> str | None:
    """Refuses (S2AGInputError) a batch that needs more than the free memory; returns a
    warning past half of it, else None. `free` defaults to `free_memory()`."""
    free = free_memory() if free is None else free
    if free is None or free <= 0:
        return None
    gb = lambda b: f"{b / 2**30:.1f} GB"  # noqa: E731
    what = (f"{takes} takes of {int(seconds // 60)}:{seconds % 60:04.1f} of speech at "
            f"{fps:g} fps need about {gb(est.held)} of memory for their {est.keys:,} keys"
            + (f" ({gb(est.peak)} while the .blend is saved)" if est.peak > est.held else ""))
    lower = ("use fewer takes (Style samples, --samples), a lower frame rate, or split the "
             "speech into shorter pieces")
    if est.held > free:
        raise S2AGInputError(f"{what}, but only {gb(free)} is free: {lower}")
    if est.peak > WARN_SHARE * free:
        return f"{what}, more than half of the {gb(free)} free; if it fails, {lower}"
    return None
