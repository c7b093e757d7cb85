"""The executor's view of a :class:`~drivers.scale.driver.ScaleDriver`."""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager

from baxter_pour.recording.observer import TrialObserver
from drivers.clock import Clock, WallClock
from drivers.errors import ScaleError
from drivers.link.messages import WeightReading
from drivers.scale.driver import ScaleDriver
from drivers.scale.node import ScaleNode

log = logging.getLogger(__name__)

__all__ = ["DriverScaleReader"]


class DriverScaleReader:
    """The latest reading of a :class:`ScaleDriver` (fed by the driver's receive thread
    through :meth:`on_reading`) and a tare that lets a simulated clock run while the driver
    waits for the transmitter's confirmation. ``node``: the driver's
    :class:`~drivers.scale.node.ScaleNode` when the scale is served on the link.
    ``observer``: while a trial runs, its observer, told every reading (on the thread
    that delivers it)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: WeightReading | None = None
        self.driver: ScaleDriver | None = None
        self.node: ScaleNode | None = None
        self.observer: TrialObserver | None = None

    def trial_running(self, what: str) -> AbstractContextManager[None]:
        """Around a trial: the link's tare requests are refused while it runs (only the
        trial's own tare, through this reader, reaches the scale)."""
        node = self.node
        return node.trial_running(what) if node is not None else contextlib.nullcontext()

    def on_reading(self, reading: WeightReading) -> None:
        with self._cond:
            self._latest = reading
            self._cond.notify_all()
        obs = self.observer
        if obs is not None:
            obs.scale(reading)

    def latest(self) -> WeightReading | None:
        with self._cond:
            return self._latest

    def wait_for(self, pred: Callable[[WeightReading], bool], timeout_s: float) -> bool:
        """True once the latest reading satisfies ``pred`` (checked at once), else False
        after ``timeout_s`` wall seconds."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._latest is not None and pred(self._latest), timeout_s)

    def tare(self, clock: Clock, timeout_s: float) -> WeightReading:
        driver = self.driver
        if driver is None:
            raise ScaleError("scale reader has no driver (the cell is not started)")
        if isinstance(clock, WallClock):
            return driver.tare(timeout_s)
        # A simulated transmitter answers only as its sim advances, and its frames reach
        # the driver only when this thread runs the clock: send the tare, then run the clock
        # a frame period at a time until a reading confirms it (no thread, no wall-clock
        # wait: the tare takes the same sim time on every run).
        pending = driver.begin_tare()
        deadline = clock.now_s() + timeout_s
        period = driver.config.period_s
        while (reading := pending.confirmation()) is None:
            if clock.now_s() >= deadline:
                raise pending.timed_out(timeout_s)
            clock.sleep_until(clock.now_s() + period)
        return reading
