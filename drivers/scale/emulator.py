"""The emulated CAN weighing transmitter: the ONE model of the device, for the simulated
cell, the tests and the ``scale --emulate`` command.

It speaks :mod:`drivers.scale.profile`'s frames on a python-can bus (``virtual`` in one
process; ``socketcan`` on a local vcan for the opt-in test; nothing leaves the host). Each
device period (:meth:`EmulatedTransmitter.tick`) it averages the load samples of the
period (an integrating ADC), adds Gaussian noise, low-passes, judges motion, quantises,
applies zero and tare and, when operational, sends one weight frame. Two ways to drive it:

- on simulated time: the owner feeds samples (:meth:`~EmulatedTransmitter.add_sample`;
  ``sim.scale`` converts the MuJoCo force sensor's newtons) and calls ``tick(t_s)`` at
  every period — readings are exactly in step with the sim's clock;
- in real time (``real_time=True``): a background loop ticks every period on the
  monotonic clock and serves commands as they arrive; the owner sets the load
  (:meth:`~EmulatedTransmitter.set_load`) and injects faults (``overload``, ``underload``,
  ``invalid``, ``silent``, ``skip_next``) — what the driver tests need.

How it behaves, and where each behaviour comes from (the facts are DESIGN.md's "CAN
scale" section, from the Flintec PC6D's CANopen manual, unless another source is named):

- NMT: after every boot (open, :meth:`~EmulatedTransmitter.restart`) it sends the CiA 301
  boot-up frame on ``0x700 + node_id`` and stays *pre-operational* — no weight frames —
  until an NMT start addressed to it (CiA 301's NMT state machine; the PC6D boots the same
  way). ``TransmitterConfig.autostart`` models a node configured to start itself (CiA 302's
  NMT start-up object 0x1F80), off by default.
- commands: ``[channel, command]`` on ``0x200 + node_id``; a command for another weighing
  channel than ``channel_number`` is not for this transmitter and is ignored.
- a tare or zero is refused while the reading is unstable (the PC6D: "a tare is refused
  while unstable"); also while faulted (overload, underload, invalid), where the gross
  weight it would store is not a weight. A refused command sends nothing back: the
  driver sees no confirming status bit. Clear tare is always obeyed.
- every tare, zero or clear it carries out — commanded on the bus or called directly (a
  button on the device: :meth:`~EmulatedTransmitter.set_tare`, ``set_zero``,
  ``clear_tare``) — is acknowledged with a tare-change frame on ``0x380 + node_id`` (the
  PC6D's TPDO3 "on every tare change") carrying its tare-change counter, when operational;
  the counter counts every change, so one made while it sent nothing shows as a skip.
- at zero (status 0x0008) is judged on the *gross* weight (after zero, before tare), as
  the PC6D's zero bit is: within a quarter of a division of zero (``zero_band_g``, the
  centre-of-zero band of OIML R 76-1's zero indicator, ±0.25 e).
- the sequence byte is this profile's, not the PC6D's (its fourth byte is a constant 0):
  it counts frames from 0, the first frame after a boot, wrapping at 256.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal, Self

import can
import numpy as np

from drivers import resources
from drivers.errors import FrameError, ScaleConfigError, ScaleError
from drivers.scale.driver import ScaleConfig
from drivers.scale.profile import (
    DEFAULT_PROFILE,
    NmtCommand,
    NmtState,
    ScaleCommand,
    ScaleProfile,
    decode_command,
    decode_nmt,
    encode_heartbeat,
    encode_tare,
    encode_weight,
)
from drivers.worker import Worker

__all__ = ["EmulatedTransmitter", "ScaleReading", "TransmitterConfig"]

logger = logging.getLogger(__name__)

#: The interfaces an emulated transmitter may use: both stay on this host.
INTERFACES = ("virtual", "socketcan")
#: The weight a frame can carry here, grams (a clipped int32 of counts; see the profile).
_FRAME_LIMIT_G = 2e7
#: Underload below this fraction of the capacity under zero (gross).
_UNDERLOAD_FRACTION = 0.02
#: The device's rate range (DESIGN.md's link table: 20–100 Hz; the PC6D's default 20 Hz).
_RATE_RANGE_HZ = (20.0, 100.0)


def _check(name: str, value: float, *, positive: bool) -> None:
    if (not isinstance(value, int | float) or not math.isfinite(value)
            or value < 0 or (positive and value == 0)):
        bound = "> 0" if positive else ">= 0"
        raise ScaleConfigError(f"{name}={value!r} must be a finite number {bound}")


@dataclass(frozen=True)
class TransmitterConfig:
    """The emulated transmitter: its signal chain, its CANopen identity and its bus.

    Per period (``1 / rate_hz``): the mean of the load samples → + Gaussian noise of
    ``noise_std_g`` → first-order low-pass (``filter_time_constant_s``, 0 = none) →
    stable while the filtered value stayed within ``stable_band_g`` for
    ``stable_window_s`` → quantised to ``resolution_g`` → minus zero and tare. Overload
    above ``capacity_g`` (gross). ``profile``: the frame layout and node id.
    ``interface``/``can_channel``: python-can's (``interface=None`` sends nothing: the
    readings are still computed). ``tare_on_open``: the owner tares the empty platform
    once it is stable after opening (the simulated cell does). ``serve_max_frames``: the
    most received frames (of any id) one tick serves, so that a flood on the bus cannot
    hold up the period's frame (the rest is served at the next tick).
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
    profile: ScaleProfile = DEFAULT_PROFILE
    channel_number: int = 0
    interface: Literal["virtual", "socketcan"] | None = "virtual"
    can_channel: str = "baxter-pour-scale"
    autostart: bool = False
    tare_on_open: bool = True
    serve_max_frames: int = 10_000

    def __post_init__(self) -> None:
        _check("rate_hz", self.rate_hz, positive=True)
        lo, hi = _RATE_RANGE_HZ
        if not lo <= self.rate_hz <= hi:
            raise ScaleConfigError(
                f"rate_hz={self.rate_hz!r} is outside the device's {lo:g}–{hi:g} Hz")
        for name in ("noise_std_g", "filter_time_constant_s"):
            _check(name, getattr(self, name), positive=False)
        for name in ("resolution_g", "stable_window_s", "stable_band_g", "capacity_g"):
            _check(name, getattr(self, name), positive=True)
        if (not isinstance(self.serve_max_frames, int) or isinstance(self.serve_max_frames, bool)
                or self.serve_max_frames < 1):
            raise ScaleConfigError(
                f"serve_max_frames={self.serve_max_frames!r} must be an integer >= 1")
        if not isinstance(self.channel_number, int) or not 0 <= self.channel_number <= 0xFF:
            raise ScaleConfigError(f"channel_number={self.channel_number!r} is not a byte")
        if self.interface is not None and self.interface not in INTERFACES:
            raise ScaleConfigError(
                f"interface={self.interface!r} must be one of {INTERFACES} or None "
                "(an emulated transmitter stays on this host)")

    @classmethod
    def exact(cls, profile: ScaleProfile = DEFAULT_PROFILE, **overrides: Any) -> Self:
        """A transmitter without noise, filter or coarse quantisation (one profile count):
        every frame carries the load exactly (tests, ``scale --emulate``)."""
        ideal = cls(profile=profile, noise_std_g=0.0, filter_time_constant_s=0.0,
                    resolution_g=1.0 / profile.counts_per_gram)
        return dataclasses.replace(ideal, **overrides)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def driver_config(self, **overrides: Any) -> ScaleConfig:
        """The driver's config for reading this transmitter: its bus, profile and frame
        period, derived here so that neither side states them twice."""
        if self.interface is None:
            raise ScaleConfigError("interface=None: this transmitter sends on no bus")
        derived = ScaleConfig(interface=self.interface, channel=self.can_channel,
                              profile=self.profile, period_s=self.period_s)
        return dataclasses.replace(derived, **overrides)

    @property
    def node_id(self) -> int:
        return self.profile.node_id

    @property
    def zero_band_g(self) -> float:
        """|gross| within this is "at zero": a quarter of a division."""
        return 0.25 * self.resolution_g


@dataclass(frozen=True)
class ScaleReading:
    """One device sample. ``net_g`` is what the frame carries (net of zero and tare,
    quantised); ``gross_g`` is after zero, before tare; ``true_g`` is the noiseless,
    unfiltered mean of the load samples over the period (gross, for tests)."""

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


class EmulatedTransmitter:
    """The emulated weighing transmitter (see the module doc).

    ``rng``: the noise stream (default: a fixed seed). ``real_time``: tick on the
    monotonic clock in a background loop from :meth:`open` to :meth:`close`.
    """

    def __init__(self, config: TransmitterConfig, rng: np.random.Generator | None = None,
                 *, real_time: bool = False) -> None:
        self.config = config
        self.profile = config.profile
        self.period_s = config.period_s
        self.real_time = real_time
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._window = max(2, round(config.stable_window_s * config.rate_hz))
        self._bus: can.BusABC | None = None
        self._lock = threading.RLock()
        self._worker = Worker(f"emulated-scale-{config.can_channel}", self._run)
        self.reset_inputs()
        self._boot()

    def reset_inputs(self) -> None:
        """The owner-set inputs and injected faults as a new transmitter has them (no load,
        motion judged from the signal, no fault, no command seen): what a reboot keeps
        (the load stays on the platform), and a new cell does not."""
        with self._lock:
            self._reset_inputs()

    def _reset_inputs(self) -> None:
        self.load_g = 0.0
        """The load when no samples arrive in a period (:meth:`set_load`), grams."""
        self._stable_override: bool | None = None
        self.overload = False
        self.underload = False
        self.invalid = False
        self.silent = False
        """True: send no frames (the driver must report STALE)."""
        self.skip_next = 0
        """Skip this many sequence numbers (the driver must report COUNTER_GAP)."""
        self.commands: list[ScaleCommand] = []
        """Every command frame addressed to this transmitter, obeyed or refused."""

    def _boot(self) -> None:
        """Power-up state: filter, zero, tare, counters cleared, pre-operational."""
        self._sample_sum = 0.0
        self._sample_n = 0
        self._filtered: float | None = None
        self._history: deque[float] = deque(maxlen=self._window)
        self._zero_g = 0.0
        self._tare_g = 0.0
        self._tare_active = False
        self.tare_changes = 0
        """Tares, zeros and clears carried out since the boot (the TPDO3 counter)."""
        self._seq = 0
        self._cold = True
        self.streaming = self.config.autostart
        """NMT operational: weight frames go out."""
        self.reading: ScaleReading | None = None
        self.frames_sent = 0
        self.refused_commands = 0
        self._flooded = False
        self.frames_served = 0
        """Frames received from the bus (any id, for this node or not) since the boot."""
        if self._bus is not None:
            self._send(encode_heartbeat(NmtState.BOOT_UP, self.profile))

    # -- lifecycle -----------------------------------------------------------------------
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
            resources.track(bus, "can-bus", f"emulated scale {c.interface}:{c.can_channel}")
            self._send(encode_heartbeat(NmtState.BOOT_UP, self.profile))
        if self.real_time and not self._worker.running:
            resources.track(self, "emulated-scale", c.can_channel)
            self._worker.start()
        return self

    def close(self) -> None:
        self._worker.stop()
        resources.untrack(self)
        bus, self._bus = self._bus, None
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
        state and a boot-up frame; the driver has to start it again."""
        with self._lock:
            while self._bus is not None and self._bus.recv(timeout=0.0) is not None:
                pass
            if rng is not None:
                self._rng = rng
            self._boot()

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
            logger.warning("emulated scale node %d: %s refused (%s)", self.profile.node_id,
                           what, reason)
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

    def _acknowledge(self) -> None:
        """The tare changed: count it, and send the tare-change frame when operational."""
        self.tare_changes += 1
        if self._bus is None or not self.streaming or self.silent:
            return
        status = self.profile.status_bits.word(stable=self.stable,
                                               tare_active=self._tare_active)
        self._send(encode_tare(self._quantise(self._tare_g), status=status,
                               seq=self.tare_changes % 256,
                               channel=self.config.channel_number, profile=self.profile))

    def _handle(self, msg: can.Message) -> None:
        """One received frame: an NMT command or a scale command addressed to us."""
        p = self.profile
        if msg.arbitration_id == p.nmt_cob_id:
            try:
                nmt = decode_nmt(msg, p)
            except FrameError:
                return
            if nmt.addresses(p.node_id):
                with self._lock:
                    if nmt.command == NmtCommand.START:
                        self.streaming = True
                    elif nmt.command in (NmtCommand.STOP, NmtCommand.PRE_OPERATIONAL):
                        self.streaming = False
                    elif nmt.command in (NmtCommand.RESET_NODE,
                                         NmtCommand.RESET_COMMUNICATION):
                        self._boot()
        elif msg.arbitration_id == p.command_cob_id:
            try:
                cmd = decode_command(msg, p)
            except FrameError:
                return
            if cmd.channel != self.config.channel_number:
                return
            self.commands.append(cmd.command)
            if cmd.command == ScaleCommand.SET_TARE:
                self.set_tare()
            elif cmd.command == ScaleCommand.SET_ZERO:
                self.set_zero()
            else:
                self.clear_tare()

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
                                self.profile.node_id)
                return
            self.frames_served += 1
            self._handle(msg)
        if not self._flooded:  # one line per flood, not one per period
            self._flooded = True
            logger.warning("emulated scale node %d: serve_max_frames = %d frames served in "
                           "one period, the rest waits for the next (bus flooded)",
                           self.profile.node_id, limit)

    def _send(self, msg: can.Message) -> None:
        assert self._bus is not None
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            raise ScaleError(f"emulated scale could not send {msg!r}: {exc}") from exc

    def tick(self, t_s: float) -> ScaleReading:
        """One device period ended at time ``t_s``: sample, filter, serve the commands
        that arrived, send a frame (when operational); the period's reading."""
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
            return self._emit(t_s, true_g)

    def _emit(self, t_s: float, true_g: float) -> ScaleReading:
        cfg = self.config
        raw_gross = self._gross()
        gross = self._quantise(raw_gross)
        net = self._quantise(gross - self._tare_g) if self._tare_active else gross
        fault = self._faulted()
        stable = self.stable
        at_zero = abs(raw_gross) <= cfg.zero_band_g
        status = self.profile.status_bits.word(
            underload=fault == "underload", overload=fault == "overload", at_zero=at_zero,
            stable=stable, tare_active=self._tare_active, invalid=self.invalid,
            cold_start=self._cold,
        )
        reading = ScaleReading(
            t_s=t_s, net_g=net, gross_g=gross, true_g=true_g, stable=stable,
            tare_active=self._tare_active, overload=fault == "overload",
            underload=fault == "underload", at_zero=at_zero, seq=self._seq, status=status,
        )
        self.reading = reading
        if self.streaming and not self.silent:
            if self._bus is not None:
                weight = (max(min(net, _FRAME_LIMIT_G), -_FRAME_LIMIT_G)
                          if math.isfinite(net) else 0.0)
                self._send(encode_weight(weight, status=status, seq=self._seq,
                                         channel=cfg.channel_number, profile=self.profile))
                self.frames_sent += 1
            self._seq = (self._seq + 1 + self.skip_next) % 256
            self.skip_next = 0
            self._cold = False
        return reading

    def _run(self) -> None:
        """Real time: serve commands as they arrive, tick at every period. The frames are
        served here, one at a time with the deadline checked between them, so no bus load
        delays a tick by more than one frame's handling."""
        stop = self._worker.stop_event
        deadline = time.monotonic() + self.period_s
        while not stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining > 0.0:
                msg = self._bus.recv(timeout=remaining) if self._bus is not None else None
                if msg is not None:
                    self.frames_served += 1
                    self._handle(msg)
                elif self._bus is None:
                    stop.wait(remaining)
                continue
            now = time.monotonic()
            deadline += self.period_s
            if deadline <= now:  # fell behind (a stall): the next period from now
                deadline = now + self.period_s
            try:
                self._tick(now, serve=False)
            except ScaleError as exc:
                logger.error("emulated scale node %d: %s", self.profile.node_id, exc)
