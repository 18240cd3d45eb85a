# SPDX-License-Identifier: GPL-3.0-or-later
"""A one-line text progress bar for the command line (stderr; plain lines when not a tty)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    WIDTH = 24

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last_step = -1
        self._stage = ""

    def update(self, stage: str, fraction: float) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        filled = int(round(fraction * self.WIDTH))
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        line = (f"{self.label} [{bar}] {fraction * 100:3.0f}% {stage} "
                f"({time.perf_counter() - self.t0:.1f} s)")
        if self.tty:
            self.stream.write("\r" + line.ljust(100)[:100])
            self.stream.flush()
            return
        step = int(fraction * 4)   # logs: a line per stage and per quarter, not per frame
        if stage != self._stage or step != self._last_step:
            self.stream.write(line + "\n")
            self.stream.flush()
        self._stage, self._last_step = stage, step

    def done(self, message: str) -> None:
        if self.tty:
            self.stream.write("\r" + " " * 100 + "\r")
        self.stream.write(f"{self.label} {message}\n")
        self.stream.flush()
