# SPDX-License-Identifier: GPL-3.0-or-later
"""Generation in a background thread, talking to the main thread through a queue only.

The task never touches bpy (Blender's data is not thread-safe); the modal operator polls
`messages()` from a timer on the main thread and writes the results there.
"""

from __future__ import annotations

import queue
import threading

from ..model_runtime.errors import failure_message

GENERATION_FAILED = "generation failed ({})"   # a bug's message (its type and text)


class Worker:
    """Runs `task(progress, cancelled) -> result` (None when cancelled) once.

    Messages: ("progress", done, total, label or None), then one of ("done", result),
    ("cancelled",) or ("error", message).
    """

    def __init__(self, task):
        self._task = task
        self._queue: queue.Queue = queue.Queue()
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="S2AG generation", daemon=True)

    def start(self) -> Worker:
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._cancel.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def messages(self) -> list:
        """Everything queued so far, without waiting."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def _progress(self, done: int, total: int, label: str | None = None) -> None:
        self._queue.put(("progress", int(done), int(total), label))

    def _run(self) -> None:
        try:
            result = self._task(self._progress, self._cancel.is_set)
        except Exception as exc:  # bad input, or a bug: say so in the UI, not die silently
            self._queue.put(("error", failure_message(exc, GENERATION_FAILED)))
        else:
            if result is None or self._cancel.is_set():
                self._queue.put(("cancelled",))
            else:
                self._queue.put(("done", result))
