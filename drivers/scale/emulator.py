"""The emulated CANopen weighing transmitter: the ONE model of the device, for the simulated
cell, the tests and the ``scale --emulate`` command.

It is a ``canopen.LocalNode`` serving the transmitter's EDS
(:data:`drivers.scale.eds.TRANSMITTER_EDS`, the contract with the driver) on a python-can
bus (``virtual`` in one process; ``socketcan`` on a local vcan for the opt-in test; nothing
leaves the host). ``canopen`` serves the object dictionary (SDO reads and writes, checked
against the EDS' types and access rights); this module adds what the device does. Each
device period (:meth:`EmulatedTransmitter.tick`) it averages the load samples of the
period (an integrating ADC), adds Gaussian noise, low-passes, judges motion, quantises,
applies zero and tare and, when operational, sends TPDO1. Two ways to drive it:

- on simulated time: the owner feeds samples (:meth:`~EmulatedTransmitter.add_sample`;
  ``sim.scale`` converts the MuJoCo force sensor's newtons) and calls ``tick(t_s)`` at
  every period (:attr:`~EmulatedTransmitter.period_s`, the TPDO1 event timer now) —
  readings, heartbeats and command handling are exactly in step with the sim's clock.
  ``canopen``'s SDO client blocks its caller for the answer, so a driver configuring the
  device over SDO in the same thread does it inside :meth:`background_service` (a thread
  serves the received frames meanwhile; no ticks);
- in real time (``real_time=True``): a background loop ticks every period on the
  monotonic clock, sends heartbeats and serves frames as they arrive; the owner sets the
  load (:meth:`~EmulatedTransmitter.set_load`) and injects faults.

Where each behaviour comes from — "PC6D" is DESIGN.md's "The CAN scale" (the Flintec PC6D's
CANopen manual), "CiA 301" the CANopen application layer (v4.2):

- NMT (CiA 301 §7.3.2): after every boot (open, :meth:`reboot`, NMT reset node) it sends
  the boot-up frame (``0x700 + node``, one byte 0x00) and is *pre-operational* — SDO
  answered, no PDO sent or obeyed — until an NMT start addressed to it (node 0 = all);
  stop → *stopped* (only NMT and node guarding answered). Reset node restores every object
  to its power-on value (the EDS default, or what :class:`TransmitterConfig` stored) and
  loses zero and tare; reset communication restores only 0x1000–0x1FFF (the tare stays).
  ``TransmitterConfig.autostart`` models a node configured to start itself (CiA 302's
  NMT start-up object 0x1F80), off by default. :meth:`go_pre_operational` is the device
  dropping to pre-operational on its own (CiA 301's error behaviour, 0x1029).
- heartbeat (CiA 301 §7.2.8.3.2): with 0x1017 > 0 a frame ``[state]`` every 0x1017 ms (on
  the tick's clock in sim mode; the real-time loop's in real time); 0 by default (PC6D).
  Node guarding (PC6D: its default error control): a remote frame on ``0x700 + node`` is
  answered with ``[toggle | state]``, the toggle bit alternating from 0 after each boot.
- TPDO1 (``0x1800``/``0x1A00``): whatever the mapping says NOW — by default the PC6D's
  8 bytes: INTEGER32 net weight in counts (``counts = grams * 10**0x2107``), UNSIGNED16
  status, UNSIGNED8 source channel, UNSIGNED8 zero byte (0: no sequence counter). A
  driver may remap it over SDO (CiA 301 §7.5.2.36: COB-ID invalid, sub0 = 0, entries,
  sub0 = n), e.g. to the REAL32 grams of 0x6403, or to the frame counter 0x2106 (an
  optional feature, ``frame_counter=True`` at power-on) instead of the zero byte. The layout
  is compiled into one :class:`struct.Struct` (cia301's ``PdoCodec``) when the mapping
  changes, never per frame.
  Transmission type 0xFE/0xFF: every event timer period (0x1800 sub5, ms; range
  :data:`PERIOD_RANGE_MS`); 1..240: on every n-th SYNC (``0x080``), the latest reading.
- status bits (PC6D): 0x0001 underload, 0x0002 overload, 0x0008 at zero, 0x0010 stable,
  0x0020 tare active, 0x0080 invalid (broken wire). At zero is judged on the *gross* weight
  (after zero, before tare), as the PC6D's zero bit is: within a quarter of a division
  (``zero_band_g``, the centre-of-zero band of OIML R 76-1, ±0.25 e).
- commands: RPDO1 ``[channel, command]`` on ``0x200 + node`` (PC6D: 0x02 set zero, 0x08 set
  tare, 0x04 clear tare), obeyed only when operational (CiA 301: PDOs); a command for
  another weighing channel than ``channel_number`` is not for this transmitter and is
  ignored. Or over SDO: 0x08 / 0x02 / 0x04 written to 0x2111 (this emulator's object), a
  refusal answered with SDO abort 0x08000022 ("data cannot be transferred because of the
  present device state", CiA 301 §7.2.4.3.17).
- a tare or zero is refused while the reading is unstable (PC6D: "a tare is refused while
  unstable"); also while faulted (overload, underload, invalid), where the gross weight it
  would store is not a weight. A refused RPDO command sends nothing back. Clear tare is
  always obeyed. ``drop_commands`` (a count, or True for all): a command that is received
  (listed in :attr:`commands`) and not obeyed, nothing acknowledged — a transmitter that
  lost it (an SDO tare request is then not answered either: the client times out).
- every tare, zero or clear it carries out — commanded on the bus or called directly (a
  button on the device: :meth:`set_tare`, ``set_zero``, ``clear_tare``) — is acknowledged
  with TPDO3 on ``0x380 + node`` (PC6D: "on every tare change"): INTEGER32 tare in counts,
  UNSIGNED16 status after the change, UNSIGNED8 channel, UNSIGNED8 tare-change counter
  (0x2105, wraps at 256, restarts at boot), when operational; the counter counts every
  change, so one made while it sent nothing shows as a skip.
- EMCY (CiA 301 §7.2.7, ``0x080 + node``, 8 bytes: error code, error register 0x1001,
  5 manufacturer bytes): :meth:`emcy` (e.g. :data:`EMCY_DEVICE_HARDWARE`,
  :data:`EMCY_BROKEN_WIRE`, :data:`EMCY_CAN_OVERRUN`) and :meth:`clear_emcy` (error code
  0x0000, "error reset or no error"), not while stopped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import operator
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from pathlib import Path
from typing import Any, Literal, NoReturn, Self

import can
import canopen
import numpy as np
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from drivers import resources
from drivers.cia301.cob import COB_ID_INVALID, HEARTBEAT_BASE, NMT_COB_ID, SYNC_COB_ID
from drivers.cia301.codec import MAX_PDO_BITS, PdoCodec
from drivers.cia301.emcy import encode_emcy
from drivers.cia301.frame import CanFrame
from drivers.errors import Cia301Error, ScaleConfigError, ScaleError
from drivers.scale.driver import ScaleConfig
from drivers.scale.eds import SCALE_OBJECTS, TRANSMITTER_EDS, check_eds
from drivers.scale.profile import ScaleProfile
from drivers.worker import Worker

__all__ = [
    "EMCY_BROKEN_WIRE",
    "EMCY_CAN_OVERRUN",
    "EMCY_DEVICE_HARDWARE",
    "PERIOD_RANGE_MS",
    "Command",
    "EmulatedTransmitter",
    "NmtState",
    "ScaleReading",
    "Status",
    "TransmitterConfig",
]

logger = logging.getLogger(__name__)

#: The interfaces an emulated transmitter may use: both stay on this host.
INTERFACES = ("virtual", "socketcan")
#: The TPDO1 event timer's range, ms (1 Hz .. 100 Hz: DESIGN.md's device rates go to
#: 100 Hz; slower is any lab's choice).
PERIOD_RANGE_MS = (10, 1000)
#: Weight decimals 0x2107 accepted (counts = grams * 10**decimals; 6 still fits 2 kg in an
#: INTEGER32).
DECIMALS_RANGE = (0, 6)
#: Underload below this fraction of the capacity under zero (gross).
_UNDERLOAD_FRACTION = 0.02
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1

# CiA 301 numbers this device uses (§7.2.8.3.2 error control, §7.2.4.3.17 SDO abort
# codes; the pre-defined connection set's COB-IDs are drivers.cia301.cob's). The PDO
# COB-IDs come from the EDS.
GUARD_TOGGLE = 0x80
_SDO_INITIATE_DOWNLOAD = 0x20  # the client command specifier 1, in bits 5..7
ABORT_VALUE_RANGE = 0x06090030
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_DEVICE_STATE = 0x08000022
#: The objects the emulator serves with behaviour of its own: an EDS it serves has them.
EMULATED_OBJECTS = (*SCALE_OBJECTS, *((i, 0) for i in (
    0x1001, 0x1017, 0x2100, 0x2101, 0x2102, 0x2103, 0x2104, 0x2105, 0x2106, 0x2107, 0x2111,
    0x6403)), (0x1400, 1), (0x1800, 5), (0x1802, 1), (0x1A02, 0))

# The transmitter's objects (drivers/scale/eds/baxter-pour-transmitter.eds).
OD_HEARTBEAT = 0x1017
OD_TPDO1_COMM = 0x1800
OD_TPDO3_COMM = 0x1802
OD_TPDO1_MAP = 0x1A00
OD_TPDO3_MAP = 0x1A02
OD_RPDO1_COMM = 0x1400
OD_NET_COUNTS = 0x2100
OD_STATUS = 0x2101
OD_CHANNEL = 0x2102
OD_ZERO_BYTE = 0x2103
OD_TARE_COUNTS = 0x2104
OD_TARE_COUNTER = 0x2105
OD_FRAME_COUNTER = 0x2106
OD_DECIMALS = 0x2107
OD_TARE_COMMAND = 0x2111
OD_NET_REAL32 = 0x6403
OD_ERROR_REGISTER = 0x1001

#: CiA 301 EMCY error codes the emulator is asked for (§7.2.7.1 table 21; 0xFF01 is in the
#: manufacturer-specific range: the load cell's broken wire).
EMCY_DEVICE_HARDWARE = 0x5000
EMCY_BROKEN_WIRE = 0xFF01
EMCY_CAN_OVERRUN = 0x8110
#: Error register 0x1001 bits (CiA 301 §7.5.2.2): generic, communication, manufacturer.
_ERR_GENERIC, _ERR_COMMUNICATION, _ERR_MANUFACTURER = 0x01, 0x10, 0x80


class NmtState(IntEnum):
    """The NMT states this node reports (CiA 301 §7.2.8.3.2, the heartbeat's byte)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class Command(IntEnum):
    """The command byte of RPDO1 / the value written to 0x2111 (PC6D)."""

    SET_ZERO = 0x02
    CLEAR_TARE = 0x04
    SET_TARE = 0x08


class Status(IntFlag):
    """The status word's bits (PC6D)."""

    UNDERLOAD = 0x0001
    OVERLOAD = 0x0002
    AT_ZERO = 0x0008
    STABLE = 0x0010
    TARE_ACTIVE = 0x0020
    INVALID = 0x0080


# The same bits as plain ints: the status word is built once per frame.
_UNDERLOAD, _OVERLOAD, _AT_ZERO, _STABLE, _TARE_ACTIVE, _INVALID = (
    int(b) for b in (Status.UNDERLOAD, Status.OVERLOAD, Status.AT_ZERO, Status.STABLE,
                     Status.TARE_ACTIVE, Status.INVALID))

#: NMT command specifier → new state (CiA 301 §7.2.8.3.1); the two resets boot.
_NMT_START, _NMT_STOP, _NMT_PRE_OP, _NMT_RESET_NODE, _NMT_RESET_COMM = (
    0x01, 0x02, 0x80, 0x81, 0x82)

#: Where each mappable object's current value sits in the emulator's value table: a
#: TPDO's layout becomes ``operator.itemgetter`` of these slots plus one ``PdoCodec``.
_SLOTS = {(OD_NET_COUNTS, 0): 0, (OD_STATUS, 0): 1, (OD_CHANNEL, 0): 2,
          (OD_ZERO_BYTE, 0): 3, (OD_TARE_COUNTS, 0): 4, (OD_TARE_COUNTER, 0): 5,
          (OD_FRAME_COUNTER, 0): 6, (OD_NET_REAL32, 0): 7}


def _check(name: str, value: float, *, positive: bool) -> None:
    if (not isinstance(value, int | float) or not math.isfinite(value)
            or value < 0 or (positive and value == 0)):
        bound = "> 0" if positive else ">= 0"
        raise ScaleConfigError(f"{name}={value!r} must be a finite number {bound}")


def _int_in(name: str, value: object, lo: int, hi: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise ScaleConfigError(f"{name}={value!r} must be an integer in {lo}..{hi}")


@dataclass(frozen=True)
class TransmitterConfig:
    """The emulated transmitter: its signal chain, its CANopen identity and its bus.

    Per period (``1 / rate_hz``, stored as the TPDO1 event timer, whole ms): the mean of
    the load samples → + Gaussian noise of ``noise_std_g`` → first-order low-pass
    (``filter_time_constant_s``, 0 = none) → stable while the filtered value stayed within
    ``stable_band_g`` for ``stable_window_s`` → quantised to ``resolution_g`` → minus zero
    and tare. Overload above ``capacity_g`` (gross). ``node_id``: its CANopen node id;
    ``eds``: its object dictionary; ``decimals``: 0x2107 at power-on; ``frame_counter``:
    TPDO1 maps the frame counter 0x2106 instead of the zero byte at power-on;
    ``heartbeat_ms``: 0x1017 at power-on (the PC6D's 0). ``interface``/``can_channel``:
    python-can's (``interface=None`` sends nothing: the readings are still computed).
    ``tare_on_open``: the owner tares the empty platform once it is stable after opening
    (the simulated cell does). ``serve_max_frames``: the most received frames (of any id)
    one tick serves, so that a flood on the bus cannot hold up the period's frame (the
    rest is served at the next tick).
    """

    # The Flintec PC6D's default (its CANopen manual: communication cycle period 0x1006 =
    # 50 000 us, i.e. 20 Hz; DESIGN.md "The CAN scale"): the emulated device sends what a
    # real one does out of the box; a cell configured faster sets its own rate.
    rate_hz: float = 20.0
    noise_std_g: float = 0.05
    filter_time_constant_s: float = 0.05
    resolution_g: float = 0.1
    stable_window_s: float = 0.3
    stable_band_g: float = 0.5
    capacity_g: float = 3000.0
    node_id: int = 1
    eds: Path = TRANSMITTER_EDS
    decimals: int = 2
    frame_counter: bool = False
    heartbeat_ms: int = 0
    channel_number: int = 0
    interface: Literal["virtual", "socketcan"] | None = "virtual"
    can_channel: str = "baxter-pour-scale"
    autostart: bool = False
    tare_on_open: bool = True
    serve_max_frames: int = 10_000

    def __post_init__(self) -> None:
        _check("rate_hz", self.rate_hz, positive=True)
        lo, hi = PERIOD_RANGE_MS
        period_ms = 1000.0 / self.rate_hz
        if not lo <= period_ms <= hi:
            raise ScaleConfigError(
                f"rate_hz={self.rate_hz!r} is outside the device's {1000 / hi:g}–"
                f"{1000 / lo:g} Hz (event timer {lo}..{hi} ms)")
        if abs(period_ms - round(period_ms)) > 1e-6:
            raise ScaleConfigError(
                f"rate_hz={self.rate_hz!r}: its period {period_ms:g} ms is not a whole "
                "number of ms (the TPDO1 event timer is in ms)")
        for name in ("noise_std_g", "filter_time_constant_s"):
            _check(name, getattr(self, name), positive=False)
        for name in ("resolution_g", "stable_window_s", "stable_band_g", "capacity_g"):
            _check(name, getattr(self, name), positive=True)
        _int_in("serve_max_frames", self.serve_max_frames, 1, 10**9)
        _int_in("channel_number", self.channel_number, 0, 0xFF)
        _int_in("node_id", self.node_id, 1, 127)
        _int_in("decimals", self.decimals, *DECIMALS_RANGE)
        _int_in("heartbeat_ms", self.heartbeat_ms, 0, 0xFFFF)
        if self.interface is not None and self.interface not in INTERFACES:
            raise ScaleConfigError(
                f"interface={self.interface!r} must be one of {INTERFACES} or None "
                "(an emulated transmitter stays on this host)")
        check_eds(self.eds, EMULATED_OBJECTS)

    @classmethod
    def exact(cls, **overrides: Any) -> Self:
        """A transmitter without noise, filter or coarse quantisation (one count): every
        frame carries the load exactly (tests, ``scale --emulate``)."""
        decimals = overrides.get("decimals", cls.decimals)
        ideal = cls(noise_std_g=0.0, filter_time_constant_s=0.0,
                    resolution_g=10.0 ** -decimals, decimals=decimals)
        return dataclasses.replace(ideal, **overrides)

    @property
    def period_s(self) -> float:
        return round(1000.0 / self.rate_hz) / 1000.0

    @property
    def counts_per_gram(self) -> float:
        return 10.0 ** self.decimals

    @property
    def profile(self) -> ScaleProfile:
        """The driver's profile for reading this transmitter (its node): the reader's
        side, derived here, not used by the emulator. The scaling is the device's own
        (0x2107, read by the driver over SDO)."""
        return ScaleProfile(node_id=self.node_id)

    def driver_config(self, **overrides: Any) -> ScaleConfig:
        """The driver's config for reading this transmitter: its bus, node, scaling and
        frame period, derived here so that neither side states them twice."""
        if self.interface is None:
            raise ScaleConfigError("interface=None: this transmitter sends on no bus")
        derived = ScaleConfig(interface=self.interface, channel=self.can_channel,
                              profile=self.profile, period_s=self.period_s,
                              eds=self.eds, frame_counter=self.frame_counter)
        return dataclasses.replace(derived, **overrides)

    @property
    def zero_band_g(self) -> float:
        """|gross| within this is "at zero": a quarter of a division."""
        return 0.25 * self.resolution_g


@dataclass(frozen=True)
class ScaleReading:
    """One device sample. ``net_g`` is what the frame carries (net of zero and tare,
    quantised); ``gross_g`` is after zero, before tare; ``true_g`` is the noiseless,
    unfiltered mean of the load samples over the period (gross, for tests); ``seq`` the
    frame counter 0x2106 of its frame."""

    t_s: float
    net_g: float
    gross_g: float
    true_g: float
    stable: bool
    tare_active: bool
    overload: bool
    underload: bool
    at_zero: bool
    seq: int
    status: int


class _Layout:
    """A TPDO's mapping compiled once (by cia301's :class:`~drivers.cia301.PdoCodec`,
    shared infrastructure, not the driver's code): ``pack(*get(values))`` is the frame's
    data. A mapping this device cannot send is an SDO abort (CiA 301 §7.2.4.3.17)."""

    __slots__ = ("entries", "get", "pack")

    def __init__(self, od: canopen.ObjectDictionary, entries: list[int]) -> None:
        slots, bits = [], 0
        for entry in entries:
            index, sub, length = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            var = od.get_variable(index, sub)
            if (var is None or not var.pdo_mappable or (index, sub) not in _SLOTS
                    or length != len(var)):
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            bits += length
            slots.append(_SLOTS[(index, sub)])
        if bits > MAX_PDO_BITS:
            raise SdoAbortedError(ABORT_PDO_TOO_LONG)
        try:
            codec = PdoCodec.from_mapping(od, entries)
        except Cia301Error as exc:  # a type the codec cannot lay out
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from exc
        self.entries = tuple(entries)
        # Bound ``Struct.pack`` itself for the byte-wide types this device maps: the same
        # per-tick cost as a Struct of its own.
        self.pack = codec.encode
        self.get: Callable[[list[Any]], tuple[Any, ...]]
        if len(slots) == 1:
            slot = slots[0]
            self.get = lambda v: (v[slot],)
        else:
            self.get = operator.itemgetter(*slots) if slots else (lambda v: ())


class EmulatedTransmitter:
    """The emulated weighing transmitter (see the module doc).

    ``rng``: the noise stream (default: a fixed seed). ``real_time``: tick on the
    monotonic clock in a background loop from :meth:`open` to :meth:`close`.
    """

    def __init__(self, config: TransmitterConfig, rng: np.random.Generator | None = None,
                 *, real_time: bool = False) -> None:
        self.config = config
        self.node_id = config.node_id
        self.real_time = real_time
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._bus: can.BusABC | None = None
        self._lock = threading.RLock()
        self._operational = threading.Event()
        self._nmt = NmtState.BOOT_UP
        self._send_now = False
        self._worker = Worker(f"emulated-scale-{config.can_channel}", self._run)
        self._service = Worker(f"emulated-scale-sdo-{config.can_channel}", self._serve_loop)
        self.node = canopen.LocalNode(config.node_id, str(config.eds))
        self.network = canopen.Network()
        self.network.add_node(self.node)
        # The node's NMT and SDO services are this module's (state machine, boot-up,
        # heartbeat on the tick's clock); canopen's answers the SDO protocol itself.
        self.network.unsubscribe(NMT_COB_ID, self.node.nmt.on_command)
        self.network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.network.subscribe(NMT_COB_ID, self._on_nmt)
        self.network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.network.subscribe(SYNC_COB_ID, self._on_sync)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self._pending_apply: int | None = None
        """The object an SDO write in progress changed (applied after canopen stores it)."""
        self.heartbeat_cob_id = HEARTBEAT_BASE + config.node_id
        self.emcy_cob_id = self.node.emcy.cob_id
        self.reset_inputs()
        self._boot(full=True)

    # -- object dictionary ---------------------------------------------------------------
    def _od_default(self, index: int, sub: int = 0) -> Any:
        var = self.node.object_dictionary.get_variable(index, sub)
        assert var is not None, f"0x{index:04X}sub{sub} missing from {self.config.eds}"
        return var.default

    def _store(self, index: int, sub: int, value: int) -> None:
        var = self.node.object_dictionary.get_variable(index, sub)
        assert var is not None
        self.node.data_store.setdefault(index, {})[sub] = var.encode_raw(value)

    def value(self, index: int, sub: int = 0) -> Any:
        """Object ``index``/``sub`` as an SDO read would answer it now."""
        var = self.node.object_dictionary.get_variable(index, sub)
        assert var is not None
        return var.decode_raw(self.node.get_data(index, sub))

    def _power_on_values(self, *, communication_only: bool) -> None:
        """Every object at its power-on value: the EDS default, or the config's."""
        store = self.node.data_store
        for index in list(store):
            if not communication_only or index < 0x2000:
                del store[index]
        c = self.config
        self._store(OD_TPDO1_COMM, 5, round(1000.0 / c.rate_hz))
        self._store(OD_HEARTBEAT, 0, c.heartbeat_ms)
        if c.frame_counter:
            self._store(OD_TPDO1_MAP, 4, (OD_FRAME_COUNTER << 16) | 8)
        if not communication_only:
            self._store(OD_DECIMALS, 0, c.decimals)
        self._apply_communication()

    def _apply_communication(self) -> None:
        """The cached copies of the communication objects (read on the per-frame path)."""
        tpdo1 = self.value(OD_TPDO1_COMM, 1)
        self._tpdo1_cob_id = tpdo1 & 0x7FF
        self._tpdo1_valid = not tpdo1 & COB_ID_INVALID
        self._tpdo3_cob_id = self.value(OD_TPDO3_COMM, 1) & 0x7FF
        self._command_cob_id = self.value(OD_RPDO1_COMM, 1) & 0x7FF
        self._transmission = self.value(OD_TPDO1_COMM, 2)
        self._set_period_ms(self.value(OD_TPDO1_COMM, 5))
        self._heartbeat_ms = self.value(OD_HEARTBEAT, 0)
        self._next_heartbeat_s: float | None = None
        self._counts_per_gram = 10.0 ** self.value(OD_DECIMALS, 0)
        self._tpdo1 = self._layout(OD_TPDO1_MAP)
        self._tpdo3 = self._layout(OD_TPDO3_MAP)
        self._subscribe_pdos()

    def _subscribe_pdos(self) -> None:
        net = self.network
        for cob, cb in list(getattr(self, "_pdo_subs", ())):
            net.unsubscribe(cob, cb)
        self._pdo_subs = [(self._command_cob_id, self._on_command)]
        for cob, cb in self._pdo_subs:
            net.subscribe(cob, cb)

    def _mapping(self, index: int) -> list[int]:
        n = self.value(index, 0)
        return [self.value(index, sub) for sub in range(1, n + 1)]

    def _layout(self, index: int) -> _Layout:
        return _Layout(self.node.object_dictionary, self._mapping(index))

    def _set_period_ms(self, ms: int) -> None:
        self.period_s = ms / 1000.0
        """The device period now (the TPDO1 event timer), s: the owner ticks at it."""
        self._window = max(2, round(self.config.stable_window_s / self.period_s))
        old = getattr(self, "_history", None)
        self._history: deque[float] = deque(old or (), maxlen=self._window)

    def _on_read(self, *, index: int, subindex: int, od: ODVariable) -> Any:
        """The live objects, read over SDO: their values in the latest frame."""
        slot = _SLOTS.get((index, subindex))
        if slot is not None:
            return self._values[slot]
        if index == OD_ERROR_REGISTER:
            return self._error_register
        return None

    def _on_write(self, *, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """An SDO write (types and access already checked by canopen): refuse what the
        device would, apply what it changes. Raising SdoAbortedError answers the abort."""
        value = int.from_bytes(data, "little")  # every writable object here is unsigned
        if index == OD_TARE_COMMAND:
            self._sdo_command(value)
        elif index == OD_TPDO1_COMM and subindex == 2:
            if not (1 <= value <= 240 or value in (0xFE, 0xFF)):
                self._abort(ABORT_VALUE_RANGE, f"TPDO1 transmission type {value}")
        elif index == OD_TPDO1_COMM and subindex == 5:
            lo, hi = PERIOD_RANGE_MS
            if not lo <= value <= hi:
                self._abort(ABORT_VALUE_RANGE, f"TPDO1 event timer {value} ms (range "
                                               f"{lo}..{hi} ms)")
        elif index == OD_TPDO1_MAP and subindex == 0:
            if value:
                entries = [self.value(OD_TPDO1_MAP, s) for s in range(1, value + 1)]
                try:
                    _Layout(self.node.object_dictionary, entries)
                except SdoAbortedError as exc:
                    self._abort(exc.code, "TPDO1 mapping "
                                + ", ".join(f"0x{e:08X}" for e in entries))
        elif index == OD_TPDO1_MAP:
            if self.value(OD_TPDO1_MAP, 0):
                self._abort(ABORT_DEVICE_STATE, f"TPDO1 mapping entry {subindex} written "
                                                "while sub0 != 0 (CiA 301: set sub0 = 0 first)")
        elif index == OD_DECIMALS and not DECIMALS_RANGE[0] <= value <= DECIMALS_RANGE[1]:
            self._abort(ABORT_VALUE_RANGE, f"weight decimals {value}")
        elif index < 0x1000:
            return
        # canopen stores the value after the callbacks: apply it right after.
        self._pending_apply = index

    def _abort(self, code: int, what: str) -> NoReturn:
        logger.warning("emulated scale node %d: SDO write refused with abort 0x%08X: %s",
                       self.node_id, code, what)
        raise SdoAbortedError(code)

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._nmt == NmtState.STOPPED:
            return  # CiA 301: no SDO in stopped
        if (len(data) == 8 and data[0] & 0xE0 == _SDO_INITIATE_DOWNLOAD
                and data[1] | data[2] << 8 == OD_TARE_COMMAND and self._dropping()):
            # A lost tare request: received, neither obeyed nor answered.
            with contextlib.suppress(ValueError):
                self.commands.append(Command(data[4]))
            return
        self._pending_apply = None
        self.node.sdo.on_request(can_id, data, timestamp)
        if self._pending_apply is not None:
            if self._pending_apply < 0x2000 or self._pending_apply == OD_DECIMALS:
                logger.info("emulated scale node %d: 0x%04X written over SDO",
                            self.node_id, self._pending_apply)
                self._apply_communication()
            self._pending_apply = None

    # -- lifecycle -----------------------------------------------------------------------
    def reset_inputs(self) -> None:
        """The owner-set inputs and injected faults as a new transmitter has them (no load,
        motion judged from the signal, no fault, no command seen): what a reboot keeps
        (the load stays on the platform), and a new cell does not."""
        with self._lock:
            self.load_g = 0.0
            """The load when no samples arrive in a period (:meth:`set_load`), grams."""
            self._stable_override: bool | None = None
            self.overload = False
            self.underload = False
            self.invalid = False
            self.silent = False
            """True: send no frames at all (the driver must report STALE)."""
            self.skip_next = 0
            """Skip this many frame-counter values (seen only when 0x2106 is mapped)."""
            self.node_guarding = True
            """False: node-guarding requests go unanswered (no error control at all while
            the heartbeat is off)."""
            self.drop_commands: int | bool = 0
            """Command frames to receive and not obey (True: all of them)."""
            self.commands: list[Command] = []
            """Every command addressed to this transmitter, obeyed, refused or dropped."""

    def _boot(self, *, full: bool) -> None:
        """Power-up (``full``: reset node) or reset communication: objects at their
        power-on values, pre-operational, a boot-up frame."""
        if full:
            self._sample_sum = 0.0
            self._sample_n = 0
            self._filtered: float | None = None
            self._zero_g = 0.0
            self._tare_g = 0.0
            self._tare_active = False
            self.tare_changes = 0
            """Tares, zeros and clears carried out since the boot (TPDO3's counter)."""
            self._seq = 0
            self._error_register = 0
            self.reading: ScaleReading | None = None
            self.frames_sent = 0
            self.refused_commands = 0
            self.dropped_commands = 0
            self._values: list[Any] = [0, 0, self.config.channel_number, 0, 0, 0, 0, 0.0]
            self._flooded = False
            self.frames_served = 0
            """Frames received from the bus (any id, for this node or not) since the boot."""
            self._history = deque(maxlen=2)
        self._power_on_values(communication_only=not full)
        self._pending_apply = None
        self._sync_count = 0
        self._guard_toggle = 0
        self._set_nmt(NmtState.OPERATIONAL if self.config.autostart
                      else NmtState.PRE_OPERATIONAL)
        self.boots = getattr(self, "boots", -1) + 1
        """Boots since construction (power-ups and NMT resets)."""
        if self._bus is not None:
            self._send_raw(self.heartbeat_cob_id, bytes([NmtState.BOOT_UP]))

    def open(self) -> Self:
        """Open the CAN bus (if configured), announce the boot; real time: start ticking."""
        c = self.config
        if self._bus is None and c.interface is not None:
            try:
                bus = can.Bus(interface=c.interface, channel=c.can_channel,
                              receive_own_messages=False)
            except (can.CanError, OSError, ValueError) as exc:
                raise ScaleError(
                    f"cannot open the emulated scale's CAN bus interface={c.interface!r} "
                    f"channel={c.can_channel!r}: {exc}") from exc
            self._bus = bus
            self.network.bus = bus
            resources.track(bus, "can-bus", f"emulated scale {c.interface}:{c.can_channel}")
            self._send_raw(self.heartbeat_cob_id, bytes([NmtState.BOOT_UP]))
        if self.real_time and not self._worker.running:
            resources.track(self, "emulated-scale", c.can_channel)
            self._worker.start()
        return self

    def close(self) -> None:
        self._service.stop()
        self._worker.stop()
        resources.untrack(self)
        bus, self._bus = self._bus, None
        self.network.bus = None
        if bus is not None:
            try:
                bus.shutdown()
            finally:
                resources.untrack(bus)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def restart(self, rng: np.random.Generator | None = None) -> None:
        """Reboot (as if power-cycled) with noise stream ``rng``: frames waiting on the
        bus are dropped unserved (a rebooting node never sees them), then the power-up
        state and a boot-up frame; the driver has to start (and configure) it again."""
        with self._lock:
            while self._bus is not None and self._bus.recv(timeout=0.0) is not None:
                pass
            if rng is not None:
                self._rng = rng
            logger.info("emulated scale node %d: reboot (tare and SDO settings lost)",
                        self.node_id)
            self._boot(full=True)

    def restart_signal(self, rng: np.random.Generator | None = None) -> None:
        """A new weighing on a device that stays powered (a lab cell between pours: the
        cup emptied, the platform weighed afresh), with noise stream ``rng``: frames
        waiting on the bus are dropped unserved (as :meth:`restart` does), the signal
        chain starts over (pending samples, filter, motion window) and the tare is
        cleared, acknowledged as a clear-tare command is; the NMT state, every SDO
        setting, the zero and the counters stay. What a reboot adds to this is the
        driver's to handle (:meth:`restart`)."""
        with self._lock:
            while self._bus is not None and self._bus.recv(timeout=0.0) is not None:
                pass
            if rng is not None:
                self._rng = rng
            self._sample_sum = 0.0
            self._sample_n = 0
            self._filtered = None
            self._history.clear()
            if self._tare_active:
                self.clear_tare()

    def reboot(self) -> None:
        """A power cycle: boot-up frame, pre-operational, zero, tare and every SDO setting
        lost; the load and the injected faults stay (they are the world's)."""
        self.restart()

    def go_pre_operational(self) -> None:
        """The device drops to pre-operational on its own: no PDOs until a new NMT start."""
        with self._lock:
            logger.info("emulated scale node %d: pre-operational on its own", self.node_id)
            self._set_nmt(NmtState.PRE_OPERATIONAL)

    @contextlib.contextmanager
    def background_service(self) -> Iterator[None]:
        """While the block runs, a thread serves the frames this node receives (SDO,
        NMT, commands; no ticks): for a driver that configures the device over SDO in the
        thread that otherwise ticks it. Real time: the loop serves them anyway."""
        if self.real_time or self._bus is None or self._service.running:
            yield
            return
        self._service.start()
        try:
            yield
        finally:
            self._service.stop()

    def _serve_loop(self) -> None:
        stop = self._service.stop_event
        while not stop.is_set():
            bus = self._bus
            if bus is None:
                return
            msg = bus.recv(timeout=0.005)
            if msg is not None:
                with self._lock:
                    self.frames_served += 1
                    self._handle(msg)

    # -- NMT state -------------------------------------------------------------------------
    def _set_nmt(self, state: NmtState) -> None:
        started = state == NmtState.OPERATIONAL != self._nmt
        self._nmt = state
        if state == NmtState.OPERATIONAL:
            # Real time: the first TPDO1 goes out at once, the event timer runs from it
            # (as a device that transmits on entering operational).
            self._send_now = self._send_now or started
            self._operational.set()
        else:
            self._operational.clear()

    def wait_operational(self, timeout_s: float) -> bool:
        """Block until the node is NMT operational (True) or ``timeout_s`` passes: for an
        owner whose driver restarts the node from another thread."""
        return self._operational.wait(timeout_s)

    @property
    def profile(self) -> ScaleProfile:
        """The reader's profile at power-on (:attr:`TransmitterConfig.profile`)."""
        return self.config.profile

    @property
    def nmt_state(self) -> NmtState:
        return self._nmt

    @property
    def streaming(self) -> bool:
        """NMT operational: PDOs go out."""
        return self._nmt == NmtState.OPERATIONAL

    @streaming.setter
    def streaming(self, on: bool) -> None:
        self._set_nmt(NmtState.OPERATIONAL if on else NmtState.PRE_OPERATIONAL)

    # -- inputs --------------------------------------------------------------------------
    def add_sample(self, grams: float) -> None:
        """One ADC sample of the load on the platform (gross grams) within this period."""
        self._sample_sum += grams
        self._sample_n += 1

    def set_load(self, grams: float, *, stable: bool | None = True) -> None:
        """Hold the load at ``grams``. ``stable``: force the motion judgement (True: at
        rest, False: in motion); None: judge it from the signal."""
        with self._lock:
            self.load_g = grams
            self._stable_override = stable

    @property
    def stable(self) -> bool:
        """No motion: the filtered value stayed within the band over the window (or the
        owner's forced judgement, :meth:`set_load`)."""
        if self._stable_override is not None:
            return self._stable_override
        h = self._history
        return len(h) == h.maxlen and (max(h) - min(h)) <= self.config.stable_band_g

    @stable.setter
    def stable(self, value: bool) -> None:
        self._stable_override = value

    def set_heartbeat_ms(self, ms: int) -> None:
        """0x1017 as a local write (the device's own setting): 0 = off."""
        _int_in("heartbeat_ms", ms, 0, 0xFFFF)
        with self._lock:
            self._store(OD_HEARTBEAT, 0, ms)
            self._heartbeat_ms, self._next_heartbeat_s = ms, None

    # -- device behaviour ----------------------------------------------------------------
    def _quantise(self, grams: float) -> float:
        res = self.config.resolution_g
        return round(grams / res) * res

    def _gross(self) -> float:
        return (self._filtered if self._filtered is not None else 0.0) - self._zero_g

    def _faulted(self) -> str:
        gross = self._gross()
        if self.invalid:
            return "invalid"
        if self.overload or gross > self.config.capacity_g:
            return "overload"
        if self.underload or gross < -_UNDERLOAD_FRACTION * self.config.capacity_g:
            return "underload"
        return ""

    def _refusal(self) -> str:
        """Why a tare or zero is refused now ("" if it is not)."""
        if self._filtered is None:
            return "no reading yet"
        if not self.stable:
            return "unstable"
        return self._faulted()

    def _refused(self, what: str) -> bool:
        reason = self._refusal()
        if reason:
            self.refused_commands += 1
            logger.warning("emulated scale node %d: %s refused (%s)", self.node_id, what,
                           reason)
        return bool(reason)

    def set_zero(self) -> bool:
        """Zero at the present (gross) load, clearing the tare; refused while unstable."""
        with self._lock:
            if self._refused("set zero"):
                return False
            self._zero_g = self._gross() + self._zero_g
            self._tare_g, self._tare_active = 0.0, False
            self._acknowledge()
            return True

    def set_tare(self) -> bool:
        """Tare the present load (net reads 0 from now on); refused while unstable."""
        with self._lock:
            if self._refused("set tare"):
                return False
            self._tare_g, self._tare_active = self._gross(), True
            self._acknowledge()
            return True

    def clear_tare(self) -> bool:
        with self._lock:
            self._tare_g, self._tare_active = 0.0, False
            self._acknowledge()
            return True

    def _obey(self, command: Command) -> bool:
        if command == Command.SET_TARE:
            return self.set_tare()
        if command == Command.SET_ZERO:
            return self.set_zero()
        return self.clear_tare()

    def _status(self, *, stable: bool, fault: str = "", at_zero: bool = False) -> int:
        word = _STABLE if stable else 0
        if fault == "underload":
            word |= _UNDERLOAD
        elif fault == "overload":
            word |= _OVERLOAD
        if at_zero:
            word |= _AT_ZERO
        if self._tare_active:
            word |= _TARE_ACTIVE
        if self.invalid:
            word |= _INVALID
        return word

    def _counts(self, grams: float) -> int:
        if not math.isfinite(grams):
            return 0
        return max(_INT32_MIN, min(_INT32_MAX, round(grams * self._counts_per_gram)))

    def _acknowledge(self) -> None:
        """The tare changed: count it, and send TPDO3 when operational."""
        self.tare_changes += 1
        v = self._values
        v[4] = self._counts(self._quantise(self._tare_g))
        v[5] = self.tare_changes % 256
        v[1] = self._status(stable=self.stable)
        if self._bus is None or self._nmt != NmtState.OPERATIONAL or self.silent:
            return
        self._send_raw(self._tpdo3_cob_id, self._tpdo3.pack(*self._tpdo3.get(v)))

    # -- received frames -------------------------------------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        if cmd == _NMT_START:
            self._set_nmt(NmtState.OPERATIONAL)
        elif cmd == _NMT_STOP:
            self._set_nmt(NmtState.STOPPED)
        elif cmd == _NMT_PRE_OP:
            self._set_nmt(NmtState.PRE_OPERATIONAL)
        elif cmd == _NMT_RESET_NODE:
            logger.info("emulated scale node %d: NMT reset node", self.node_id)
            self._boot(full=True)
        elif cmd == _NMT_RESET_COMM:
            logger.info("emulated scale node %d: NMT reset communication", self.node_id)
            self._boot(full=False)

    def _on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._nmt != NmtState.OPERATIONAL or len(data) != 2:
            return
        channel, byte = data[0], data[1]
        if channel != self.config.channel_number:
            return
        try:
            command = Command(byte)
        except ValueError:
            logger.warning("emulated scale node %d: unknown command byte 0x%02X ignored",
                           self.node_id, byte)
            return
        self.commands.append(command)
        if self._dropping():
            return
        self._obey(command)

    def _dropping(self) -> bool:
        """The command now received is one to drop (``drop_commands``); counts it."""
        if self.drop_commands is not True and self.drop_commands <= 0:
            return False
        if self.drop_commands is not True:
            self.drop_commands -= 1
        self.dropped_commands += 1
        logger.warning("emulated scale node %d: a command dropped (fault injected)",
                       self.node_id)
        return True

    def _sdo_command(self, value: int) -> None:
        try:
            command = Command(value)
        except ValueError:
            self._abort(ABORT_VALUE_RANGE, f"tare command 0x{value:02X}")
        self.commands.append(command)
        if not self._obey(command):
            self._abort(ABORT_DEVICE_STATE, f"{command.name} ({self._refusal()})")

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        n = self._transmission
        if not 1 <= n <= 240 or self.reading is None:
            return
        self._sync_count += 1
        if self._sync_count >= n:
            self._sync_count = 0
            self._send_tpdo1()

    def _handle(self, msg: can.Message) -> None:
        """One received frame: to canopen's dispatch (our subscriptions above)."""
        if msg.is_remote_frame:
            if (msg.arbitration_id == self.heartbeat_cob_id and self._bus is not None
                    and self.node_guarding):
                self._send_raw(self.heartbeat_cob_id,
                               bytes([self._guard_toggle | self._nmt]))
                self._guard_toggle ^= GUARD_TOGGLE
            return
        if msg.is_error_frame:
            return
        self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)

    def _serve_bus(self) -> None:
        """Serve the frames waiting on the bus, at most ``serve_max_frames`` of them."""
        bus = self._bus
        if bus is None:
            return
        limit = self.config.serve_max_frames
        for _ in range(limit):
            msg = bus.recv(timeout=0.0)
            if msg is None:
                if self._flooded:
                    self._flooded = False
                    logger.info("emulated scale node %d: the bus is drained again",
                                self.node_id)
                return
            self.frames_served += 1
            self._handle(msg)
        if not self._flooded:  # one line per flood, not one per period
            self._flooded = True
            logger.warning("emulated scale node %d: serve_max_frames = %d frames served in "
                           "one period, the rest waits for the next (bus flooded)",
                           self.node_id, limit)

    # -- sent frames -----------------------------------------------------------------------
    def _send_raw(self, cob_id: int, data: bytes) -> None:
        self._send(CanFrame(arbitration_id=cob_id, is_extended_id=False, data=data))

    def _send(self, msg: can.Message) -> None:
        assert self._bus is not None
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            raise ScaleError(f"emulated scale could not send {msg!r}: {exc}") from exc

    def _send_tpdo1(self) -> None:
        if self._bus is not None and self._tpdo1_valid and self._tpdo1.entries:
            self._send(CanFrame(arbitration_id=self._tpdo1_cob_id, is_extended_id=False,
                                data=self._tpdo1.pack(*self._tpdo1.get(self._values))))
            self.frames_sent += 1

    def emcy(self, code: int, *, data: bytes = b"") -> None:
        """Send an EMCY with error ``code`` (the error register 0x1001 follows it)."""
        _int_in("code", code, 1, 0xFFFF)
        register = _ERR_GENERIC
        if code & 0xFF00 == 0x8100:
            register |= _ERR_COMMUNICATION
        elif code >= 0xFF00:
            register |= _ERR_MANUFACTURER
        with self._lock:
            self._error_register = register
            logger.warning("emulated scale node %d: EMCY 0x%04X (error register 0x%02X)",
                           self.node_id, code, register)
            self._send_emcy(code, register, data)

    def clear_emcy(self) -> None:
        """The fault cleared: EMCY 0x0000 (error reset), error register 0."""
        with self._lock:
            self._error_register = 0
            logger.info("emulated scale node %d: EMCY error reset", self.node_id)
            self._send_emcy(0, 0, b"")

    def _send_emcy(self, code: int, register: int, data: bytes) -> None:
        if self._bus is not None and self._nmt != NmtState.STOPPED:
            self._send_raw(self.emcy_cob_id, encode_emcy(code, register, data[:5]))

    def _heartbeat(self, t_s: float) -> None:
        ms = self._heartbeat_ms
        if not ms or self._bus is None:
            return
        nxt = self._next_heartbeat_s
        if nxt is None:
            self._next_heartbeat_s = t_s + ms / 1000.0
        elif t_s >= nxt - 1e-9:
            self._send_raw(self.heartbeat_cob_id, bytes([self._nmt]))
            nxt += ms / 1000.0
            self._next_heartbeat_s = nxt if nxt > t_s else t_s + ms / 1000.0

    # -- the period ------------------------------------------------------------------------
    def tick(self, t_s: float) -> ScaleReading:
        """One device period ended at time ``t_s``: sample, filter, serve the frames that
        arrived, send TPDO1 (when operational) and a due heartbeat; the period's reading."""
        return self._tick(t_s, serve=True)

    def _tick(self, t_s: float, *, serve: bool) -> ScaleReading:
        cfg = self.config
        with self._lock:
            if self._sample_n:
                true_g = self._sample_sum / self._sample_n
                self._sample_sum, self._sample_n = 0.0, 0
            else:
                true_g = self.load_g
            noisy = true_g + (self._rng.normal(0.0, cfg.noise_std_g)
                              if cfg.noise_std_g else 0.0)
            if self._filtered is None or cfg.filter_time_constant_s == 0.0:
                self._filtered = noisy
            else:
                alpha = self.period_s / (cfg.filter_time_constant_s + self.period_s)
                self._filtered += alpha * (noisy - self._filtered)
            self._history.append(self._filtered)
            if serve:
                self._serve_bus()
            reading = self._emit(t_s, true_g)
            if self._heartbeat_ms:
                self._heartbeat(t_s)
            return reading

    def _emit(self, t_s: float, true_g: float) -> ScaleReading:
        cfg = self.config
        raw_gross = self._gross()
        gross = self._quantise(raw_gross)
        net = self._quantise(gross - self._tare_g) if self._tare_active else gross
        fault = self._faulted()
        stable = self.stable
        at_zero = abs(raw_gross) <= cfg.zero_band_g
        status = self._status(stable=stable, fault=fault, at_zero=at_zero)
        reading = ScaleReading(
            t_s=t_s, net_g=net, gross_g=gross, true_g=true_g, stable=stable,
            tare_active=self._tare_active, overload=fault == "overload",
            underload=fault == "underload", at_zero=at_zero, seq=self._seq, status=status,
        )
        self.reading = reading
        v = self._values
        v[0] = self._counts(net)
        v[1] = status
        v[6] = self._seq
        v[7] = net if math.isfinite(net) else 0.0
        if self._nmt == NmtState.OPERATIONAL and not self.silent:
            if self._transmission >= 0xFE:
                self._send_tpdo1()
            self._seq = (self._seq + 1 + self.skip_next) % 256
            self.skip_next = 0
        return reading

    def _run(self) -> None:
        """Real time: serve frames as they arrive, tick at every period, send heartbeats
        when due. The frames are served here, one at a time with the deadline checked
        between them, so no bus load delays a tick by more than one frame's handling."""
        stop = self._worker.stop_event
        deadline = time.monotonic() + self.period_s
        while not stop.is_set():
            now = time.monotonic()
            if self._send_now:
                self._send_now = False
                deadline = now
            remaining = deadline - now
            if self._heartbeat_ms:
                with self._lock:
                    self._heartbeat(now)
                    if self._next_heartbeat_s is not None:
                        remaining = min(remaining, self._next_heartbeat_s - now)
            if remaining > 0.0:
                msg = self._bus.recv(timeout=remaining) if self._bus is not None else None
                if msg is not None:
                    with self._lock:
                        self.frames_served += 1
                        self._handle(msg)
                elif self._bus is None:
                    stop.wait(remaining)
                continue
            if now < deadline:
                continue
            deadline += self.period_s
            if deadline <= now:  # fell behind (a stall): the next period from now
                deadline = now + self.period_s
            try:
                self._tick(now, serve=False)
            except ScaleError as exc:
                logger.error("emulated scale node %d: %s", self.node_id, exc)
