"""What every turntable source offers: the latest state (angle wrapped to [-π, π], speed,
the time it was valid on the source's injected clock) and a judgement of staleness on that
clock; and the phase it predicts for a later instant (constant speed from the latest state).

Sources: :class:`~drivers.turntable.drive.Cia402Drive` (a CANopen CiA 402 drive's position
actual value), :class:`IndexPulseSource` (a table without an encoder: an index pulse at a
known angle, a configured constant speed), :class:`~drivers.turntable.follower.
LinkTurntable` (the state another node publishes on the link), and the simulated cell's
table (``baxter_pour.cell.simulated``).
"""

from __future__ import annotations

import abc
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

import can

from drivers import resources
from drivers.errors import TurntableConfigError, TurntableError, TurntableStale

__all__ = ["IndexPulseSource", "TurntableReading", "TurntableSource", "wrap_rad"]

logger = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi


def wrap_rad(angle_rad: float) -> float:
    """``angle_rad`` wrapped to [-π, π]."""
    return math.remainder(angle_rad, _TWO_PI)


@dataclass(frozen=True, slots=True)
class TurntableReading:
    """The table's angle (rad, wrapped to [-π, π], about world +z from the cell geometry's
    zero) and speed (rad/s) at ``t_s`` (the source's clock, s); ``seq`` counts readings."""

    seq: int
    t_s: float
    angle_rad: float
    speed_rad_s: float


class TurntableSource(abc.ABC):
    """A turntable's state on an injected clock (``clock()``: seconds on a monotonic time
    line; default the wall clock, whose seconds the link's stamps are). A reading older
    than ``stale_after_s`` is stale; a source may judge itself stale for more reasons
    (:meth:`stale_reason`)."""

    def __init__(self, *, stale_after_s: float,
                 clock: Callable[[], float] = time.time) -> None:
        if not (math.isfinite(stale_after_s) and stale_after_s > 0):
            raise TurntableConfigError(f"stale_after_s={stale_after_s!r} must be > 0 s")
        self.stale_after_s = stale_after_s
        self.clock = clock

    def connect(self) -> None:  # noqa: B027 - a source without a device has nothing to open
        """Open the device (nothing to do for a source without one)."""

    def close(self) -> None:  # noqa: B027
        """Release the device."""

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @abc.abstractmethod
    def latest(self) -> TurntableReading | None:
        """The latest reading (None: none yet)."""

    def age_s(self) -> float:
        """How old the latest reading is now, s (inf: none yet)."""
        r = self.latest()
        return math.inf if r is None else self.clock() - r.t_s

    def stale_reason(self) -> str:
        """Why the latest reading cannot be used now ("" = it can)."""
        r = self.latest()
        if r is None:
            return "no turntable state yet"
        age = self.clock() - r.t_s
        if age > self.stale_after_s:
            return (f"the latest turntable state is {age:.3f} s old (> stale_after_s = "
                    f"{self.stale_after_s:g} s)")
        return ""

    def phase_at(self, t_s: float) -> float:
        """The table's angle (rad, not wrapped) predicted for ``t_s`` on the source's clock
        from the latest reading at its speed; :class:`~drivers.errors.TurntableStale`
        (naming the age) if there is no current one."""
        reason = self.stale_reason()
        r = self.latest()
        if reason or r is None:
            age = math.inf if r is None else self.clock() - r.t_s
            raise TurntableStale(reason or "no turntable state yet", age)
        return r.angle_rad + r.speed_rad_s * (t_s - r.t_s)


class IndexPulseSource(TurntableSource):
    """A table without an encoder: it turns at ``speed_rad_s`` (configured, from its
    motor's setting) and an index pulse (:meth:`on_index`: a sensor's callback, or
    :meth:`on_frame` for a CAN frame on ``index_can_id``) marks the instant it passes
    ``index_angle_rad``. Between pulses the angle is extrapolated; with no pulse for
    ``stale_revolutions`` revolutions (the table stopped, the sensor lost) it is stale."""

    def __init__(self, speed_rad_s: float, *, index_angle_rad: float = 0.0,
                 stale_revolutions: float = 1.5, index_can_id: int | None = None,
                 can_kwargs: dict[str, Any] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        if not (math.isfinite(speed_rad_s) and speed_rad_s != 0.0):
            raise TurntableConfigError(
                f"speed_rad_s={speed_rad_s!r}: an index-pulse table must turn (a non-zero, "
                "finite speed)")
        if not (math.isfinite(stale_revolutions) and stale_revolutions > 1.0):
            raise TurntableConfigError(
                f"stale_revolutions={stale_revolutions!r} must be > 1 (one pulse a revolution)")
        super().__init__(stale_after_s=stale_revolutions * _TWO_PI / abs(speed_rad_s),
                         clock=clock)
        self.speed_rad_s = speed_rad_s
        self.index_angle_rad = index_angle_rad
        self.index_can_id = index_can_id
        self.can_kwargs = can_kwargs
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self.pulses = 0
        self._t_index: float | None = None
        self._lock = threading.Lock()

    def connect(self) -> None:
        """With ``index_can_id`` and ``can_kwargs``: listen for the pulse frame on that
        bus (python-can's notifier thread); else the owner calls :meth:`on_index`."""
        if self._bus is not None or self.index_can_id is None or self.can_kwargs is None:
            return
        try:
            self._bus = can.Bus(**self.can_kwargs, can_filters=[
                {"can_id": self.index_can_id, "can_mask": 0x7FF}])
        except (can.CanError, OSError, ValueError) as exc:
            raise TurntableError(f"cannot open CAN bus {self.can_kwargs}: {exc}") from exc
        resources.track(self, "turntable-index-bus", str(self.can_kwargs))
        self._notifier = can.Notifier(
            self._bus, [lambda msg: self.on_frame(msg.arbitration_id, bytes(msg.data))])

    def close(self) -> None:
        notifier, bus, self._notifier, self._bus = self._notifier, self._bus, None, None
        if notifier is not None:
            notifier.stop()
        if bus is not None:
            bus.shutdown()
            resources.untrack(self)

    def on_index(self, t_s: float | None = None) -> None:
        """The index pulse: the table is at ``index_angle_rad`` at ``t_s`` (default now)."""
        with self._lock:
            self._t_index = self.clock() if t_s is None else t_s
            self.pulses += 1
            first = self.pulses == 1
        if first:
            logger.info("turntable index pulse: first one, the angle is known from now on")

    def on_frame(self, arbitration_id: int, _data: bytes = b"") -> None:
        """A CAN frame: an index pulse if it is on ``index_can_id``."""
        if arbitration_id == self.index_can_id:
            self.on_index()

    def latest(self) -> TurntableReading | None:
        with self._lock:
            t0, seq = self._t_index, self.pulses
        if t0 is None:
            return None
        # The reading is the extrapolation to now; its age is the pulse's.
        return TurntableReading(seq, t0, wrap_rad(self.index_angle_rad), self.speed_rad_s)
