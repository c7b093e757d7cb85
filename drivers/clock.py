"""Pacing of command streams: the clock seam shared by every arm and the trial executor.

A real cell runs on :class:`WallClock`; the simulated cell substitutes a clock whose
``sleep_until`` steps the physics (``sim.arm.SimClock``), so one executor loop paces both.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

__all__ = ["Clock", "WallClock"]

logger = logging.getLogger(__name__)


class Clock(Protocol):
    """Pacing for a command stream: seconds on some monotonic time line."""

    def now_s(self) -> float:
        """The present time, s."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return once :meth:`now_s` has reached ``t_s`` (at once if it has)."""
        ...

    def stamp_ns(self, t_s: float) -> int:
        """Clock time ``t_s`` as a stamp on the cell's time line: ns since the Unix epoch
        (what the cell's messages carry in ``stamp_ns`` and recordings log)."""
        ...


class WallClock:
    """``time.monotonic()``; :meth:`sleep_until` waits (interruptible by :meth:`cancel`);
    :meth:`stamp_ns` places a monotonic time on the wall clock (``time.time_ns()``, the
    offset between the two taken once, at construction)."""

    simulated = False

    def __init__(self) -> None:
        self._cancel = threading.Event()
        self._epoch_offset_ns = time.time_ns() - time.monotonic_ns()

    def stamp_ns(self, t_s: float) -> int:
        return self._epoch_offset_ns + round(t_s * 1e9)

    def now_s(self) -> float:
        return time.monotonic()

    def sleep_until(self, t_s: float) -> None:
        delay = t_s - time.monotonic()
        if delay > 0:
            self._cancel.wait(delay)

    def cancel(self) -> None:
        """Wake every present and future :meth:`sleep_until` at once."""
        self._cancel.set()
