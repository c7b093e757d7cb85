"""The turntable as another node publishes it: :class:`LinkTurntable` follows
``pour/<cell>/turntable/state`` and is a :class:`~drivers.turntable.source.TurntableSource`
on this process's monotonic clock (the clock a :class:`~drivers.clock.WallClock` paces
streams on), so a controller predicts the phase at a stream's start from it."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from drivers.link import MessageError, keys
from drivers.link.messages import TurntableState, decode
from drivers.link.session import LinkSession
from drivers.turntable.source import TurntableReading, TurntableSource

__all__ = ["LinkTurntable"]

logger = logging.getLogger(__name__)


class LinkTurntable(TurntableSource):
    """The latest :class:`~drivers.link.messages.TurntableState` of ``cell``; its stamp
    (the publisher's wall clock, ns) is placed on ``clock`` (default ``time.monotonic``)
    with the offset between the two clocks at receipt. Stale when older than
    ``stale_after_s`` (a turntable node publishes only states it can vouch for, so a stale
    or lost device shows here as an ageing state). ``on_state``: if set, called with every
    accepted state (on the subscriber's thread; must not block), e.g. a trial's observer."""

    def __init__(self, session: LinkSession, cell: str, *, stale_after_s: float,
                 clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time) -> None:
        super().__init__(stale_after_s=stale_after_s, clock=clock)
        self.session = session
        self.cell = keys.validate_name(cell, "cell")
        self.wall_clock = wall_clock
        self.received = 0
        self.rejected = 0
        self._latest: TurntableReading | None = None
        self._sub: zenoh.Subscriber | None = None
        self._new = threading.Condition()
        self.on_state: Callable[[TurntableState], None] | None = None

    def connect(self) -> None:
        if self._sub is None:
            self._sub = self.session.subscribe(keys.turntable_state(self.cell), self._on_sample)

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None and self.session.is_open:
            self.session.undeclare(sub)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), TurntableState)
        except MessageError as exc:
            self.rejected += 1
            logger.warning("turntable state of %s rejected: %s", self.cell, exc)
            return
        t_s = st.stamp_ns / 1e9 - self.wall_clock() + self.clock()
        with self._new:
            self.received += 1
            self._latest = TurntableReading(st.seq, t_s, st.angle_rad, st.speed_rad_s)
            self._new.notify_all()
        on_state = self.on_state
        if on_state is not None:
            on_state(st)

    def latest(self) -> TurntableReading | None:
        with self._new:
            return self._latest

    def wait_fresh(self, timeout_s: float) -> bool:
        """Block until a current state is here (True) or ``timeout_s`` passes (False)."""
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self.stale_reason():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._new.wait(left)
        return True
