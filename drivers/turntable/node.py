"""The turntable as a link node: :class:`TurntableNode` publishes
``pour/<cell>/turntable/state`` (:class:`~drivers.link.messages.TurntableState`: the angle
predicted for the stamp from the source's latest reading, the speed) at
``publish_rate_hz`` while its source is current, and nothing while it is stale (each change
logged once, with the reason), so that a follower sees a lost device as an ageing state.

:class:`TurntableConfig` is the ``[turntable]`` section of a robot cell's TOML and the
options of ``baxter-pour turntable``: the source (a CiA 402 drive, or an index pulse with
a constant speed), its bus, the node's rate, and what the cell calls stale.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

from drivers.errors import TurntableConfigError, TurntableError
from drivers.link import keys
from drivers.link.messages import TurntableState, encode
from drivers.link.session import STATE_QOS, LinkSession
from drivers.turntable.cia402 import EMULATED_DRIVE_EDS
from drivers.turntable.drive import Cia402Drive, DriveSettings
from drivers.turntable.source import IndexPulseSource, TurntableSource, wrap_rad
from drivers.worker import Worker

__all__ = ["SOURCES", "TurntableConfig", "TurntableNode"]

logger = logging.getLogger(__name__)

#: The kinds of source a turntable node runs.
SOURCES = ("cia402", "index")
#: Highest publish rate accepted, Hz.
_PUBLISH_RATE_MAX_HZ = 1000.0


@dataclass(frozen=True)
class TurntableConfig:
    """The ``[turntable]`` section (every field optional)::

        [turntable]
        source = "cia402"          # or "index": an index pulse and a constant speed
        interface = "socketcan"    # python-can's (unset: python-can's own configuration)
        channel = "can0"
        node_id = 5                # the drive's node id: TPDO1 0x180 + 5, heartbeat 0x705
        eds = "drive.eds"          # the drive's EDS (default: the emulated drive's)
        zero_offset_rad = 0.0      # the cup's angle in the cell geometry at position 0
        heartbeat_ms = 100         # written to 0x1017 at connect (unset: the drive's own)
        speed_rad_s = 0.3          # source = "index": the table's speed
        index_can_id = 0x190       # source = "index": the index pulse's CAN frame
        publish_rate_hz = 50.0     # the node's state rate
        max_age_s = 0.25           # the cell refuses a pour whose latest state is older
        wait_s = 1.0               # at a trial's start the cell waits this long for one
    """

    source: str = "cia402"
    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    node_id: int = 5
    eds: str | Path | None = None
    zero_offset_rad: float = 0.0
    velocity_increments_per_unit: float = 1.0
    heartbeat_ms: int | None = None
    speed_rad_s: float | None = None
    index_angle_rad: float = 0.0
    index_can_id: int | None = None
    publish_rate_hz: float = 50.0
    max_age_s: float = 0.25
    wait_s: float = 1.0

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise TurntableConfigError(f"source={self.source!r} must be one of {list(SOURCES)}")
        for name, high in (("publish_rate_hz", _PUBLISH_RATE_MAX_HZ), ("max_age_s", 60.0),
                           ("wait_s", 60.0)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= high):
                raise TurntableConfigError(f"{name}={v!r} must be in (0, {high:g}]")
        if self.source == "index" and self.speed_rad_s is None:
            raise TurntableConfigError("source = \"index\" needs speed_rad_s (the table's "
                                       "constant speed)")
        if self.source == "cia402":
            self.drive_settings()  # its own checks, now

    @classmethod
    def from_dict(cls, section: dict[str, Any], where: str = "[turntable]") -> TurntableConfig:
        """From a TOML table; unknown keys and bad values a TurntableConfigError naming
        ``where``."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(section) - known
        if unknown:
            raise TurntableConfigError(f"{where}: unknown keys {sorted(unknown)}; known: "
                                       f"{sorted(known)}")
        try:
            return cls(**section)
        except TurntableConfigError as exc:
            raise TurntableConfigError(f"{where}: {exc}") from None

    def drive_settings(self) -> DriveSettings:
        return DriveSettings(
            interface=self.interface, channel=self.channel, bitrate=self.bitrate,
            node_id=self.node_id, eds=Path(self.eds) if self.eds else EMULATED_DRIVE_EDS,
            zero_offset_rad=self.zero_offset_rad,
            velocity_increments_per_unit=self.velocity_increments_per_unit,
            heartbeat_ms=self.heartbeat_ms)

    def make_source(self, clock: Callable[[], float] = time.time) -> TurntableSource:
        """The configured source (not connected)."""
        if self.source == "index":
            assert self.speed_rad_s is not None  # checked in __post_init__
            return IndexPulseSource(self.speed_rad_s, index_angle_rad=self.index_angle_rad,
                                    index_can_id=self.index_can_id,
                                    can_kwargs=self.drive_settings().can_kwargs(), clock=clock)
        return Cia402Drive(self.drive_settings(), clock=clock)

    @property
    def where(self) -> str:
        return (f"{self.interface or 'python-can default'}:{self.channel or ''}"
                + (f" node {self.node_id}" if self.source == "cia402" else " (index pulse)"))


class TurntableNode:
    """Publishes the source's state (see the module doc). ``source``: default the
    configured one (on the wall clock, the link's stamps)."""

    def __init__(self, config: TurntableConfig, session: LinkSession, cell: str, *,
                 source: TurntableSource | None = None) -> None:
        self.config = config
        self.session = session
        self.cell = keys.validate_name(cell, "cell")
        self.source = source if source is not None else config.make_source()
        self.published = 0
        self.stale_reason = "not started"
        self._worker = Worker(f"turntable-node-{self.cell}", self._run)
        self._pub: Any = None

    def start(self) -> Self:
        if self._worker.running:
            return self
        self._pub = self.session.publisher(keys.turntable_state(self.cell), STATE_QOS)
        try:
            self.source.connect()
        except BaseException:
            self.session.undeclare(self._pub)
            raise
        self._worker.start()
        logger.info("turntable node %s: publishing %s at %g Hz from %s", self.cell,
                    keys.turntable_state(self.cell), self.config.publish_rate_hz,
                    type(self.source).__name__)
        return self

    def close(self) -> None:
        self._worker.stop()
        self.source.close()
        pub, self._pub = self._pub, None
        if pub is not None and self.session.is_open:
            self.session.undeclare(pub)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def publish_once(self) -> bool:
        """Publish the state now if the source is current (True), else note why not."""
        source = self.source
        reason = source.stale_reason()
        if reason != self.stale_reason:
            if reason:
                logger.warning("turntable node %s: not publishing: %s", self.cell, reason)
            else:
                logger.info("turntable node %s: source current again, publishing", self.cell)
            self.stale_reason = reason
        if reason:
            return False
        t = source.clock()
        try:
            angle = source.phase_at(t)
        except TurntableError:  # went stale in between: the next tick says so
            return False
        r = source.latest()
        assert r is not None
        self.published += 1
        self._pub.put(encode(TurntableState(seq=self.published, stamp_ns=round(t * 1e9),
                                            angle_rad=wrap_rad(angle),
                                            speed_rad_s=r.speed_rad_s)))
        return True

    def _run(self) -> None:
        period = 1.0 / self.config.publish_rate_hz
        next_t = time.monotonic()
        while not self._worker.stop_event.wait(max(0.0, next_t - time.monotonic())):
            try:
                self.publish_once()
            except Exception as exc:  # the node goes on; say why this state was lost
                logger.error("turntable node %s: publishing failed: %s: %s", self.cell,
                             type(exc).__name__, exc)
            next_t = max(next_t + period, time.monotonic())
