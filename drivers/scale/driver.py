"""The CAN scale driver: a CANopen load-cell transmitter → :class:`WeightReading`.

The device is described by its EDS (``ScaleConfig.eds``; default the emulated
transmitter's, :mod:`drivers.scale.eds`) and driven through ``canopen``
(:mod:`drivers.cia301`):

- at connect, SDO configuration of what the lab asks for (TPDO1 mapping: net weight as
  INTEGER32 counts with decimals, or REAL32 grams, the status word, the channel and a
  zero byte or the optional frame counter; transmission type and event timer, or every
  n-th SYNC; producer heartbeat time; weight decimals), written only where the device
  differs, then read back — a mismatch is a :class:`~drivers.errors.ScaleConfigError`
  naming the object, the value wanted and the value read — then NMT start. With
  ``configure=False`` nothing is written: the layout is the EDS's default mapping (a
  device configured by its own tool);
- PDO frames are decoded from the mapping READ BACK, by a codec compiled once
  (:class:`~drivers.cia301.PdoCodec`, one ``struct`` unpack per frame);
- NMT state from boot-up and heartbeat frames: a boot-up (power cycle, replug) is
  reported as a ``not_operational`` reading (never a measurement), the tare identity moves
  on (the tare is lost), the device is configured again (from a helper thread: SDO
  blocks) and started; readings resume by themselves. Heartbeat loss (when
  ``heartbeat_ms`` is set) → STALE;
- EMCY → DEVICE_FAULT (code and text in ``detail``) until the device's error-reset EMCY.

Faults are explicit states (:class:`~drivers.link.messages.ScaleState`), never a silent
number: no frame for ``stale_periods`` periods → STALE; the transmitter's invalid /
overload / underload bits → INVALID / OVERLOAD / UNDERLOAD; a python-can ``CanError`` →
BUS_ERROR; a skipped frame counter → COUNTER_GAP (only when the mapping has the
optional counter object); a frame on the weight COB-ID that does not decode → INVALID.

Tare, zero and clear-tare cannot lie: a command is confirmed only by a FRESH reading (one
decoded after the command was sent) that is ok (stable) with its net within
``zero_band_g`` (tare, zero) or untared (clear), AND — where the device has a tare
acknowledge (TPDO3 in its EDS) — a new acknowledge saying so, else the tare bit going off
then on after the command. Where the EDS has the SDO tare command object the command is
an SDO write, and an SDO abort is a :class:`~drivers.errors.TareRefused` naming it; else
it is the RPDO command frame ``[channel, command]``.

The tare's identity: every reading carries ``tare_seq``, the number of tare changes the
driver has seen since it connected — every tare acknowledge (whoever asked for the change:
this driver, another node on the bus, a button on the device; a skip in the device's
tare-change counter counts the changes it stands for) and every boot-up of the
transmitter (a reboot loses the tare). A reader that compares ``tare_seq`` with the value
at its own tare knows whether a reading is still net of that tare.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Self

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoError

from drivers import resources
from drivers.cia301 import Cia301Network, EmcyFault, NmtEvent, NmtTracker, PdoCodec, decode_emcy
from drivers.cia301.cob import (
    COB_ID_INVALID,
    EMCY_BASE,
    HEARTBEAT_BASE,
    HEARTBEAT_TIME_INDEX,
    NMT_COB_ID,
    RPDO_COMM_INDEX,
    SDO_RX_BASE,
    SDO_TX_BASE,
    TPDO_COMM_INDEX,
    TPDO_MAP_INDEX,
    NmtCommand,
    NmtState,
    cob_id,
)
from drivers.cia301.sdo import SdoAnswer, download_answer, expedited_download
from drivers.errors import (
    Cia301Error,
    NotConnected,
    ScaleConfigError,
    ScaleError,
    TareRefused,
)
from drivers.link.messages import ScaleState, WeightReading
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.profile import DEFAULT_PROFILE, ScaleCommand, ScaleProfile
from drivers.worker import Worker

__all__ = ["PendingCommand", "ScaleConfig", "ScaleDriver", "ScaleLayout", "reading_state"]

logger = logging.getLogger(__name__)

#: States that are no fault: a scale in motion is as expected as a settled one.
_ROUTINE = frozenset({ScaleState.OK, ScaleState.UNSTABLE})
_ROUTINE_VALUES = frozenset({None, *(s.value for s in _ROUTINE)})

#: TPDO1 carries the weight, TPDO3 the tare acknowledge; RPDO1 the command frame.
_WEIGHT_TPDO, _TARE_TPDO, _COMMAND_RPDO = 0, 2, 0
#: Transmission type 0xFF: event-driven (with the event timer); 1..240: every n-th SYNC.
EVENT_DRIVEN = 0xFF
SYNC_MAX = 240
#: Sub-indices of a PDO communication record (CiA 301 §7.5.2.35).
_COB_SUB, _TRANS_SUB, _EVENT_SUB = 1, 2, 5
#: The 11-bit CAN id in a PDO COB-ID entry (bit 31, COB_ID_INVALID, turns the PDO off
#: while its mapping changes).
_COB_MASK = 0x7FF
WEIGHT_KINDS = ("counts", "real32")
MAX_DECIMALS = 9


@dataclass(frozen=True)
class ScaleConfig:
    """The bus, the transmitter and what the lab asks of it.

    ``interface``/``channel``/``bitrate``: python-can's; any left ``None`` is taken from
    python-can's own configuration (``~/.canrc``, ``can.ini``, ``CAN_INTERFACE``,
    ``CAN_CHANNEL``, ``CAN_BITRATE``…), since they go to ``can.Bus(**kwargs)`` only when
    set (on SocketCAN the bitrate is set with ``ip link``, not here). ``bus_kwargs``:
    further python-can arguments. ``eds``: the device's EDS/DCF file.

    ``period_s``: the transmitter's frame period (s), configured as its TPDO1 event timer
    (event-driven) — a reading is STALE after ``stale_periods`` periods without a frame;
    ``sync_every``: 0 = event-driven, 1..240 = a frame every n-th SYNC instead (the SYNC
    producer is the lab's; ``period_s`` is then the SYNC period times n).
    ``weight``: ``"counts"`` (INTEGER32, counts = grams * 10**decimals; ``decimals``: write
    this, None = keep the device's) or ``"real32"`` (grams). ``heartbeat_ms``: the producer
    heartbeat time to configure (0 = off, the PC6D's default); when set, its loss is
    STALE. ``frame_counter``: map the optional frame counter (off by default: real
    transmitters have none) and report gaps. ``configure``: False = write nothing, use the
    EDS's default mapping. ``sdo_timeout_s``: per SDO answer. ``sdo_tare``: tare through
    the SDO command object where the EDS has one. ``zero_band_g``: |net| a tare or zero
    must read back within. ``poll_max_frames``: the most frames (of any id) one
    :meth:`ScaleDriver.poll` receives, so that a flood on the bus cannot keep it from
    returning.
    """

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    profile: ScaleProfile = DEFAULT_PROFILE
    eds: str | Path = TRANSMITTER_EDS
    period_s: float = 0.05  # a PC6D's default (20 Hz)
    stale_periods: int = 3
    confirm_timeout_s: float = 1.0
    send_nmt_start: bool = True
    poll_max_frames: int = 10_000
    configure: bool = True
    weight: Literal["counts", "real32"] = "counts"
    decimals: int | None = None
    sync_every: int = 0
    heartbeat_ms: int = 0
    frame_counter: bool = False
    sdo_timeout_s: float = 0.3
    sdo_tare: bool = True
    zero_band_g: float = 0.5

    def __post_init__(self) -> None:
        def integer(name: str, lo: int, hi: int) -> None:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ScaleConfigError(f"{name}={value!r} must be an integer in {lo}..{hi}")

        integer("poll_max_frames", 1, 2**31)
        integer("stale_periods", 1, 1000)
        integer("sync_every", 0, SYNC_MAX)
        integer("heartbeat_ms", 0, 0xFFFF)
        if self.decimals is not None:
            integer("decimals", 0, MAX_DECIMALS)
        for name in ("period_s", "confirm_timeout_s", "sdo_timeout_s", "zero_band_g"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ScaleConfigError(f"{name}={value!r} must be a finite number > 0")
        if self.weight not in WEIGHT_KINDS:
            raise ScaleConfigError(f"weight={self.weight!r} is not one of {WEIGHT_KINDS}")
        if self.sync_every == 0 and not 1 <= self.event_timer_ms <= 0xFFFF:
            raise ScaleConfigError(f"period_s={self.period_s!r} is not an event timer of "
                                   "1..65535 ms")

    @property
    def event_timer_ms(self) -> int:
        """TPDO1's event timer for ``period_s`` (ms)."""
        return round(self.period_s * 1000)

    def can_kwargs(self) -> dict[str, Any]:
        kw = {k: v for k, v in (("interface", self.interface), ("channel", self.channel),
                                ("bitrate", self.bitrate)) if v is not None}
        kw.update(self.bus_kwargs)
        return kw


@dataclass(frozen=True)
class WeightFrame:
    """One decoded TPDO1 frame. ``raw``: the mapped weight value (counts, or REAL32
    grams); ``grams`` = raw / the layout's divisor (net when ``tare_active``); ``seq``: the
    frame counter where it is mapped, else -1; the flags are the status word's bits
    (:class:`~drivers.scale.profile.StatusBits`)."""

    raw: float
    grams: float
    status: int
    channel: int
    seq: int
    underload: bool
    overload: bool
    at_zero: bool
    stable: bool
    tare_active: bool
    invalid: bool
    cold_start: bool
    timestamp: float = 0.0
    """python-can's receive timestamp, seconds (``can.Message.timestamp``)."""


def reading_state(frame: WeightFrame, gap: int) -> tuple[ScaleState, str]:
    """The state of a decoded frame (faults first), and a detail string."""
    if frame.invalid:
        return ScaleState.INVALID, f"invalid bit set (status 0x{frame.status:04X})"
    if frame.overload:
        return ScaleState.OVERLOAD, f"overload bit set (status 0x{frame.status:04X})"
    if frame.underload:
        return ScaleState.UNDERLOAD, f"underload bit set (status 0x{frame.status:04X})"
    if gap:
        return ScaleState.COUNTER_GAP, f"{gap} frame(s) lost before counter {frame.seq}"
    if not frame.stable:
        return ScaleState.UNSTABLE, ""
    return ScaleState.OK, ""


@dataclass(frozen=True)
class ScaleLayout:
    """What the device's frames are, as read back (or as the EDS defaults say).

    ``weight``: TPDO1's codec and the positions of the weight, status, channel and frame
    counter in it (-1: not mapped); ``divisor``: raw weight / divisor = grams (10**decimals
    for counts, 1 for REAL32). ``tare``: TPDO3's codec (None: the device has no tare
    acknowledge) and its positions. ``command_cob_id``: RPDO1's.
    """

    weight_cob_id: int
    weight: PdoCodec
    weight_pos: int
    status_pos: int
    channel_pos: int
    counter_pos: int
    divisor: float
    command_cob_id: int
    tare_cob_id: int | None = None
    tare: PdoCodec | None = None
    tare_value_pos: int = -1
    tare_status_pos: int = -1
    tare_counter_pos: int = -1
    sdo_tare: bool = False

    @property
    def real32(self) -> bool:
        return self.weight.entries[self.weight_pos].is_float

    def describe(self) -> str:
        unit = "REAL32 grams" if self.real32 else f"counts / {self.divisor:g}"
        return (f"TPDO1 0x{self.weight_cob_id:03X} {self.weight!r} ({unit}), tare acknowledge "
                + ("none" if self.tare_cob_id is None else f"0x{self.tare_cob_id:03X}"))


class PendingCommand:
    """A tare, zero or clear-tare sent to the transmitter and not confirmed yet (made by
    :meth:`ScaleDriver.begin_tare`); see the module doc for what confirms it."""

    def __init__(self, driver: ScaleDriver, command: ScaleCommand) -> None:
        self._driver = driver
        self.command = command
        self._seq_before = driver._seq
        self._acks_before = driver._acks
        self._has_ack = driver._layout is not None and driver._layout.tare is not None
        self.refusal: TareRefused | None = None
        """Set when the device refused the command (an SDO abort)."""
        self.clearing = False
        """A tare on a device without a tare acknowledge while a tare is active: the
        driver clears it first, and sends the tare once a fresh reading is untared (the
        tare bit off, then on)."""

    def _acknowledged(self, reading: WeightReading, wanted_tare: bool | None) -> bool:
        """A new tare acknowledge with the wanted tare state (None: any), received before
        ``reading`` (so that the reading carries its tare identity), where the device has
        one; else (tare) the tare bit cleared and set again after the command."""
        d = self._driver
        if self._has_ack:
            ack = d._last_ack
            return (d._acks > self._acks_before and reading.seq > d._ack_reading_seq
                    and ack is not None and (wanted_tare is None or ack == wanted_tare))
        if self.command == ScaleCommand.SET_TARE:
            # the bit was off at the command (or since), and is on in this fresh reading
            return d._untared_seq >= self._seq_before
        return True

    def confirms(self, reading: WeightReading) -> bool:
        """``reading`` confirms the command (fresh, and as the module doc says)."""
        if self.refusal is not None or reading.seq <= self._seq_before:
            return False
        if self.clearing:
            if reading.usable and not reading.tared:  # off: now the tare itself
                self.clearing = False
                self._seq_before = reading.seq
                self._driver._send_command(ScaleCommand.SET_TARE, self)
            return False
        band = self._driver.config.zero_band_g
        if self.command == ScaleCommand.CLEAR_TARE:
            return reading.usable and not reading.tared and self._acknowledged(reading, False)
        if reading.state != ScaleState.OK or abs(reading.grams) > band:
            return False
        if self.command == ScaleCommand.SET_TARE:
            return reading.tared and self._acknowledged(reading, True)
        frame = self._driver._latest_frame  # SET_ZERO: the at-zero bit of this frame
        return frame is not None and frame.at_zero and self._acknowledged(reading, None)

    def confirmation(self) -> WeightReading | None:
        """The latest reading if it confirms the command (logged once), else None; raises
        the refusal if the device refused it."""
        if self.refusal is not None:
            raise self.refusal
        latest = self._driver.latest()
        if latest is None or not self.confirms(latest):
            return None
        return self.done(latest)

    def done(self, reading: WeightReading) -> WeightReading:
        logger.info("scale node %d: %s confirmed at %.2f g (tare identity %d)",
                    self._driver.config.profile.node_id, self.command.name, reading.grams,
                    reading.tare_seq)
        return reading

    def timed_out(self, timeout_s: float) -> TareRefused:
        """The error (logged) for a command not confirmed within ``timeout_s``."""
        now = self._driver.latest()
        last = (f"{now.state}, {now.grams:.2f} g, {'tared' if now.tared else 'untared'}"
                if now else "none")
        ack = ("no new tare acknowledge" if self._has_ack
               and self._driver._acks == self._acks_before else "")
        return self._driver._refused(
            f"{self.command.name} not confirmed by the scale within {timeout_s} s "
            f"(last reading: {last}" + (f"; {ack}" if ack else "") + ")")


class ScaleDriver:
    """``with ScaleDriver(config, on_reading=...) as scale: scale.tare()``.

    ``on_reading`` is called from the receive thread for every reading (including fault
    readings). ``bus``: an already open python-can bus to use instead of opening one
    (not closed by the driver).

    ``receive_thread=False``: no thread; the owner calls :meth:`poll` to receive every
    frame waiting on the bus, in its own thread. The simulated cell does this after each
    step of its simulated clock, so readings are exactly in step with sim time (and the
    owner judges staleness on that clock: :meth:`poll` never reports a silent bus as
    STALE). A polled driver filters in software, not with the bus's filters: python-can's
    ``recv(timeout=0)`` answers None when the first waiting frame fails a software
    filter, even if wanted frames wait behind it. Its connect-time SDO configuration runs
    with a receive thread for the while (``canopen``'s SDO client blocks): an emulated
    device ticked by the same owner serves its frames from a thread meanwhile
    (its ``background_service()``).

    ``stamp_ns()``: each reading's stamp, ns since the epoch (default the wall clock; a
    simulated cell stamps on its own time line); heartbeat loss is judged on it too.

    ``serve_device()``: for a polled driver whose owner also runs the device (a simulated
    cell): a context manager in which the device serves its frames by itself (the
    emulated transmitter's ``background_service``). The driver enters it around its
    blocking SDO exchanges — at connect, and when the device booted: it is configured
    again within that poll, taking no time on the owner's clock. Without it, a polled
    driver configures a booted device from a helper thread while the owner keeps polling.
    """

    def __init__(
        self,
        config: ScaleConfig,
        on_reading: Callable[[WeightReading], None] | None = None,
        bus: can.BusABC | None = None,
        *,
        receive_thread: bool = True,
        stamp_ns: Callable[[], int] = time.time_ns,
        serve_device: Callable[[], AbstractContextManager[object]] | None = None,
    ) -> None:
        self.config = config
        self._serve_device = serve_device
        self.receive_thread = receive_thread
        self._stamp_ns = stamp_ns
        self.on_reading = on_reading
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self._net: Cia301Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._od: ObjectDictionary | None = None
        node = config.profile.node_id
        self._rx = Worker(f"scale-driver-{node}", self._run)
        self._helper = Worker(f"scale-configure-{node}", self._reconfigure)
        self._configuring = threading.Event()
        self._closing = threading.Event()
        self._cond = threading.Condition()
        self._latest: WeightReading | None = None
        self._latest_frame: WeightFrame | None = None
        self._layout: ScaleLayout | None = None
        self._weight_id = -1  # no weight frame is decoded before the layout is known
        self._seq = 0
        self._untared_seq = 0
        self._last_src: int | None = None
        self._tare_seq = 0
        self._last_tare_src: int | None = None
        self._acks = 0
        self._last_ack: bool | None = None  # tare active per the last acknowledge
        self._ack_reading_seq = 0  # the reading seq when the last acknowledge came
        self._fault: EmcyFault | None = None
        self._sdo_pending: PendingCommand | None = None
        self._nmt = NmtTracker(config.profile.node_id, now_s=self._now_s)
        self._emcy_texts = dict(config.profile.emcy_texts)
        self._last_frame_t = 0.0
        self._last_stale_t = 0.0
        self._polling = False
        self.foreign_frames = 0
        """Frames of other ids a poll received (and dropped)."""
        self.boots = 0
        """Boot-ups of the transmitter seen since connect."""
        self._flooded = False

    def _now_s(self) -> float:
        return self._stamp_ns() * 1e-9

    # -- lifecycle -----------------------------------------------------------------------
    def connect(self) -> Self:
        if self._net is not None:
            return self
        cfg = self.config
        od = self._load_od()
        if self._given_bus is not None:
            self._bus = self._given_bus
        else:
            try:
                self._bus = can.Bus(**cfg.can_kwargs())
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise ScaleError(f"cannot open CAN bus {cfg.can_kwargs()!r}: {exc}") from exc
            resources.track(self._bus, "can-bus", f"scale {self._bus.channel_info}")
        node_id = cfg.profile.node_id
        self._od = od
        self._net = net = Cia301Network(self._bus, f"scale-{node_id}")
        self._node = net.add_remote(node_id, od)
        self._node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        net.route(cob_id(HEARTBEAT_BASE, node_id), self._on_heartbeat)
        net.route(cob_id(EMCY_BASE, node_id), self._on_emcy)
        net.route(cob_id(SDO_TX_BASE, node_id), self._on_sdo_answer)
        self._last_frame_t = self._last_stale_t = time.monotonic()
        self._closing.clear()
        resources.track(self, "scale-driver", f"node {node_id}")
        try:
            if self.receive_thread:
                self._rx.start()
                self._set_layout(self._configure())
            else:
                with self._serving():
                    self._set_layout(self._configure())
                self._polling = True
            if cfg.send_nmt_start:
                self._send_nmt(NmtCommand.START)
        except BaseException:
            self.close()
            raise
        self._nmt.arm(cfg.heartbeat_ms / 1000)
        return self

    @contextlib.contextmanager
    def _serving(self) -> Iterator[None]:
        """Polled: around a blocking SDO exchange, this driver's receive thread and (the
        owner's ``serve_device``) the device's."""
        assert self._net is not None
        with contextlib.ExitStack() as stack:
            if self._serve_device is not None:
                stack.enter_context(self._serve_device())
            stack.enter_context(self._net.background())
            yield

    def _load_od(self) -> ObjectDictionary:
        eds = self.config.eds
        try:
            return canopen.import_od(str(eds), self.config.profile.node_id)
        except (OSError, ValueError, KeyError) as exc:
            raise ScaleConfigError(f"cannot read the scale's EDS {eds}: {exc}") from exc

    def close(self) -> None:
        self._polling = False
        self._closing.set()
        self._rx.stop()
        self._helper.stop()
        if self._net is not None:
            self._net.close()
            self._net = None
        if self._bus is not None and self._given_bus is None:
            self._bus.shutdown()
            resources.untrack(self._bus)
        self._bus = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- configuration (SDO) -------------------------------------------------------------
    @property
    def layout(self) -> ScaleLayout | None:
        """The frame layout in use (None before connect)."""
        return self._layout

    def _var(self, index: int, sub: int = 0) -> ODVariable | None:
        assert self._od is not None
        return self._od.get_variable(index, sub)

    def _require(self, index: int, sub: int, what: str) -> ODVariable:
        var = self._var(index, sub)
        if var is None:
            raise ScaleConfigError(f"{what} 0x{index:04X}sub{sub} is not in the EDS "
                                   f"{self.config.eds}")
        return var

    def _read(self, index: int, sub: int, what: str) -> Any:
        assert self._node is not None
        var = self._node.sdo.get_variable(index, sub)
        if var is None:
            raise ScaleConfigError(f"{what} 0x{index:04X}sub{sub} is not in the EDS "
                                   f"{self.config.eds}")
        try:
            return var.raw
        except SdoAbortedError as exc:
            raise ScaleConfigError(f"reading {what} 0x{index:04X}sub{sub}: the device "
                                   f"aborted: {exc}") from exc
        except SdoError as exc:
            raise self._no_answer(f"reading {what} 0x{index:04X}sub{sub}", exc) from exc

    def _write(self, index: int, sub: int, value: int, what: str) -> None:
        assert self._node is not None
        var = self._node.sdo.get_variable(index, sub)
        if var is None or not var.od.writable:
            raise ScaleConfigError(
                f"{what} 0x{index:04X}sub{sub}: wanted {value:#x}, but the EDS "
                f"{self.config.eds} has it {'missing' if var is None else 'read-only'}")
        logger.debug("scale node %d: SDO write %s 0x%04Xsub%d = %#x",
                     self.config.profile.node_id, what, index, sub, value)
        try:
            var.raw = value
        except SdoAbortedError as exc:
            raise ScaleConfigError(f"writing {what} 0x{index:04X}sub{sub} = {value:#x}: the "
                                   f"device refused: {exc}") from exc
        except SdoError as exc:
            raise self._no_answer(f"writing {what} 0x{index:04X}sub{sub}", exc) from exc

    def _no_answer(self, what: str, exc: SdoError) -> ScaleError:
        return ScaleError(
            f"scale node {self.config.profile.node_id} did not answer SDO ({what}: {exc}): "
            "not on the bus, another node id or bitrate, or not powered")

    def _wanted_mapping(self) -> list[int]:
        cfg, o = self.config, self.config.profile.objects
        weight = o.net_real32 if cfg.weight == "real32" else o.net_counts
        last = o.frame_counter if cfg.frame_counter else o.zero_byte
        names = ("net weight", "status word", "channel",
                 "frame counter" if cfg.frame_counter else "zero byte")
        variables = [self._require(index, 0, name)
                     for index, name in zip((weight, o.status, o.channel, last), names,
                                            strict=True)]
        try:
            return PdoCodec.from_variables(variables).mapping_values()
        except Cia301Error as exc:
            raise ScaleConfigError(f"TPDO1 mapping {variables}: {exc}") from exc

    def _configure(self) -> ScaleLayout:
        """Configure the device as asked (``configure``), verify and return its layout."""
        cfg = self.config
        if not cfg.configure:
            return self._layout_from_eds()
        comm, mapping = TPDO_COMM_INDEX + _WEIGHT_TPDO, TPDO_MAP_INDEX + _WEIGHT_TPDO
        wanted_map = self._wanted_mapping()
        wanted: list[tuple[int, int, int, str]] = [
            (comm, _TRANS_SUB, EVENT_DRIVEN if cfg.sync_every == 0 else cfg.sync_every,
             "TPDO1 transmission type")]
        if cfg.sync_every == 0 and self._var(comm, _EVENT_SUB) is not None:
            wanted.append((comm, _EVENT_SUB, cfg.event_timer_ms, "TPDO1 event timer (ms)"))
        if self._var(HEARTBEAT_TIME_INDEX, 0) is not None or cfg.heartbeat_ms:
            wanted.append((HEARTBEAT_TIME_INDEX, 0, cfg.heartbeat_ms,
                           "producer heartbeat time (ms)"))
        decimals_index = cfg.profile.objects.decimals
        if cfg.decimals is not None and cfg.weight == "counts":
            wanted.append((decimals_index, 0, cfg.decimals, "weight decimals"))
        current_map = self._read_mapping(mapping)
        todo = [w for w in wanted if self._read(w[0], w[1], w[3]) != w[2]]
        if current_map != wanted_map or todo:
            logger.info("scale node %d: configuring by SDO: %s", cfg.profile.node_id,
                        ", ".join([f"TPDO1 mapping {[hex(v) for v in wanted_map]}"]
                                  * (current_map != wanted_map)
                                  + [f"{w[3]} = {w[2]}" for w in todo]))
            self._send_nmt(NmtCommand.PRE_OPERATIONAL)
            if current_map != wanted_map:
                self._write_mapping(comm, mapping, wanted_map)
            for index, sub, value, what in todo:
                self._write(index, sub, value, what)
        # Read back everything asked for: what the device does is what it reports.
        got_map = self._read_mapping(mapping)
        if got_map != wanted_map:
            sub = next(i for i, (w, g) in enumerate(
                zip([len(wanted_map), *wanted_map], [len(got_map), *got_map],
                    strict=False)) if w != g)
            raise ScaleConfigError(
                f"TPDO1 mapping 0x{mapping:04X}sub{sub}: wanted "
                f"{[hex(v) for v in wanted_map]}, read {[hex(v) for v in got_map]}")
        for index, sub, value, what in wanted:
            got = self._read(index, sub, what)
            if got != value:
                raise ScaleConfigError(f"{what} 0x{index:04X}sub{sub}: wanted {value}, "
                                       f"read {got}")
        return self._layout_from(got_map, self._read(comm, _COB_SUB, "TPDO1 COB-ID"),
                                 self._read_decimals(), read=self._read)

    def _read_mapping(self, mapping: int) -> list[int]:
        n = self._read(mapping, 0, "number of mapped objects")
        return [self._read(mapping, sub, f"mapped object {sub}") for sub in range(1, n + 1)]

    def _write_mapping(self, comm: int, mapping: int, values: Sequence[int]) -> None:
        """CiA 301 §7.5.2.36's sequence: PDO invalid, count 0, entries, count, valid."""
        cob = self._read(comm, _COB_SUB, "TPDO1 COB-ID")
        self._write(comm, _COB_SUB, cob | COB_ID_INVALID, "TPDO1 COB-ID (invalid)")
        self._write(mapping, 0, 0, "number of mapped objects")
        for sub, value in enumerate(values, 1):
            self._write(mapping, sub, value, f"mapped object {sub}")
        self._write(mapping, 0, len(values), "number of mapped objects")
        self._write(comm, _COB_SUB, cob & ~COB_ID_INVALID, "TPDO1 COB-ID (valid)")

    def _read_decimals(self) -> int:
        index = self.config.profile.objects.decimals
        if self._var(index, 0) is None:
            return 0
        return int(self._read(index, 0, "weight decimals"))

    def _eds_default(self, index: int, sub: int, what: str) -> Any:
        return self._require(index, sub, what).default

    def _layout_from_eds(self) -> ScaleLayout:
        """The layout the EDS's defaults describe (``configure=False``)."""
        mapping = TPDO_MAP_INDEX + _WEIGHT_TPDO
        n = self._eds_default(mapping, 0, "number of mapped objects")
        values = [self._eds_default(mapping, s, "mapped object") for s in range(1, n + 1)]
        decimals_var = self._var(self.config.profile.objects.decimals, 0)
        decimals = self.config.decimals if self.config.decimals is not None else (
            int(decimals_var.default or 0) if decimals_var is not None else 0)
        return self._layout_from(
            values, self._eds_default(TPDO_COMM_INDEX + _WEIGHT_TPDO, _COB_SUB, "COB-ID"),
            decimals, read=self._eds_default)

    def _layout_from(self, mapping: Sequence[int], weight_cob: int, decimals: int,
                     read: Callable[[int, int, str], Any]) -> ScaleLayout:
        """The layout of TPDO1 ``mapping`` and (where the EDS has them) TPDO3 and the SDO
        tare command, their COB-IDs read with ``read`` (SDO, or the EDS's defaults)."""
        assert self._od is not None
        o = self.config.profile.objects
        try:
            codec = PdoCodec.from_mapping(self._od, mapping)
        except Cia301Error as exc:
            raise ScaleConfigError(f"TPDO1 mapping: {exc}") from exc
        pos = codec.position
        weight_pos = pos(o.net_counts)
        if weight_pos is None:
            weight_pos = pos(o.net_real32)
        status_pos = pos(o.status)
        if weight_pos is None or status_pos is None:
            raise ScaleConfigError(
                f"TPDO1 {codec!r} maps no net weight (0x{o.net_counts:04X} or "
                f"0x{o.net_real32:04X}) or no status word (0x{o.status:04X})")
        real32 = codec.entries[weight_pos].is_float
        tare_fields: dict[str, Any] = {}
        tare_comm = TPDO_COMM_INDEX + _TARE_TPDO
        if self._var(tare_comm, _COB_SUB) is not None:
            tmap = TPDO_MAP_INDEX + _TARE_TPDO
            n = read(tmap, 0, "TPDO3 number of mapped objects")
            try:
                tare = PdoCodec.from_mapping(
                    self._od, [read(tmap, s, "TPDO3 mapped object") for s in range(1, n + 1)])
            except Cia301Error as exc:
                raise ScaleConfigError(f"TPDO3 (tare acknowledge) mapping: {exc}") from exc
            value_pos, tstatus_pos = tare.position(o.tare_counts), tare.position(o.status)
            if value_pos is None or tstatus_pos is None:
                raise ScaleConfigError(f"TPDO3 {tare!r} maps no tare value or status word")
            counter = tare.position(o.tare_counter)
            tare_fields = dict(
                tare_cob_id=int(read(tare_comm, _COB_SUB, "TPDO3 COB-ID")) & _COB_MASK,
                tare=tare, tare_value_pos=value_pos, tare_status_pos=tstatus_pos,
                tare_counter_pos=-1 if counter is None else counter)
        command_cob = int(read(RPDO_COMM_INDEX + _COMMAND_RPDO, _COB_SUB, "RPDO1 COB-ID"))
        tare_command = self._var(o.tare_command, 0)
        layout = ScaleLayout(
            weight_cob_id=int(weight_cob) & _COB_MASK, weight=codec, weight_pos=weight_pos,
            status_pos=status_pos, channel_pos=_or_minus(pos(o.channel)),
            counter_pos=_or_minus(pos(o.frame_counter)),
            divisor=1.0 if real32 else float(10 ** decimals),
            command_cob_id=command_cob & _COB_MASK,
            sdo_tare=tare_command is not None and tare_command.writable, **tare_fields)
        logger.info("scale node %d: %s", self.config.profile.node_id, layout.describe())
        return layout

    def _set_layout(self, layout: ScaleLayout) -> None:
        net = self._net
        assert net is not None
        old = self._layout
        if old is not None and old.tare_cob_id is not None:
            net.unroute(old.tare_cob_id)
        if layout.tare_cob_id is not None:
            net.route(layout.tare_cob_id, self._on_tare_frame)
        self._layout = layout
        self._weight_id = layout.weight_cob_id
        # A shared bus keeps its own filters; a polled driver filters in software.
        if self._given_bus is None and self.receive_thread and self._bus is not None:
            node = self.config.profile.node_id
            ids = [layout.weight_cob_id, cob_id(HEARTBEAT_BASE, node), cob_id(EMCY_BASE, node),
                   cob_id(SDO_TX_BASE, node)]
            if layout.tare_cob_id is not None:
                ids.append(layout.tare_cob_id)
            self._bus.set_filters([{"can_id": i, "can_mask": _COB_MASK, "extended": False}
                                   for i in ids])

    # -- readings ------------------------------------------------------------------------
    def latest(self) -> WeightReading | None:
        with self._cond:
            return self._latest

    def wait_reading(self, pred: Callable[[WeightReading], bool],
                     timeout_s: float) -> WeightReading | None:
        """The first reading *after this call* satisfying ``pred``, or None on timeout."""
        with self._cond:
            start = self._seq
            ok = self._cond.wait_for(
                lambda: self._latest is not None and self._seq > start and pred(self._latest),
                timeout_s,
            )
            return self._latest if ok else None

    def _emit(self, grams: float, state: ScaleState, frame: WeightFrame | None,
              detail: str = "") -> None:
        with self._cond:
            self._seq += 1
            tared = bool(frame and frame.tare_active)
            if frame is not None and not tared:
                self._untared_seq = self._seq
            reading = WeightReading(
                seq=self._seq,
                stamp_ns=self._stamp_ns(),
                grams=grams,
                state=state.value,
                stable=bool(frame and frame.stable),
                overload=bool(frame and frame.overload),
                underload=bool(frame and frame.underload),
                invalid=bool(frame and frame.invalid) or state == ScaleState.INVALID,
                tared=tared,
                stale=state == ScaleState.STALE,
                source_seq=frame.seq if frame else -1,
                detail=detail,
                tare_seq=self._tare_seq,
            )
            previous = self._latest.state if self._latest is not None else None
            if state.value != previous:  # before waiters wake: they see it logged
                self._log_transition(previous, state, detail)
            self._latest = reading
            self._latest_frame = frame
            self._cond.notify_all()
        if self.on_reading is not None:
            self.on_reading(reading)

    def _log_transition(self, previous: str | None, state: ScaleState, detail: str) -> None:
        """One line per change of state: a fault (with its reason) is a warning, motion
        is routine (debug), a return to ok after a fault is info."""
        node = self.config.profile.node_id
        if state in _ROUTINE:
            level = logging.INFO if previous not in _ROUTINE_VALUES else logging.DEBUG
            logger.log(level, "scale node %d: %s (was %s)", node, state.value, previous)
        else:
            logger.warning("scale node %d fault: %s: %s", node, state.value, detail or "-")

    def _last_grams(self) -> float:
        return self._latest.grams if self._latest is not None else 0.0

    def _run(self) -> None:
        cfg = self.config
        assert self._bus is not None
        assert self._net is not None
        bus, net = self._bus, self._net
        stale_after = cfg.period_s * cfg.stale_periods
        stop = self._rx.stop_event
        while not stop.is_set():
            try:
                msg = bus.recv(timeout=cfg.period_s)
            except can.CanError as exc:
                self._emit(self._last_grams(), ScaleState.BUS_ERROR, None, f"CanError: {exc}")
                stop.wait(cfg.period_s)
                continue
            now = time.monotonic()
            if msg is not None and msg.arbitration_id == self._weight_id:
                self._last_frame_t = now
                self._handle(msg)
                continue
            if msg is not None:
                net.dispatch(msg)
            self._check_heartbeat()
            silent = now - self._last_frame_t
            if silent > stale_after and now - self._last_stale_t >= cfg.period_s:
                self._last_stale_t = now  # one STALE reading per period while silent
                self._emit(self._last_grams(), ScaleState.STALE, None,
                           f"no weight frame for {silent:.3f} s "
                           f"(> {cfg.stale_periods} periods of {cfg.period_s} s)")

    def _handle(self, msg: can.Message) -> None:
        """One weight frame → one reading (the per-frame path: one unpack, no canopen)."""
        layout = self._layout
        assert layout is not None
        data = msg.data
        if len(data) != layout.weight.size or msg.is_remote_frame or msg.is_extended_id:
            self._emit(self._last_grams(), ScaleState.INVALID, None,
                       f"weight frame 0x{msg.arbitration_id:X} of {len(data)} bytes "
                       f"{bytes(data).hex()}, the mapping has {layout.weight.size}")
            return
        values = layout.weight.decode(data)
        raw = values[layout.weight_pos]
        grams = raw / layout.divisor
        if grams != grams or grams in (math.inf, -math.inf):
            self._emit(self._last_grams(), ScaleState.INVALID, None,
                       f"weight {grams!r} g is not finite")
            return
        status = values[layout.status_pos]
        bits = self.config.profile.status_bits
        seq = values[layout.counter_pos] if layout.counter_pos >= 0 else -1
        frame = WeightFrame(
            raw, grams, status, values[layout.channel_pos] if layout.channel_pos >= 0 else 0,
            seq, bool(status & bits.underload), bool(status & bits.overload),
            bool(status & bits.at_zero), bool(status & bits.stable),
            bool(status & bits.tare_active), bool(status & bits.invalid),
            bool(status & bits.cold_start), float(msg.timestamp),
        )
        gap = 0
        if seq >= 0:
            gap = 0 if self._last_src is None else (seq - self._last_src - 1) % 256
            self._last_src = seq
        if self._fault is not None:
            self._emit(grams, ScaleState.DEVICE_FAULT, frame, str(self._fault))
            return
        state, detail = reading_state(frame, gap)
        self._emit(grams, state, frame, detail)

    def poll(self, max_frames: int | None = None) -> int:
        """``receive_thread=False``: receive the frames waiting on the bus now (no
        blocking), foreign ones included (dropped), until ``max_frames`` weight frames
        were handled (default: until the bus is empty), and at most
        ``config.poll_max_frames`` frames in all (the rest waits for the next poll); the
        number of weight frames handled. An owner that knows how many frames were sent
        (a simulated transmitter) passes that and saves the final empty receive."""
        bus, net = self._bus, self._net
        if not self._polling or bus is None or net is None:
            raise NotConnected("ScaleDriver.poll: connect(), with receive_thread=False, first")
        n = 0
        weight_id = self._weight_id
        budget = self.config.poll_max_frames
        want = budget if max_frames is None else max_frames
        if self._nmt.timeout_s > 0:
            self._check_heartbeat()
        for _ in range(budget):
            if n >= want:
                return n
            try:
                msg = bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._emit(self._last_grams(), ScaleState.BUS_ERROR, None, f"CanError: {exc}")
                return n
            if msg is None:
                if self._flooded:
                    self._flooded = False
                    logger.info("scale node %d: the bus is drained again",
                                self.config.profile.node_id)
                return n
            if msg.arbitration_id == weight_id:
                self._last_frame_t = time.monotonic()
                self._handle(msg)
                n += 1
            elif not net.dispatch(msg):
                self.foreign_frames += 1
        if n < want and not self._flooded:
            self._flooded = True
            logger.warning("scale node %d: a poll stopped after poll_max_frames = %d frames "
                           "(%d weight frames): the rest waits for the next poll",
                           self.config.profile.node_id, budget, n)
        return n

    # -- NMT, EMCY, tare acknowledge -----------------------------------------------------
    @property
    def nmt_state(self) -> NmtState | None:
        """The transmitter's NMT state as its last error-control frame said (None: none
        seen; the PC6D sends no heartbeat by default)."""
        return self._nmt.state

    @property
    def fault(self) -> EmcyFault | None:
        """The active EMCY fault (None when none, or after its error reset)."""
        return self._fault

    def _check_heartbeat(self) -> None:
        if self._nmt.check() is NmtEvent.HEARTBEAT_LOST:
            self._emit(self._last_grams(), ScaleState.STALE, None,
                       f"heartbeat lost: none for {self._nmt.silent_s:.3f} s (producer "
                       f"time {self.config.heartbeat_ms} ms)")

    def _on_heartbeat(self, msg: can.Message) -> None:
        """An NMT error-control frame: after a boot-up, configure and start it again."""
        node = self.config.profile.node_id
        try:
            event = self._nmt.on_frame(msg.data)
        except Cia301Error as exc:
            logger.warning("scale node %d: %s", node, exc)
            return
        if event is NmtEvent.BOOT_UP:
            self.boots += 1
            self._last_src = None  # its counters restart with the boot
            self._last_tare_src = None
            self._fault = None  # a boot clears the device's error state (CiA 301)
            self._tare_changed(1, "the transmitter booted (its tare is lost)")
            self._emit(self._last_grams(), ScaleState.NOT_OPERATIONAL, None,
                       "the transmitter booted (power cycle, replug or reset): "
                       "pre-operational, its tare is lost"
                       + ("; configuring and starting it again" if self.config.send_nmt_start
                          else "; send_nmt_start is off"))
            self._restart()
        elif event is not None and self._nmt.state != NmtState.OPERATIONAL:
            state = self._nmt.state.name.lower() if self._nmt.state else "unknown"
            self._emit(self._last_grams(), ScaleState.NOT_OPERATIONAL, None,
                       f"the transmitter reports NMT {state}"
                       + ("; starting it again" if self.config.send_nmt_start else ""))
            if self.config.send_nmt_start:
                self._send_nmt_logged(NmtCommand.START)

    def _restart(self) -> None:
        """After a boot-up: configure (SDO, from a helper thread: it blocks while this
        driver's receiving goes on) and start the device."""
        if not self.config.send_nmt_start:
            logger.warning("scale node %d booted (pre-operational); send_nmt_start is off",
                           self.config.profile.node_id)
            return
        if not self.config.configure:
            logger.info("scale node %d booted: NMT start sent again",
                        self.config.profile.node_id)
            self._send_nmt_logged(NmtCommand.START)
            return
        if self._configuring.is_set():
            logger.warning("scale node %d booted again while being configured",
                           self.config.profile.node_id)
            return
        self._weight_id = -1  # its frames wait for the verified layout
        self._configuring.set()
        if not self.receive_thread and self._serve_device is not None:
            # The owner serves its device on demand: configure now, in the poll, taking no
            # time on the owner's clock (a simulated cell stays deterministic).
            with self._serving():
                self._reconfigure()
            return
        self._helper.stop()  # (the last one's thread, finished: joined)
        self._helper.start()

    def _reconfigure(self) -> None:
        node = self.config.profile.node_id
        try:
            self._set_layout(self._configure())
            if not self._closing.is_set():
                self._send_nmt(NmtCommand.START)
                logger.info("scale node %d booted: configured and NMT start sent again", node)
        except ScaleError as exc:
            if self._closing.is_set():
                return
            logger.error("scale node %d: configuring it after its boot-up failed: %s", node,
                         exc)
            self._emit(self._last_grams(), ScaleState.NOT_OPERATIONAL, None,
                       f"configuring the transmitter after its boot-up failed: {exc}")
        finally:
            self._configuring.clear()

    def _on_emcy(self, msg: can.Message) -> None:
        """An EMCY: a typed fault until the device's error-reset EMCY."""
        node = self.config.profile.node_id
        try:
            fault = decode_emcy(msg.data, msg.timestamp, self._emcy_texts)
        except Cia301Error as exc:
            logger.warning("scale node %d: %s", node, exc)
            return
        if fault.is_reset:
            if self._fault is not None:
                logger.info("scale node %d: EMCY error reset (was %s)", node, self._fault)
            self._fault = None
            return
        self._fault = fault
        self._emit(self._last_grams(), ScaleState.DEVICE_FAULT, None, str(fault))

    def _on_tare_frame(self, msg: can.Message) -> None:
        """The transmitter's acknowledge of a tare change: the tare identity moves on (by
        the changes its counter says happened since its last acknowledge)."""
        layout = self._layout
        node = self.config.profile.node_id
        if layout is None or layout.tare is None or len(msg.data) != layout.tare.size:
            logger.warning("scale node %d: undecodable tare frame %s; counted as a tare "
                           "change", node, bytes(msg.data).hex())
            self._tare_changed(1, "undecodable tare frame")
            return
        values = layout.tare.decode(msg.data)
        status = values[layout.tare_status_pos]
        tare_active = bool(status & self.config.profile.status_bits.tare_active)
        changes = 1
        counter = -1
        if layout.tare_counter_pos >= 0:
            counter = values[layout.tare_counter_pos]
            last, self._last_tare_src = self._last_tare_src, counter
            changes = 1 if last is None else (counter - last) % 256 or 1
        tare_g = values[layout.tare_value_pos] / (
            1.0 if layout.tare.entries[layout.tare_value_pos].is_float else layout.divisor)
        self._tare_changed(changes, f"tare {tare_g:.2f} g, "
                                    f"tare {'active' if tare_active else 'clear'}, "
                                    f"device counter {counter}", ack=tare_active)

    def _tare_changed(self, changes: int, why: str, ack: bool | None = None) -> None:
        """The tare identity moves on by ``changes``; ``ack``: this is the device's
        acknowledge, saying the tare is active (True) or not (False). One lock: a waiter
        never sees the acknowledge without the identity it brings."""
        with self._cond:
            self._tare_seq += changes
            seq = self._tare_seq
            if ack is not None:
                self._acks += 1
                self._last_ack = ack
                self._ack_reading_seq = self._seq
        logger.info("scale node %d: tare changed (%s): tare identity now %d",
                    self.config.profile.node_id, why, seq)

    @property
    def tare_seq(self) -> int:
        """The tare identity now (see the module doc); readings carry it as ``tare_seq``."""
        with self._cond:
            return self._tare_seq

    # -- commands ------------------------------------------------------------------------
    def _send(self, cob: int, data: bytes) -> None:
        if self._net is None:
            raise NotConnected("ScaleDriver: call connect() first")
        try:
            self._net.send(cob, data)
        except can.CanError as exc:
            raise ScaleError(f"cannot send 0x{cob:03X}#{data.hex()}: {exc}") from exc

    def _send_nmt(self, command: NmtCommand) -> None:
        self._send(NMT_COB_ID, bytes([int(command), self.config.profile.node_id]))

    def _send_nmt_logged(self, command: NmtCommand) -> None:
        try:
            self._send_nmt(command)
        except ScaleError as exc:
            logger.error("scale node %d: NMT %s failed: %s", self.config.profile.node_id,
                         command.name, exc)

    def _on_sdo_answer(self, msg: can.Message) -> None:
        """SDO server frames: the answer to this driver's own tare write, or canopen's."""
        pending = self._sdo_pending
        answer = download_answer(msg.data) if pending is not None else None
        if (pending is None or answer is None
                or (answer.index, answer.subindex) != (self.config.profile.objects
                                                       .tare_command, 0)):
            assert self._net is not None
            self._net.to_canopen(msg)
            return
        self._sdo_pending = None
        if answer.abort is not None:
            self._sdo_refused(pending, answer)

    def _sdo_refused(self, pending: PendingCommand, answer: SdoAnswer) -> None:
        pending.refusal = self._refused(
            f"{pending.command.name} refused by the scale: SDO abort {answer.text}")
        with self._cond:
            self._cond.notify_all()

    def _command(self, command: ScaleCommand, needs_stable: bool,
                 timeout_s: float | None) -> WeightReading:
        timeout = self.config.confirm_timeout_s if timeout_s is None else timeout_s
        pending = self._begin(command, needs_stable)
        with self._cond:
            self._cond.wait_for(
                lambda: pending.refusal is not None or (
                    self._latest is not None and pending.confirms(self._latest)), timeout)
            reading = self._latest
        if pending.refusal is not None:
            raise pending.refusal
        if reading is None or not pending.confirms(reading):
            raise pending.timed_out(timeout)
        return pending.done(reading)

    def _begin(self, command: ScaleCommand, needs_stable: bool) -> PendingCommand:
        last = self.latest()
        if needs_stable and (last is None or last.state != ScaleState.OK):
            raise self._refused(
                f"{command.name} refused: scale is "
                f"{last.state if last else 'silent'}, not ok and stable"
                + (f" ({last.detail})" if last and last.detail else "")
            )
        layout = self._layout
        if layout is None:
            raise NotConnected("ScaleDriver: call connect() first")
        pending = PendingCommand(self, command)
        if command == ScaleCommand.SET_TARE and layout.tare is None and last is not None \
                and last.tared:
            pending.clearing = True
            logger.info("scale node %d: no tare acknowledge on this device: clearing the "
                        "active tare first, so that the tare bit goes off, then on",
                        self.config.profile.node_id)
            self._send_command(ScaleCommand.CLEAR_TARE, pending)
        else:
            self._send_command(command, pending)
        return pending

    def _send_command(self, command: ScaleCommand, pending: PendingCommand) -> None:
        """The SDO tare command where the EDS has one (answered in the receive path: no
        blocking, a polled owner keeps ticking), else the RPDO command frame."""
        layout = self._layout
        assert layout is not None
        if layout.sdo_tare and self.config.sdo_tare:
            self._sdo_pending = pending
            self._send(cob_id(SDO_RX_BASE, self.config.profile.node_id),
                       expedited_download(self.config.profile.objects.tare_command, 0,
                                          bytes([int(command)])))
        else:
            frame = self._latest_frame
            channel = frame.channel if frame is not None else 0
            self._send(layout.command_cob_id, bytes([channel & 0xFF, int(command)]))

    def _refused(self, message: str) -> TareRefused:
        logger.warning("scale node %d: %s", self.config.profile.node_id, message)
        return TareRefused(message)

    def tare(self, timeout_s: float | None = None) -> WeightReading:
        """Tare (net = 0 from now); the confirming reading. Refused while unstable."""
        return self._command(ScaleCommand.SET_TARE, True, timeout_s)

    def begin_tare(self) -> PendingCommand:
        """:meth:`tare` without waiting: the command is sent now (or refused now, while
        unstable); :meth:`PendingCommand.confirmation` tells when it is confirmed. For an
        owner that receives the frames itself (``receive_thread=False``), e.g. on a
        simulated clock, which has to advance the transmitter while it waits."""
        return self._begin(ScaleCommand.SET_TARE, True)

    def zero(self, timeout_s: float | None = None) -> WeightReading:
        """Set zero (gross); confirmed by a fresh at-zero reading. Refused while unstable."""
        return self._command(ScaleCommand.SET_ZERO, True, timeout_s)

    def clear_tare(self, timeout_s: float | None = None) -> WeightReading:
        """Back to gross weight; confirmed by a fresh untared reading."""
        return self._command(ScaleCommand.CLEAR_TARE, False, timeout_s)


def _or_minus(pos: int | None) -> int:
    return -1 if pos is None else pos
