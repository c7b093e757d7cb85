"""The emulated CAN weighing transmitter under the cup.

It runs on simulated time: the simulator feeds it the force sensor's vertical force at
every physics step (:meth:`EmulatedScale.add_force`) and calls :meth:`EmulatedScale.tick`
at every device period. Each tick averages the force over the period (an integrating
ADC), converts to grams, adds Gaussian noise, low-passes, quantises, applies zero and
tare, judges stability, and sends one weight frame built by ``drivers.scale.profile``
(the one place of the frame layout) on a python-can bus. Command frames (set zero, set
tare, clear tare) and NMT start/stop frames arriving on the bus are served at each tick;
a tare or zero is refused while the reading is unstable, as on the real device.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from drivers.errors import FrameError
from drivers.resources import track, untrack
from drivers.scale.profile import (
    NmtCommand,
    ScaleCommand,
    ScaleProfile,
    decode_command,
    decode_nmt,
    encode_weight,
)
from sim.config import ScaleConfig
from sim.errors import SimError

__all__ = ["EmulatedScale", "ScaleReading"]

_G_M_S2 = 9.81


@dataclass(frozen=True)
class ScaleReading:
    """One device sample. ``net_g`` is what the frame carries (net of zero and tare,
    quantised); ``gross_g`` is after zero, before tare; ``true_g`` is the noiseless,
    unfiltered mean of the force sensor over the period (gross, for tests)."""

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


class EmulatedScale:
    """A CiA-461-style weighing transmitter fed by a MuJoCo force sensor."""

    def __init__(self, config: ScaleConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.profile = ScaleProfile(node_id=config.node_id)
        self._rng = rng
        self._bus: can.BusABC | None = None
        self.period_s = 1.0 / config.rate_hz
        self._window = max(2, round(config.stable_window_s * config.rate_hz))
        self._reset_state()

    def restart(self, rng: np.random.Generator) -> None:
        """As if just opened, with noise stream ``rng``: filter, zero, tare, counters and
        sequence cleared; frames waiting on the bus are dropped unserved (a bus opened
        now would not have received them)."""
        while self._bus is not None and self._bus.recv(timeout=0.0) is not None:
            pass
        self._rng = rng
        self._reset_state()

    def _reset_state(self) -> None:
        self._force_sum = 0.0
        self._force_n = 0
        self._filtered: float | None = None
        self._history: deque[float] = deque(maxlen=self._window)
        self._zero_g = 0.0
        self._tare_g = 0.0
        self._tare_active = False
        self._seq = 0
        self._cold = True
        self.streaming = self.config.autostart
        self.reading: ScaleReading | None = None
        self.frames_sent = 0
        self.refused_commands = 0

    # -- lifecycle -----------------------------------------------------------------
    def open(self) -> None:
        """Open the CAN bus (if configured)."""
        if self._bus is not None or self.config.interface is None:
            return
        try:
            bus = can.Bus(interface=self.config.interface, channel=self.config.can_channel,
                          receive_own_messages=False)
        except (can.CanError, OSError, ValueError) as exc:
            hint = ""
            if self.config.interface == "udp_multicast":
                hint = (" (python-can's udp_multicast needs the msgpack package and an "
                        "interface with multicast, e.g. `ip link set lo multicast on` plus "
                        "a route for 224.0.0.0/4; channel is an IPv4/IPv6 multicast group "
                        "such as '239.74.163.2')")
            raise SimError(
                f"cannot open the emulated scale's CAN bus interface="
                f"{self.config.interface!r} channel={self.config.can_channel!r}: {exc}{hint}"
            ) from exc
        self._bus = bus
        track(bus, "can-bus", f"emulated scale {self.config.interface}:{self.config.can_channel}")

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            finally:
                untrack(bus)

    # -- physics input ---------------------------------------------------------------
    def add_force(self, force_up_n: float) -> None:
        """One physics step's vertical force of the platform on the cup, newtons."""
        self._force_sum += force_up_n
        self._force_n += 1

    # -- device behaviour --------------------------------------------------------------
    @property
    def stable(self) -> bool:
        h = self._history
        return len(h) == h.maxlen and (max(h) - min(h)) <= self.config.stable_band_g

    def _quantise(self, grams: float) -> float:
        res = self.config.resolution_g
        return round(grams / res) * res

    def set_zero(self) -> bool:
        """Zero the scale at the present (gross) load; refused while unstable."""
        if not self.stable or self._filtered is None:
            self.refused_commands += 1
            return False
        self._zero_g = self._filtered
        self._tare_g = 0.0
        self._tare_active = False
        return True

    def set_tare(self) -> bool:
        """Tare the present load (net reads 0 from now on); refused while unstable."""
        if not self.stable or self._filtered is None:
            self.refused_commands += 1
            return False
        self._tare_g = self._filtered - self._zero_g
        self._tare_active = True
        return True

    def clear_tare(self) -> bool:
        self._tare_g = 0.0
        self._tare_active = False
        return True

    def _serve_bus(self) -> None:
        bus = self._bus
        if bus is None:
            return
        while True:
            msg = bus.recv(timeout=0.0)
            if msg is None:
                return
            if msg.arbitration_id == self.profile.command_cob_id:
                try:
                    cmd = decode_command(msg, self.profile)
                except FrameError:
                    continue
                if cmd.channel != self.config.channel_number:
                    continue
                if cmd.command == ScaleCommand.SET_TARE:
                    self.set_tare()
                elif cmd.command == ScaleCommand.SET_ZERO:
                    self.set_zero()
                elif cmd.command == ScaleCommand.CLEAR_TARE:
                    self.clear_tare()
            elif msg.arbitration_id == self.profile.nmt_cob_id:
                try:
                    nmt = decode_nmt(msg, self.profile)
                except FrameError:
                    continue
                if nmt.addresses(self.profile.node_id):
                    if nmt.command == NmtCommand.START:
                        self.streaming = True
                    elif nmt.command in (NmtCommand.STOP, NmtCommand.PRE_OPERATIONAL):
                        self.streaming = False

    def tick(self, t_s: float) -> ScaleReading:
        """One device period ended at sim time ``t_s``: sample, filter, send a frame."""
        cfg = self.config
        n = max(self._force_n, 1)
        true_g = self._force_sum / n / _G_M_S2 * 1000.0
        self._force_sum, self._force_n = 0.0, 0
        noisy = true_g + (self._rng.normal(0.0, cfg.noise_std_g) if cfg.noise_std_g else 0.0)
        if self._filtered is None or cfg.filter_time_constant_s == 0.0:
            self._filtered = noisy
        else:
            alpha = self.period_s / (cfg.filter_time_constant_s + self.period_s)
            self._filtered += alpha * (noisy - self._filtered)
        self._history.append(self._filtered)
        self._serve_bus()
        gross = self._quantise(self._filtered - self._zero_g)
        net = self._quantise(gross - self._tare_g) if self._tare_active else gross
        overload = gross > cfg.capacity_g
        underload = gross < -0.02 * cfg.capacity_g
        at_zero = abs(net) < cfg.resolution_g / 2
        stable = self.stable
        bits = self.profile.status_bits
        status = bits.word(underload=underload, overload=overload, at_zero=at_zero,
                           stable=stable, tare_active=self._tare_active,
                           cold_start=self._cold)
        reading = ScaleReading(
            t_s=t_s, net_g=net, gross_g=gross, true_g=true_g, stable=stable,
            tare_active=self._tare_active, overload=overload, underload=underload,
            at_zero=at_zero, seq=self._seq, status=status,
        )
        self.reading = reading
        if self.streaming:
            if self._bus is not None:
                weight = max(min(net, 2e7), -2e7) if math.isfinite(net) else 0.0
                msg = encode_weight(weight, status=status, seq=self._seq,
                                    channel=cfg.channel_number, profile=self.profile)
                try:
                    self._bus.send(msg)
                except can.CanError as exc:
                    raise SimError(f"emulated scale could not send {msg!r}: {exc}") from exc
                self.frames_sent += 1
            self._seq = (self._seq + 1) % 256
            self._cold = False
        return reading
