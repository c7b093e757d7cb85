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
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import can
import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo.exceptions import SdoError

from drivers import resources
from drivers.errors import TurntableConfigError, TurntableError
from drivers.turntable.source import TurntableReading, TurntableSource, wrap_rad

__all__ = ["EMULATED_DRIVE_EDS", "Cia402Drive", "DriveSettings", "NmtState", "decode_int"]

logger = logging.getLogger(__name__)

#: The emulated drive's object dictionary (drivers/turntable/eds/).
EMULATED_DRIVE_EDS = Path(__file__).resolve().parent / "eds" / "baxter-pour-turntable-drive.eds"

# CiA 402 objects (p402.py's indices) and CiA 301 communication objects.
DEVICE_TYPE = 0x1000
HEARTBEAT_PRODUCER = 0x1017
TPDO1_COMM = 0x1800
TPDO1_MAPPING = 0x1A00
STATUSWORD = 0x6041
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
ENCODER_RESOLUTION = 0x608F
GEAR_RATIO = 0x6091
#: 0x1000's low 16 bits: the device profile number.
CIA402_PROFILE = 402
#: CiA 301: COB-ID bases of EMCY, the TPDO1 default and NMT error control (heartbeat).
EMCY_BASE, HEARTBEAT_BASE = 0x080, 0x700
#: A COB-ID whose bit 31 is set is not valid (the PDO is off), CiA 301.
COB_ID_INVALID = 1 << 31
#: struct codes of the integer and float types a PDO may map (CiA 301 data types).
_STRUCT_CODES = {canopen.objectdictionary.INTEGER8: "b", canopen.objectdictionary.UNSIGNED8: "B",
                 canopen.objectdictionary.INTEGER16: "h",
                 canopen.objectdictionary.UNSIGNED16: "H",
                 canopen.objectdictionary.INTEGER32: "i",
                 canopen.objectdictionary.UNSIGNED32: "I",
                 canopen.objectdictionary.REAL32: "f"}
#: Statusword bit 3: fault (CiA 402).
SW_FAULT = 0x0008


class NmtState:
    """The drive's NMT states as the source reports them (CiA 301 heartbeat codes)."""

    UNKNOWN = "unknown"
    BOOT_UP = "boot-up"
    PRE_OPERATIONAL = "pre-operational"
    OPERATIONAL = "operational"
    STOPPED = "stopped"

    BY_CODE: ClassVar[dict[int, str]] = {0x00: BOOT_UP, 0x04: STOPPED, 0x05: OPERATIONAL,
                                         0x7F: PRE_OPERATIONAL}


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
    codec: struct.Struct
    position_at: int
    velocity_at: int | None


class Cia402Drive(TurntableSource):
    """The turntable on a CiA 402 drive (see the module doc); ``clock``: the readings'
    time line (default the wall clock)."""

    def __init__(self, settings: DriveSettings, *, clock: Callable[[], float] = time.time
                 ) -> None:
        # The staleness bound is known once the event timer is read back.
        super().__init__(stale_after_s=1.0, clock=clock)
        self.settings = settings
        self.nmt_state = NmtState.UNKNOWN
        self.increments_per_rev = 0.0
        self.layout: TpdoLayout | None = None
        self.heartbeat_ms = 0
        self.frames = 0
        self.boot_ups = 0
        self.emcy_code = 0
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._latest: TurntableReading | None = None
        self._heartbeat_t: float | None = None
        self._prev: tuple[float, int] | None = None
        self._lock = threading.Lock()

    # -- connect -------------------------------------------------------------------------
    def connect(self) -> None:
        if self._network is not None:
            return
        s = self.settings
        try:
            bus = can.Bus(**s.can_kwargs())
        except (can.CanError, OSError, ValueError) as exc:
            raise TurntableError(f"cannot open CAN bus {s.where}: {exc}") from exc
        network = canopen.Network(bus)
        node = canopen.RemoteNode(s.node_id, str(s.eds))
        node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
        network.add_node(node)
        self._network, self._node = network, node
        resources.track(self, "turntable-drive", s.where)
        try:
            network.connect()  # canopen's Notifier thread on the given bus
            node.nmt.add_heartbeat_callback(self._on_nmt)
            network.subscribe(EMCY_BASE + s.node_id, self._on_emcy)
            self._configure(node)
            assert self.layout is not None
            network.subscribe(self.layout.cob_id, self._on_tpdo)
            if s.send_nmt_start:
                node.nmt.send_command(0x01)  # NMT start (CiA 301): operational
        except BaseException:
            self.close()
            raise
        logger.info("turntable drive %s: %.0f increments/rev, TPDO 0x%03X every %d ms, "
                    "heartbeat %d ms%s", s.where, self.increments_per_rev,
                    self.layout.cob_id, self.layout.event_timer_ms, self.heartbeat_ms,
                    "; NMT start sent" if s.send_nmt_start else "")

    def _read(self, node: canopen.RemoteNode, index: int, sub: int = 0) -> int:
        try:
            return decode_int(node.object_dictionary, index, sub, node.sdo.upload(index, sub))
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
        device_type = self._read(node, DEVICE_TYPE)
        if device_type & 0xFFFF != CIA402_PROFILE:
            raise TurntableError(f"turntable drive {s.where}: device type 0x{device_type:08X} "
                                 f"is not a CiA 402 drive (profile {device_type & 0xFFFF})")
        if s.heartbeat_ms is not None:
            try:
                node.sdo.download(HEARTBEAT_PRODUCER, 0, s.heartbeat_ms.to_bytes(2, "little"))
            except SdoError as exc:
                raise TurntableError(f"turntable drive {s.where}: writing heartbeat "
                                     f"{s.heartbeat_ms} ms (0x1017) failed: {exc}") from exc
        self.heartbeat_ms = self._read(node, HEARTBEAT_PRODUCER)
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
        cob = self._read(node, TPDO1_COMM, 1)
        if cob & COB_ID_INVALID:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 is off (COB-ID "
                                 f"0x{cob:08X} has bit 31 set)")
        timer_ms = self._read(node, TPDO1_COMM, 5)
        if timer_ms <= 0:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 event timer {timer_ms} ms: "
                                 "the source needs a periodic TPDO (0x1800 sub 5 > 0)")
        count = self._read(node, TPDO1_MAPPING, 0)
        fmt, pos_at, vel_at = "<", None, None
        for k in range(1, count + 1):
            entry = self._read(node, TPDO1_MAPPING, k)
            index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            obj = node.object_dictionary.get_variable(index, sub)
            code = (_STRUCT_CODES.get(obj.data_type) if obj is not None
                    and obj.data_type is not None else None)
            if obj is None or code is None or struct.calcsize("<" + code) * 8 != bits:
                raise TurntableError(f"turntable drive {s.where}: TPDO1 maps 0x{index:04X}:"
                                     f"{sub} ({bits} bits), not a number of its EDS")
            if index == POSITION_ACTUAL:
                pos_at = k - 1
            elif index == VELOCITY_ACTUAL:
                vel_at = k - 1
            fmt += code
        if pos_at is None:
            raise TurntableError(f"turntable drive {s.where}: TPDO1 does not map the position "
                                 "actual value (0x6064)")
        return TpdoLayout(cob & 0x7FF, timer_ms, struct.Struct(fmt), pos_at, vel_at)

    def close(self) -> None:
        network, self._network = self._network, None
        if network is not None:
            try:
                network.disconnect()
            except (can.CanError, OSError) as exc:
                logger.warning("turntable drive %s: closing the bus: %s", self.settings.where,
                               exc)
            resources.untrack(self)

    # -- frames (canopen's notifier thread) ----------------------------------------------
    def _on_tpdo(self, _can_id: int, data: bytearray, _timestamp: float) -> None:
        layout = self.layout
        if layout is None or len(data) != layout.codec.size:
            logger.warning("turntable drive %s: TPDO of %d bytes, the mapping has %d",
                           self.settings.where, len(data), layout.codec.size if layout else 0)
            return
        values = layout.codec.unpack(data)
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

    def _on_nmt(self, code: int) -> None:
        state = NmtState.BY_CODE.get(code, f"0x{code:02X}")
        with self._lock:
            self._heartbeat_t = self.clock()
            old, self.nmt_state = self.nmt_state, state
            if code == 0x00:
                self.boot_ups += 1
        if state == old:
            return
        logger.log(logging.INFO if state == NmtState.OPERATIONAL else logging.WARNING,
                   "turntable drive %s: NMT %s -> %s", self.settings.where, old, state)
        if (state in (NmtState.BOOT_UP, NmtState.PRE_OPERATIONAL) and self._node is not None
                and self.settings.send_nmt_start):
            # Rebooted or reset: started again; the readings resume by themselves.
            logger.warning("turntable drive %s: restarting it (NMT start)", self.settings.where)
            self._node.nmt.send_command(0x01)

    def _on_emcy(self, _can_id: int, data: bytearray, _timestamp: float) -> None:
        code = int.from_bytes(bytes(data[:2]), "little") if len(data) >= 2 else -1
        with self._lock:
            self.emcy_code = code
        if code == 0:
            logger.warning("turntable drive %s: EMCY error reset", self.settings.where)
        else:
            logger.error("turntable drive %s: EMCY 0x%04X (error register 0x%02X)",
                         self.settings.where, code, data[2] if len(data) > 2 else 0)

    # -- the source ----------------------------------------------------------------------
    def latest(self) -> TurntableReading | None:
        with self._lock:
            return self._latest

    def stale_reason(self) -> str:
        with self._lock:
            state, hb_t, emcy = self.nmt_state, self._heartbeat_t, self.emcy_code
        if emcy:
            return f"drive fault: EMCY 0x{emcy:04X} not reset"
        if state not in (NmtState.OPERATIONAL, NmtState.UNKNOWN):
            return f"drive {state} (not operational)"
        if self.heartbeat_ms > 0:
            limit = self.settings.heartbeat_factor * self.heartbeat_ms / 1000.0
            if hb_t is None or self.clock() - hb_t > limit:
                return (f"drive heartbeat lost (none for > {limit:g} s, producer time "
                        f"{self.heartbeat_ms} ms)")
        return super().stale_reason()


def decode_int(od: ObjectDictionary, index: int, sub: int, data: bytes) -> int:
    """An SDO value of an integer object of ``od`` (TurntableError if it is not one)."""
    var = od.get_variable(index, sub)
    value = var.decode_raw(data) if var is not None else None
    if not isinstance(value, int):
        raise TurntableError(f"0x{index:04X}:{sub} is not an integer object of the EDS "
                             f"(got {value!r})")
    return value
