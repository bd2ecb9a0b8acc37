"""A background pass run every few seconds in a thread of its own (the API's study refinement): the function is
the caller's, so the thread lives here, below the API, which only starts and stops it."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

log = logging.getLogger("ccong.jobs.periodic")


class PeriodicThread(threading.Thread):
    """Runs ``task()`` every ``interval_s`` until stopped; a pass that raises is logged and the next one runs
    (the database was away for a moment)."""

    def __init__(self, name: str, task: Callable[[], object], interval_s: float = 0.5) -> None:
        super().__init__(name=name, daemon=True)
        self.task, self.interval_s = task, interval_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.wait(self.interval_s):
            try:
                self.task()
            except Exception:
                log.exception("%s: pass failed", self.name)

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stop_event.set()
        self.join(timeout=timeout_s)
