"""A CANopen CiA 402 drive as the turntable's source, through ``canopen``.

At :meth:`Cia402Drive.connect` (SDO, the slow path): the device type (0x1000) must be a
CiA 402 device; the TPDO1 communication (0x1800: COB-ID, event timer) and mapping (0x1A00)
are read back and must contain the position actual value (0x6064; the velocity actual
value 0x606C is used when mapped, else the speed comes from successive positions); the
position encoder resolution (0x608F) and gear ratio (0x6091) give the increments per table
revolution; the heartbeat producer time (0x1017) is written when the config asks for one
and read back. Then NMT start. The per-frame path decodes the TPDO with one
``struct.Struct`` compiled from the read-back mapping (dispatch on the COB-ID: canopen's
network subscriptions).

States (:attr:`Cia402Drive.nmt_state`, each change logged once): a boot-up frame (0x700 +
node id, data 0) means the drive was reset and is pre-operational: it is started again
(NMT start) and readings resume by themselves; until they do, and while the heartbeat is
missing for ``heartbeat_factor`` producer periods or no TPDO came for ``stale_periods``
event-timer periods, the source is stale. An EMCY frame (0x080 + node id) is logged with
its error code and makes the drive stale until its "error reset" (code 0x0000).

Object indices and meanings: CiA 402 (IEC 61800-7-201) as in python-canopen's
``canopen/profiles/p402.py``; NMT, heartbeat, EMCY, PDO: CiA 301.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.sdo.exceptions import SdoError

from drivers import resources
from drivers.cia301 import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    Cia301Network,
    NmtCommand,
    NmtEvent,
    NmtTracker,
    PdoCodec,
    decode_emcy,
)
from drivers.cia301.cob import (
    COB_ID_INVALID,
    DEVICE_TYPE_INDEX,
    HEARTBEAT_TIME_INDEX,
    TPDO_COMM_INDEX,
    TPDO_MAP_INDEX,
)
from drivers.cia301.nmt import nmt_state_name
from drivers.cia301.sdo import decode_int
from drivers.errors import Cia301Error, TurntableConfigError, TurntableError
from drivers.turntable.cia402 import (
    CIA402_PROFILE,
    EMULATED_DRIVE_EDS,
    ENCODER_RESOLUTION,
    GEAR_RATIO,
    MODES_DISPLAY,
    POSITION_ACTUAL,
    STATUSWORD,
    SW_FAULT,
    VELOCITY_ACTUAL,
)
from drivers.turntable.source import TurntableReading, TurntableSource, wrap_rad

__all__ = ["Cia402Drive", "DriveSettings"]

logger = logging.getLogger(__name__)

#: What the source reports before the drive's first heartbeat (or with none configured).
NMT_UNKNOWN = nmt_state_name(None)
NMT_OPERATIONAL = "operational"


@dataclass(frozen=True)
class DriveSettings:
    """The bus and the drive. ``interface``/``channel``/``bitrate``: python-can's (unset:
    python-can's own configuration). ``eds``: the drive's EDS (default the emulated
    drive's). ``zero_offset_rad``: the cell geometry's angle of the cup when the drive's
    position is 0. ``velocity_increments_per_unit``: increments per second in one unit of
    0x606C (1: the drive reports increments/s). ``heartbeat_ms``: written to 0x1017 at
    connect (None: the device's own). Stale after ``stale_periods`` event-timer periods
    without a TPDO, or ``heartbeat_factor`` producer periods without a heartbeat.
    ``send_nmt_start``: start the drive at connect and after its boot-up (False: only
    watch, as ``baxter-pour doctor`` does)."""

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    node_id: int = 5
    eds: Path = EMULATED_DRIVE_EDS
    zero_offset_rad: float = 0.0
    velocity_increments_per_unit: float = 1.0
    heartbeat_ms: int | None = None
    stale_periods: float = 10.0
    heartbeat_factor: float = 3.0
    sdo_timeout_s: float = 0.5
    send_nmt_start: bool = True
    bus_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise TurntableConfigError(f"node_id={self.node_id!r} must be 1..127 (CiA 301)")
        if not Path(self.eds).is_file():
            raise TurntableConfigError(f"eds={str(self.eds)!r}: no such file")
        for name in ("stale_periods", "heartbeat_factor", "sdo_timeout_s",
                     "velocity_increments_per_unit"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise TurntableConfigError(f"{name}={v!r} must be > 0")
        if self.heartbeat_ms is not None and not (
                isinstance(self.heartbeat_ms, int) and 0 < self.heartbeat_ms <= 0xFFFF):
            raise TurntableConfigError(f"heartbeat_ms={self.heartbeat_ms!r} must be 1..65535")
        if not math.isfinite(self.zero_offset_rad):
            raise TurntableConfigError(f"zero_offset_rad={self.zero_offset_rad!r} is not finite")

    def can_kwargs(self) -> dict[str, Any]:
        kw = {k: v for k, v in (("interface", self.interface), ("channel", self.channel),
                                ("bitrate", self.bitrate)) if v is not None}
        kw.update(self.bus_kwargs)
        return kw

    @property
    def where(self) -> str:
        return f"{self.interface or 'python-can default'}:{self.channel or ''} node {self.node_id}"


@dataclass(frozen=True)
class TpdoLayout:
    """TPDO1 as the drive reports it: COB-ID, event timer, and the compiled decoder with the
    positions of the position (and velocity) in its values."""

    cob_id: int
    event_timer_ms: int
    codec: PdoCodec
    position_at: int
    velocity_at: int | None


class Cia402Drive(TurntableSource):
    """The turntable on a CiA 402 drive (see the module doc); ``clock``: the readings'
    time line (default the wall clock). Its frames arrive on a
    :class:`~drivers.cia301.network.Cia301Network` receive thread: TPDO1, heartbeat and
    EMCY routed straight to their handlers, SDO answers to canopen."""

    def __init__(self, settings: DriveSettings, *, clock: Callable[[], float] = time.time
                 ) -> None:
        # The staleness bound is known once the event timer is read back.
        super().__init__(stale_after_s=1.0, clock=clock)
        self.settings = settings
        self.increments_per_rev = 0.0
        self.layout: TpdoLayout | None = None
        self.heartbeat_ms = 0
        self.frames = 0
        self.emcy: str = ""
        """The last EMCY fault not reset yet ("" = none)."""
        self._nmt = NmtTracker(settings.node_id, now_s=clock,
                               tolerance=settings.heartbeat_factor)
        self._bus: can.BusABC | None = None
        self._net: Cia301Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._latest: TurntableReading | None = None
        self._prev: tuple[float, int] | None = None
        self._lock = threading.Lock()

    @property
    def nmt_state(self) -> str:
        """The drive's NMT state from its heartbeats ("unknown" before the first)."""
        with self._lock:
            return nmt_state_name(self._nmt.state)

    @property
    def boot_ups(self) -> int:
        """Boot-up frames seen since connect."""
        with self._lock:
            return self._nmt.boots

    # -- connect -------------------------------------------------------------------------
    def connect(self) -> None:
        if self._net is not None:
            return
        s = self.settings
        try:
            self._bus = can.Bus(**s.can_kwargs())
        except (can.CanError, OSError, ValueError) as exc:
            raise TurntableError(f"cannot open CAN bus {s.where}: {exc}") from exc
        self._net = net = Cia301Network(self._bus, name=f"turntable-drive-{s.node_id}")
        resources.track(self, "turntable-drive", s.where)
        try:
            node = self._node = net.add_remote(s.node_id, str(s.eds))
            node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
            net.route(HEARTBEAT_BASE + s.node_id, self._on_heartbeat)
            net.route(EMCY_BASE + s.node_id, self._on_emcy)
            net.start_thread()
            self._configure(node)
            assert self.layout is not None
            net.route(self.layout.cob_id, self._on_tpdo)
            with self._lock:
                self._nmt.arm(self.heartbeat_ms / 1000.0)
            if s.send_nmt_start:
                self._start_node()
        except BaseException:
            self.close()
            raise
        logger.info("turntable drive %s: %.0f increments/rev, TPDO 0x%03X every %d ms, "
                    "heartbeat %d ms%s", s.where, self.increments_per_rev,
                    self.layout.cob_id, self.layout.event_timer_ms, self.heartbeat_ms,
                    "; NMT start sent" if s.send_nmt_start else "")

    def _start_node(self) -> None:
        """NMT start (CiA 301): the drive becomes operational and sends its TPDOs."""
        net = self._net
        if net is not None:
            net.send(NMT_COB_ID, bytes([NmtCommand.START, self.settings.node_id]))

    def _read(self, node: canopen.RemoteNode, index: int, sub: int = 0) -> int:
        try:
            return decode_int(node.object_dictionary, index, sub, node.sdo.upload(index, sub))
        except Cia301Error as exc:
            raise TurntableError(f"turntable drive {self.settings.where}: {exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise TurntableError(
                f"turntable drive {self.settings.where}: no SDO answer reading "
                f"0x{index:04X}:{sub} ({exc}); is it powered, on this bus, at this node "
                "id and bitrate?") from exc
        except canopen.SdoAbortedError as exc:
            raise TurntableError(f"turntable drive {self.settings.where}: reading "
                                 f"0x{index:04X}:{sub} aborted: {exc}") from exc

    def _configure(self, node: canopen.RemoteNode) -> None:
        s = self.settings
        device_type = self._read(node, DEVICE_TYPE_INDEX)
        if device_type & 0xFFFF != CIA402_PROFILE:
            raise TurntableError(f"turntable drive {s.where}: device type 0x{device_type:08X} "
                                 f"is not a CiA 402 drive (profile {device_type & 0xFFFF})")
        if s.heartbeat_ms is not None:
            try:
                node.sdo.download(HEARTBEAT_TIME_INDEX, 0, s.heartbeat_ms.to_bytes(2, "little"))
            except SdoError as exc:
                raise TurntableError(f"turntable drive {s.where}: writing heartbeat "
                                     f"{s.heartbeat_ms} ms (0x1017) failed: {exc}") from exc
        self.heartbeat_ms = self._read(node, HEARTBEAT_TIME_INDEX)
        if s.heartbeat_ms is not None and self.heartbeat_ms != s.heartbeat_ms:
            raise TurntableError(f"turntable drive {s.where}: heartbeat reads back "
                                 f"{self.heartbeat_ms} ms, {s.heartbeat_ms} ms written")
        increments = self._read(node, ENCODER_RESOLUTION, 1)
        motor_revs = self._read(node, ENCODER_RESOLUTION, 2)
        gear_motor = self._read(node, GEAR_RATIO, 1)
        gear_shaft = self._read(node, GEAR_RATIO, 2)
        if min(increments, motor_revs, gear_motor, gear_shaft) <= 0:
            raise TurntableError(
                f"turntable drive {s.where}: encoder resolution {increments}/{motor_revs} "
                f"(0x608F) and gear ratio {gear_motor}/{gear_shaft} (0x6091) must be > 0")
        self.increments_per_rev = increments / motor_revs * gear_motor / gear_shaft
        self.layout = self._read_layout(node)
        self.stale_after_s = s.stale_periods * self.layout.event_timer_ms / 1000.0
        status = self._read(node, STATUSWORD)
        mode = self._read(node, MODES_DISPLAY)
        if status & SW_FAULT:
            logger.warning("turntable drive %s: statusword 0x%04X has its fault bit set",
                           s.where, status)
        logger.info("turntable drive %s: device type 0x%08X, statusword 0x%04X, mode %d",
                    s.where, device_type, status, mode)

    def _read_layout(self, node: canopen.RemoteNode) -> TpdoLayout:
        s = self.settings
        cob = self._read(node, TPDO_COMM_INDEX, 1)
        if cob & COB_ID_INVALID:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 is off (COB-ID "
                                 f"0x{cob:08X} has bit 31 set)")
        timer_ms = self._read(node, TPDO_COMM_INDEX, 5)
        if timer_ms <= 0:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 event timer {timer_ms} ms: "
                                 "the source needs a periodic TPDO (0x1800 sub 5 > 0)")
        count = self._read(node, TPDO_MAP_INDEX, 0)
        values = [self._read(node, TPDO_MAP_INDEX, k) for k in range(1, count + 1)]
        try:
            codec = PdoCodec.from_mapping(node.object_dictionary, values)
        except Cia301Error as exc:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 mapping: {exc}") from exc
        pos_at = codec.position(POSITION_ACTUAL)
        if pos_at is None:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 does not map the position "
                                 f"actual value (0x6064): {codec!r}")
        return TpdoLayout(cob & 0x7FF, timer_ms, codec, pos_at,
                          codec.position(VELOCITY_ACTUAL))

    def close(self) -> None:
        net, bus, self._net, self._bus = self._net, self._bus, None, None
        if net is not None:
            net.close()
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as exc:
                logger.warning("turntable drive %s: closing the bus: %s", self.settings.where,
                               exc)
            resources.untrack(self)

    # -- frames (the network's receive thread) -------------------------------------------
    def _on_tpdo(self, msg: can.Message) -> None:
        layout = self.layout
        data = msg.data
        if layout is None or len(data) != layout.codec.size:
            logger.warning("turntable drive %s: TPDO of %d bytes, the mapping has %d",
                           self.settings.where, len(data), layout.codec.size if layout else 0)
            return
        values = layout.codec.decode(data)
        t = self.clock()
        counts = int(values[layout.position_at])
        per_rev = self.increments_per_rev
        angle = self.settings.zero_offset_rad + 2.0 * math.pi * (counts % per_rev) / per_rev
        if layout.velocity_at is not None:
            speed = (2.0 * math.pi * float(values[layout.velocity_at])
                     * self.settings.velocity_increments_per_unit / per_rev)
        else:
            prev, self._prev = self._prev, (t, counts)
            speed = (0.0 if prev is None or t <= prev[0]
                     else 2.0 * math.pi * (counts - prev[1]) / per_rev / (t - prev[0]))
        with self._lock:
            self.frames += 1
            self._latest = TurntableReading(self.frames, t, wrap_rad(angle), speed)

    def _on_heartbeat(self, msg: can.Message) -> None:
        try:
            with self._lock:
                old = nmt_state_name(self._nmt.state)
                event = self._nmt.on_frame(msg.data)
                state = nmt_state_name(self._nmt.state)
        except Cia301Error as exc:
            logger.warning("turntable drive %s: %s", self.settings.where, exc)
            return
        if event is None:
            return
        logger.log(logging.INFO if state == NMT_OPERATIONAL else logging.WARNING,
                   "turntable drive %s: NMT %s -> %s (%s)", self.settings.where, old, state,
                   event.value)
        if self.settings.send_nmt_start and (event is NmtEvent.BOOT_UP
                                             or state != NMT_OPERATIONAL):
            # Rebooted or reset: started again; the readings resume by themselves.
            logger.warning("turntable drive %s: restarting it (NMT start)", self.settings.where)
            self._start_node()

    def _on_emcy(self, msg: can.Message) -> None:
        try:
            fault = decode_emcy(msg.data, self.clock())
        except Cia301Error as exc:
            logger.warning("turntable drive %s: %s", self.settings.where, exc)
            return
        with self._lock:
            self.emcy = "" if fault.is_reset else str(fault)
        if fault.is_reset:
            logger.warning("turntable drive %s: EMCY error reset", self.settings.where)
        else:
            logger.error("turntable drive %s: %s", self.settings.where, fault)

    # -- the source ----------------------------------------------------------------------
    def latest(self) -> TurntableReading | None:
        with self._lock:
            return self._latest

    def stale_reason(self) -> str:
        with self._lock:
            lost = self._nmt.check() is not None or self._nmt.lost
            state, emcy = nmt_state_name(self._nmt.state), self.emcy
            silent_s, timeout_s = self._nmt.silent_s, self._nmt.timeout_s
        if emcy:
            return f"drive fault: {emcy} not reset"
        if lost:
            return (f"drive heartbeat lost (none for {silent_s:.3f} s > {timeout_s:g} s, "
                    f"producer time {self.heartbeat_ms} ms)")
        if state not in (NMT_OPERATIONAL, NMT_UNKNOWN):
            return f"drive {state} (not operational)"
        return super().stale_reason()
