"""The emulated turntable drive: one model (used by the tests and ``baxter-pour turntable
--emulate``), a CiA 402 drive on ``canopen``'s :class:`~canopen.LocalNode` serving the
drive's EDS (:data:`~drivers.turntable.cia402.EMULATED_DRIVE_EDS`) on a python-can bus.

It turns at ``speed_rad_s`` (the table's angle at any instant: :meth:`EmulatedDrive.
angle_rad`); while operational it sends TPDO1 (the mapping in its object dictionary,
0x1A00, packed with one compiled ``struct.Struct``) every event-timer period (0x1800 sub
5); its SDO server answers the live position and velocity; canopen's NMT slave follows the
master's commands and sends the heartbeat (0x1017). Faults to inject: :meth:`reboot`
(boot-up frame, pre-operational until started again), :meth:`go_silent` (no frame at all:
unplugged), :meth:`send_emcy`.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import can
import canopen
from canopen.nmt import NMT_STATES, NmtSlave
from canopen.sdo.exceptions import SdoError

from drivers import resources
from drivers.cia301 import EMCY_BASE, HEARTBEAT_BASE, Cia301Network, NmtCommand, NmtState, PdoCodec
from drivers.cia301.cob import HEARTBEAT_TIME_INDEX, TPDO_COMM_INDEX, TPDO_MAP_INDEX
from drivers.cia301.emcy import encode_emcy
from drivers.cia301.sdo import decode_int
from drivers.errors import Cia301Error, TurntableConfigError
from drivers.turntable.cia402 import (
    EMULATED_DRIVE_EDS,
    ENCODER_RESOLUTION,
    GEAR_RATIO,
    POSITION_ACTUAL,
    STATUSWORD,
    VELOCITY_ACTUAL,
)
from drivers.worker import Worker

__all__ = ["DriveModel", "EmulatedDrive"]

logger = logging.getLogger(__name__)

#: Statusword "operation enabled" (CiA 402: 0x0027).
_OPERATION_ENABLED = 0x0027
#: canopen's NMT state names → the state byte of the heartbeat (CiA 301).
_STATE_CODES = {name: code for code, name in NMT_STATES.items()}


class _Nmt(NmtSlave):
    """canopen's NMT slave without its own heartbeat timer (a python-can cyclic task per
    state change, whose thread outlives its stop): the emulator's thread sends the
    heartbeat, so that going silent and closing stop every frame at once."""

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        pass

    def stop_heartbeat(self) -> None:
        pass

    def update_heartbeat(self) -> None:
        pass


class _DriveNode(canopen.LocalNode):
    """A LocalNode whose NMT slave is :class:`_Nmt` (LocalNode registers its slave's
    0x1017 write handler in its constructor: that one is left out)."""

    def __init__(self, node_id: int, eds: str) -> None:
        super().__init__(node_id, eds)
        self.nmt = _Nmt(node_id, self)

    def add_write_callback(self, callback: Any) -> None:
        if getattr(callback, "__func__", None) is NmtSlave.on_write:
            return
        super().add_write_callback(callback)


@dataclass(frozen=True)
class DriveModel:
    """The emulated drive: its bus, node id, EDS, and the table's motion (``phase_rad``:
    its angle when started, ``speed_rad_s``)."""

    interface: str = "virtual"
    channel: str = "baxter-pour-turntable"
    node_id: int = 5
    eds: Path = EMULATED_DRIVE_EDS
    speed_rad_s: float = 0.3
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise TurntableConfigError(f"node_id={self.node_id!r} must be 1..127 (CiA 301)")
        if not (math.isfinite(self.speed_rad_s) and math.isfinite(self.phase_rad)):
            raise TurntableConfigError(f"speed_rad_s={self.speed_rad_s!r} and phase_rad="
                                       f"{self.phase_rad!r} must be finite")


class EmulatedDrive:
    """See the module doc. ``clock``: the model's time line (default the wall clock)."""

    def __init__(self, model: DriveModel, *, clock: Callable[[], float] = time.time) -> None:
        self.model = model
        self.clock = clock
        self.node = _DriveNode(model.node_id, str(model.eds))
        increments, motor_revs = self.read(ENCODER_RESOLUTION, 1), self.read(ENCODER_RESOLUTION, 2)
        gear_motor, gear_shaft = self.read(GEAR_RATIO, 1), self.read(GEAR_RATIO, 2)
        self.increments_per_rev = increments / motor_revs * gear_motor / gear_shaft
        self._t0 = clock()
        self._phase = model.phase_rad
        self._speed = model.speed_rad_s
        self.silent = False
        self.frames_sent = 0
        self._bus: can.BusABC | None = None
        self._network: Cia301Network | None = None
        self._worker = Worker(f"emulated-drive-{model.node_id}", self._run)
        self._stop = self._worker.stop_event
        self._lock = threading.Lock()
        self._codec: PdoCodec | None = None
        self._mapped: tuple[int, ...] = ()
        self._cob_id = 0
        self._period_s = 0.0
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)

    # -- the model -----------------------------------------------------------------------
    def angle_rad(self, t_s: float | None = None) -> float:
        """The table's angle at ``t_s`` (default now), rad, not wrapped."""
        t = self.clock() if t_s is None else t_s
        with self._lock:
            return self._phase + self._speed * (t - self._t0)

    def set_motion(self, phase_rad: float, speed_rad_s: float | None = None) -> None:
        """From now on the table is at ``phase_rad`` (and turns at ``speed_rad_s``)."""
        now = self.clock()
        with self._lock:
            self._t0, self._phase = now, phase_rad
            if speed_rad_s is not None:
                self._speed = speed_rad_s

    def position_counts(self, t_s: float | None = None) -> int:
        """Position actual value (0x6064): increments, INTEGER32 (wraps)."""
        c = round(self.angle_rad(t_s) / (2 * math.pi) * self.increments_per_rev)
        return (c + 2**31) % 2**32 - 2**31

    def velocity_counts(self) -> int:
        """Velocity actual value (0x606C): increments/s."""
        with self._lock:
            speed = self._speed
        return round(speed / (2 * math.pi) * self.increments_per_rev)

    def _value(self, index: int) -> int | None:
        if index == POSITION_ACTUAL:
            return self.position_counts()
        if index == VELOCITY_ACTUAL:
            return self.velocity_counts()
        if index == STATUSWORD:
            return _OPERATION_ENABLED
        return None

    def _on_read(self, index: int, subindex: int, od: Any, **_kw: Any) -> int | None:
        return self._value(index)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes, **_kw: Any) -> None:
        if index in (TPDO_COMM_INDEX, TPDO_MAP_INDEX):
            # The new value is stored after the callbacks: compile on the next tick.
            with self._lock:
                self._codec = None

    def read(self, index: int, sub: int = 0) -> int:
        """An integer object of the drive's own dictionary (as its SDO server answers)."""
        return decode_int(self.node.object_dictionary, index, sub,
                          self.node.get_data(index, sub))

    def _compile(self) -> None:
        """TPDO1 as its dictionary says now: the codec (compiled once per mapping), COB-ID
        and event timer."""
        count = self.read(TPDO_MAP_INDEX, 0)
        codec = PdoCodec.from_mapping(self.node.object_dictionary, [
            self.read(TPDO_MAP_INDEX, k) for k in range(1, count + 1)])
        self._codec, self._mapped = codec, tuple(e.index for e in codec.entries)
        self._cob_id = self.read(TPDO_COMM_INDEX, 1) & 0x7FF
        self._period_s = self.read(TPDO_COMM_INDEX, 5) / 1000.0

    # -- the bus -------------------------------------------------------------------------
    def start(self) -> Self:
        if self._network is not None:
            return self
        m = self.model
        self._bus = bus = can.Bus(interface=m.interface, channel=m.channel)
        self._network = network = Cia301Network(bus, name=f"emulated-drive-{m.node_id}")
        network.network.add_node(self.node)  # our LocalNode (its own NMT slave)
        resources.track(self, "emulated-turntable-drive", f"{m.interface}:{m.channel}")
        network.start_thread()  # the SDO server and NMT slave on its receive thread
        self._boot()
        self._worker.start()
        logger.info("emulated turntable drive node %d on %s:%s (%.3f rad/s)", m.node_id,
                    m.interface, m.channel, self._speed)
        return self

    def close(self) -> None:
        self._worker.stop()
        network, bus, self._network, self._bus = self._network, self._bus, None, None
        if network is not None:
            network.close()
        if bus is not None:
            bus.shutdown()
            resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _boot(self) -> None:
        """Power-up or reset: the boot-up frame, then pre-operational (heartbeat on)."""
        self.node.nmt.send_command(NmtCommand.RESET_NODE)
        self.node.nmt.send_command(NmtCommand.PRE_OPERATIONAL)

    def reboot(self) -> None:
        """A power cycle: boot-up frame, pre-operational until the master starts it."""
        logger.warning("emulated turntable drive node %d: rebooting", self.model.node_id)
        self.silent = False
        self._boot()

    def go_silent(self, silent: bool = True) -> None:
        """Unplugged (no TPDO, no heartbeat) or plugged in again."""
        logger.warning("emulated turntable drive node %d: %s", self.model.node_id,
                       "silent" if silent else "sending again")
        self.silent = silent

    def send_emcy(self, code: int, register: int = 0x01) -> None:
        """An EMCY frame (``code`` 0 = error reset)."""
        network = self._network
        if network is not None:
            network.send(EMCY_BASE + self.model.node_id, encode_emcy(code, register))

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def _run(self) -> None:
        next_tpdo = next_hb = time.monotonic()
        node_id = self.model.node_id
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                with self._lock:
                    fresh = self._codec is not None
                if not fresh:
                    self._compile()
                codec, mapped, period = self._codec, self._mapped, self._period_s
                network = self._network
                state = _STATE_CODES.get(self.node.nmt.state, 0)
                if network is None or codec is None or period <= 0:
                    self._stop.wait(0.1)
                    continue
                if now >= next_tpdo:
                    next_tpdo = max(next_tpdo + period, now)
                    if not self.silent and state == NmtState.OPERATIONAL:
                        network.send(self._cob_id, codec.encode(
                            *[self._value(i) or 0 for i in mapped]))
                        self.frames_sent += 1
                hb_s = self.read(HEARTBEAT_TIME_INDEX) / 1000.0
                if hb_s > 0 and now >= next_hb:
                    next_hb = max(next_hb + hb_s, now)
                    if not self.silent:
                        network.send(HEARTBEAT_BASE + node_id, bytes([state]))
                elif hb_s <= 0:
                    next_hb = now + 0.1
            except (can.CanError, SdoError, struct.error, Cia301Error) as exc:
                logger.error("emulated turntable drive node %d: %s", node_id, exc)
                self._stop.wait(0.1)
                continue
            self._stop.wait(max(0.0, min(next_tpdo, next_hb) - time.monotonic()))
