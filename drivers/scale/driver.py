"""The CAN scale driver: python-can bus → :class:`~drivers.link.messages.WeightReading`.

Faults are explicit states (:class:`~drivers.link.messages.ScaleState`), never a
silent number: no frame for ``stale_periods`` periods → STALE; the transmitter's invalid /
overload / underload bits → INVALID / OVERLOAD / UNDERLOAD; a python-can ``CanError`` →
BUS_ERROR; a skipped sequence byte → COUNTER_GAP (for that reading); a frame on the
weight COB-ID that does not decode → INVALID with the decoder's message.

The transmitter's NMT boot-up frame (``0x700 + node_id``: it was powered up or reset and
is pre-operational, CiA 301) is answered with an NMT start again when ``send_nmt_start``;
its sequence counter restarts, so no gap is reported across the boot.

Tare, zero and clear-tare are confirmed by the transmitter's acknowledge (its tare-change
frame, ``0x380 + node_id``) and the status bits in the frames that follow it (tare active /
at zero / tare inactive); a tare or zero is refused while the scale is unstable or faulted
(:class:`~drivers.errors.TareRefused`).

The tare's identity: every reading carries ``tare_seq``, the number of tare changes the
driver has seen since it connected — every tare-change frame (whoever asked for the change:
this driver, another node on the bus, a button on the device; a skip in the device's
tare-change counter counts the changes it stands for) and every boot-up of the
transmitter (a reboot loses the tare). A reader that compares ``tare_seq`` with the value
at its own tare knows whether a reading is still net of that tare.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Self

import can

from drivers import resources
from drivers.errors import FrameError, NotConnected, ScaleConfigError, ScaleError, TareRefused
from drivers.link.messages import ScaleState, WeightReading
from drivers.scale.profile import (
    DEFAULT_PROFILE,
    NmtCommand,
    NmtState,
    ScaleCommand,
    ScaleProfile,
    WeightFrame,
    decode_heartbeat,
    decode_tare,
    decode_weight,
    encode_command,
    encode_nmt,
)

__all__ = ["PendingCommand", "ScaleConfig", "ScaleDriver", "reading_state"]

logger = logging.getLogger(__name__)

#: States that are no fault: a scale in motion is as expected as a settled one.
_ROUTINE = frozenset({ScaleState.OK, ScaleState.UNSTABLE})
_ROUTINE_VALUES = frozenset({None, *(s.value for s in _ROUTINE)})


@dataclass(frozen=True)
class ScaleConfig:
    """The bus and the transmitter.

    ``interface``/``channel``/``bitrate``: python-can's; any left ``None`` is taken from
    python-can's own configuration (``~/.canrc``, ``can.ini``, ``CAN_INTERFACE``,
    ``CAN_CHANNEL``, ``CAN_BITRATE``…), since they go to ``can.Bus(**kwargs)`` only when
    set. ``bus_kwargs``: further python-can arguments. ``period_s``: the transmitter's
    frame period (s); a reading is STALE after ``stale_periods`` periods without a frame.
    ``poll_max_frames``: the most frames (of any id) one :meth:`ScaleDriver.poll`
    receives, so that a flood on the bus cannot keep it from returning.
    """

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    profile: ScaleProfile = DEFAULT_PROFILE
    period_s: float = 0.05  # a PC6D's default (20 Hz): see the emulator's rate_hz
    stale_periods: int = 3
    confirm_timeout_s: float = 1.0
    send_nmt_start: bool = True
    poll_max_frames: int = 10_000

    def __post_init__(self) -> None:
        if (not isinstance(self.poll_max_frames, int) or isinstance(self.poll_max_frames, bool)
                or self.poll_max_frames < 1):
            raise ScaleConfigError(
                f"poll_max_frames={self.poll_max_frames!r} must be an integer >= 1")

    def can_kwargs(self) -> dict[str, Any]:
        kw = {k: v for k, v in (("interface", self.interface), ("channel", self.channel),
                                ("bitrate", self.bitrate)) if v is not None}
        kw.update(self.bus_kwargs)
        return kw


def reading_state(frame: WeightFrame, gap: int) -> tuple[ScaleState, str]:
    """The state of a decoded frame (faults first), and a detail string."""
    if frame.invalid:
        return ScaleState.INVALID, f"invalid bit set (status 0x{frame.status:04X})"
    if frame.overload:
        return ScaleState.OVERLOAD, f"overload bit set (status 0x{frame.status:04X})"
    if frame.underload:
        return ScaleState.UNDERLOAD, f"underload bit set (status 0x{frame.status:04X})"
    if gap:
        return ScaleState.COUNTER_GAP, f"{gap} frame(s) lost before seq {frame.seq}"
    if not frame.stable:
        return ScaleState.UNSTABLE, ""
    return ScaleState.OK, ""


def _tared(reading: WeightReading) -> bool:
    return reading.tared


class PendingCommand:
    """A tare, zero or clear-tare sent to the transmitter and not confirmed yet (made by
    :meth:`ScaleDriver.begin_tare`)."""

    def __init__(self, driver: ScaleDriver, command: ScaleCommand,
                 confirmed: Callable[[WeightReading], bool], tare_seq_before: int) -> None:
        self._driver = driver
        self.command = command
        self._confirmed = confirmed
        self._before = tare_seq_before

    def confirms(self, reading: WeightReading) -> bool:
        """``reading`` confirms the command: usable, after the transmitter acknowledged a
        tare change (a newer tare identity), with the command's status bits."""
        return reading.usable and reading.tare_seq > self._before and self._confirmed(reading)

    def confirmation(self) -> WeightReading | None:
        """The latest reading if it confirms the command (logged once), else None."""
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
        return self._driver._refused(
            f"{self.command.name} not confirmed by the scale within {timeout_s} s "
            f"(last reading: {now.state if now else 'none'})"
        )


class ScaleDriver:
    """``with ScaleDriver(config, on_reading=...) as scale: scale.tare()``.

    ``on_reading`` is called from the receive thread for every reading (including fault
    readings). ``bus``: an already open python-can bus to use instead of opening one
    (not closed by the driver).

    ``receive_thread=False``: no thread; the owner calls :meth:`poll` to receive every
    frame waiting on the bus, in its own thread. The simulated cell does this after each
    step of its simulated clock, so readings are exactly in step with sim time (and the
    owner judges staleness on that clock: :meth:`poll` never reports STALE). A polled
    driver filters in software, not with the bus's filters: python-can's
    ``recv(timeout=0)`` answers None when the first waiting frame fails a software
    filter, even if wanted frames wait behind it, so a bus filter would end a poll at the
    first foreign frame.

    ``stamp_ns()``: each reading's stamp, ns since the epoch (default the wall clock; a
    simulated cell stamps on its own time line).
    """

    def __init__(
        self,
        config: ScaleConfig,
        on_reading: Callable[[WeightReading], None] | None = None,
        bus: can.BusABC | None = None,
        *,
        receive_thread: bool = True,
        stamp_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.config = config
        self.receive_thread = receive_thread
        self._stamp_ns = stamp_ns
        self.on_reading = on_reading
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: WeightReading | None = None
        self._latest_frame: WeightFrame | None = None
        self._seq = 0
        self._last_src: int | None = None
        self._tare_seq = 0
        self._last_tare_src: int | None = None
        self._last_frame_t = 0.0
        self._last_stale_t = 0.0
        self._polling = False
        self.foreign_frames = 0
        """Frames of other ids a poll received (and dropped)."""
        self._flooded = False

    # -- lifecycle -----------------------------------------------------------------------
    def connect(self) -> Self:
        if self._thread is not None:
            return self
        if self._given_bus is not None:
            self._bus = self._given_bus
        else:
            try:
                self._bus = can.Bus(**self.config.can_kwargs())
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise ScaleError(
                    f"cannot open CAN bus {self.config.can_kwargs()!r}: {exc}"
                ) from exc
            resources.track(self._bus, "can-bus", f"scale {self._bus.channel_info}")
        p = self.config.profile
        # A shared bus keeps its own filters; a polled driver filters in software.
        if self._given_bus is None and self.receive_thread:
            self._bus.set_filters([
                {"can_id": cob_id, "can_mask": 0x7FF, "extended": False}
                for cob_id in (p.weight_cob_id, p.tare_cob_id, p.heartbeat_cob_id)
            ])
        self._last_frame_t = self._last_stale_t = time.monotonic()
        self._stop.clear()
        resources.track(self, "scale-driver", f"node {p.node_id}")
        if self.receive_thread:
            self._thread = threading.Thread(target=self._run, name="scale-driver",
                                            daemon=True)
            self._thread.start()
        else:
            self._polling = True
        if self.config.send_nmt_start:
            self._send(encode_nmt(NmtCommand.START, profile=p))
        return self

    def close(self) -> None:
        self._polling = False
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._bus is not None and self._given_bus is None:
            self._bus.shutdown()
            resources.untrack(self._bus)
        self._bus = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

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
            reading = WeightReading(
                seq=self._seq,
                stamp_ns=self._stamp_ns(),
                grams=grams,
                state=state.value,
                stable=bool(frame and frame.stable),
                overload=bool(frame and frame.overload),
                underload=bool(frame and frame.underload),
                invalid=bool(frame and frame.invalid) or state == ScaleState.INVALID,
                tared=bool(frame and frame.tare_active),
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
        stale_after = cfg.period_s * cfg.stale_periods
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=cfg.period_s)
            except can.CanError as exc:
                self._emit(self._last_grams(), ScaleState.BUS_ERROR, None, f"CanError: {exc}")
                self._stop.wait(cfg.period_s)
                continue
            now = time.monotonic()
            if msg is not None and msg.arbitration_id == cfg.profile.heartbeat_cob_id:
                self._on_heartbeat(msg)
                msg = None
            elif msg is not None and msg.arbitration_id == cfg.profile.tare_cob_id:
                self._on_tare_frame(msg)
                msg = None
            if msg is None or msg.arbitration_id != cfg.profile.weight_cob_id:
                silent = now - self._last_frame_t
                if silent > stale_after and now - self._last_stale_t >= cfg.period_s:
                    self._last_stale_t = now  # one STALE reading per period while silent
                    self._emit(self._last_grams(), ScaleState.STALE, None,
                               f"no weight frame for {silent:.3f} s "
                               f"(> {cfg.stale_periods} periods of {cfg.period_s} s)")
                continue
            self._last_frame_t = now
            self._handle(msg)

    def _handle(self, msg: can.Message) -> None:
        """One weight frame → one reading."""
        cfg = self.config
        try:
            frame = decode_weight(msg, cfg.profile)
        except FrameError as exc:
            self._emit(self._last_grams(), ScaleState.INVALID, None, str(exc))
            return
        gap = 0 if self._last_src is None else (frame.seq - self._last_src - 1) % 256
        self._last_src = frame.seq
        state, detail = reading_state(frame, gap)
        self._emit(frame.grams, state, frame, detail)

    def poll(self, max_frames: int | None = None) -> int:
        """``receive_thread=False``: receive the frames waiting on the bus now (no
        blocking), foreign ones included (dropped), until ``max_frames`` weight frames
        were handled (default: until the bus is empty), and at most
        ``config.poll_max_frames`` frames in all (the rest waits for the next poll); the
        number of weight frames handled. An owner that knows how many frames were sent
        (a simulated transmitter) passes that and saves the final empty receive."""
        bus = self._bus
        if not self._polling or bus is None:
            raise NotConnected("ScaleDriver.poll: connect(), with receive_thread=False, first")
        n = 0
        profile = self.config.profile
        weight_id, heartbeat_id = profile.weight_cob_id, profile.heartbeat_cob_id
        tare_id = profile.tare_cob_id
        budget = self.config.poll_max_frames
        want = budget if max_frames is None else max_frames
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
                    logger.info("scale node %d: the bus is drained again", profile.node_id)
                return n
            arb = msg.arbitration_id
            if arb == weight_id:
                self._last_frame_t = time.monotonic()
                self._handle(msg)
                n += 1
            elif arb == heartbeat_id:
                self._on_heartbeat(msg)
            elif arb == tare_id:
                self._on_tare_frame(msg)
            else:
                self.foreign_frames += 1
        if n < want and not self._flooded:
            self._flooded = True
            logger.warning("scale node %d: a poll stopped after poll_max_frames = %d frames "
                           "(%d weight frames): the rest waits for the next poll",
                           profile.node_id, budget, n)
        return n

    def _on_heartbeat(self, msg: can.Message) -> None:
        """An NMT error-control frame: after a boot-up, start the transmitter again."""
        p = self.config.profile
        try:
            state = decode_heartbeat(msg, p)
        except FrameError as exc:
            logger.warning("scale node %d: %s", p.node_id, exc)
            return
        if state != NmtState.BOOT_UP:
            return
        self._last_src = None  # its counters restart with the boot
        self._last_tare_src = None
        self._tare_changed(1, "the transmitter booted (its tare is lost)")
        if not self.config.send_nmt_start:
            logger.warning("scale node %d booted (pre-operational); send_nmt_start is off",
                           p.node_id)
            return
        logger.info("scale node %d booted (pre-operational): NMT start sent again",
                     p.node_id)
        try:
            self._send(encode_nmt(NmtCommand.START, profile=p))
        except ScaleError as exc:
            logger.error("scale node %d: NMT start after boot-up failed: %s", p.node_id, exc)

    def _on_tare_frame(self, msg: can.Message) -> None:
        """The transmitter's acknowledge of a tare change: the tare identity moves on (by
        the changes its counter says happened since its last acknowledge)."""
        p = self.config.profile
        try:
            frame = decode_tare(msg, p)
        except FrameError as exc:
            logger.warning("scale node %d: %s; counted as a tare change", p.node_id, exc)
            self._tare_changed(1, "undecodable tare frame")
            return
        last, self._last_tare_src = self._last_tare_src, frame.seq
        changes = 1 if last is None else (frame.seq - last) % 256 or 1
        self._tare_changed(changes, f"tare {frame.tare_g:.2f} g, "
                                    f"tare {'active' if frame.tare_active else 'clear'}, "
                                    f"device counter {frame.seq}")

    def _tare_changed(self, changes: int, why: str) -> None:
        with self._cond:
            self._tare_seq += changes
            seq = self._tare_seq
        logger.info("scale node %d: tare changed (%s): tare identity now %d",
                    self.config.profile.node_id, why, seq)

    @property
    def tare_seq(self) -> int:
        """The tare identity now (see the module doc); readings carry it as ``tare_seq``."""
        with self._cond:
            return self._tare_seq

    # -- commands ------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        if self._bus is None:
            raise NotConnected("ScaleDriver: call connect() first")
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            raise ScaleError(f"cannot send {msg}: {exc}") from exc

    def _command(self, command: ScaleCommand, confirmed: Callable[[WeightReading], bool],
                 needs_stable: bool, timeout_s: float | None) -> WeightReading:
        timeout = self.config.confirm_timeout_s if timeout_s is None else timeout_s
        pending = self._begin(command, confirmed, needs_stable)
        # Confirmed by the transmitter's acknowledge and then its status bits, so that the
        # confirming reading carries the new tare's identity.
        reading = self.wait_reading(pending.confirms, timeout)
        if reading is None:
            raise pending.timed_out(timeout)
        return pending.done(reading)

    def _begin(self, command: ScaleCommand, confirmed: Callable[[WeightReading], bool],
               needs_stable: bool) -> PendingCommand:
        last = self.latest()
        if needs_stable and (last is None or last.state != ScaleState.OK):
            raise self._refused(
                f"{command.name} refused: scale is "
                f"{last.state if last else 'silent'}, not ok and stable"
                + (f" ({last.detail})" if last and last.detail else "")
            )
        pending = PendingCommand(self, command, confirmed, self.tare_seq)
        self._send(encode_command(command, profile=self.config.profile))
        return pending

    def _refused(self, message: str) -> TareRefused:
        logger.warning("scale node %d: %s", self.config.profile.node_id, message)
        return TareRefused(message)

    def tare(self, timeout_s: float | None = None) -> WeightReading:
        """Tare (net = 0 from now); the confirming reading. Refused while unstable."""
        return self._command(ScaleCommand.SET_TARE, _tared, True, timeout_s)

    def begin_tare(self) -> PendingCommand:
        """:meth:`tare` without waiting: the command is sent now (or refused now, while
        unstable); :meth:`PendingCommand.confirmation` tells when it is confirmed. For an
        owner that receives the frames itself (``receive_thread=False``), e.g. on a
        simulated clock, which has to advance the transmitter while it waits."""
        return self._begin(ScaleCommand.SET_TARE, _tared, True)

    def zero(self, timeout_s: float | None = None) -> WeightReading:
        """Set zero (gross); confirmed by the at-zero bit. Refused while unstable."""
        return self._command(
            ScaleCommand.SET_ZERO,
            lambda r: bool(self._latest_frame is not None and self._latest_frame.at_zero),
            True, timeout_s,
        )

    def clear_tare(self, timeout_s: float | None = None) -> WeightReading:
        """Back to gross weight; confirmed by the tare bit clearing."""
        return self._command(ScaleCommand.CLEAR_TARE, lambda r: not r.tared, False, timeout_s)
