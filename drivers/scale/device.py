"""An emulated CAN weighing transmitter speaking :mod:`drivers.scale.profile`'s frames.

For tests and the simulated cell: it sends a weight frame every ``period_s`` on a
python-can bus (``virtual`` in one process, ``udp_multicast`` across processes) once
started by an NMT start frame, and obeys the command frames: set tare / set zero only
while stable (a real transmitter refuses them in motion: no confirmation follows), clear
tare always. The load (gross grams) and the fault bits are set by the owner — the MuJoCo
cell feeds it the simulated force.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Self

import can

from drivers import resources
from drivers.errors import FrameError
from drivers.scale.profile import (
    DEFAULT_PROFILE,
    ScaleCommand,
    ScaleProfile,
    decode_command,
    decode_nmt,
    encode_weight,
)
from drivers.worker import Worker

__all__ = ["VirtualScaleConfig", "VirtualScaleDevice"]


@dataclass(frozen=True)
class VirtualScaleConfig:
    interface: str = "virtual"
    channel: str = "baxter-pour-scale"
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    profile: ScaleProfile = DEFAULT_PROFILE
    period_s: float = 0.02
    operational: bool = False
    """Start streaming without waiting for an NMT start."""
    zero_band_g: float = 0.5
    """|weight| within this band sets the at-zero bit."""


class VirtualScaleDevice:
    def __init__(self, config: VirtualScaleConfig) -> None:
        self.config = config
        self.load_g = 0.0
        self.stable = True
        self.overload = False
        self.underload = False
        self.invalid = False
        self.silent = False
        """True: stop sending frames (the driver must report STALE)."""
        self.skip_next = 0
        """Skip this many sequence numbers (the driver must report COUNTER_GAP)."""
        self._zero_g = 0.0
        self._tare_g: float | None = None
        self._seq = 0
        self._cold = True
        self.operational = config.operational
        self.commands: list[ScaleCommand] = []
        self._lock = threading.Lock()
        self._worker = Worker("virtual-scale", self._run)
        self._bus: can.BusABC | None = None

    def open(self) -> Self:
        c = self.config
        self._bus = can.Bus(interface=c.interface, channel=c.channel, **c.bus_kwargs)
        resources.track(self._bus, "can-bus", f"virtual scale {c.channel}")
        resources.track(self, "virtual-scale", c.channel)
        self._worker.start()
        return self

    def close(self) -> None:
        self._worker.stop()
        if self._bus is not None:
            self._bus.shutdown()
            resources.untrack(self._bus)
            self._bus = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_load(self, grams: float, *, stable: bool = True) -> None:
        with self._lock:
            self.load_g = grams
            self.stable = stable

    def _frame(self) -> can.Message:
        p = self.config.profile
        with self._lock:
            gross = self.load_g - self._zero_g
            net = gross - self._tare_g if self._tare_g is not None else gross
            status = p.status_bits.word(
                underload=self.underload, overload=self.overload,
                at_zero=abs(gross) <= self.config.zero_band_g, stable=self.stable,
                tare_active=self._tare_g is not None, invalid=self.invalid,
                cold_start=self._cold,
            )
            self._cold = False
            self._seq = (self._seq + 1 + self.skip_next) % 256
            self.skip_next = 0
            return encode_weight(net, status=status, seq=self._seq, profile=p)

    def _handle(self, msg: can.Message) -> None:
        p = self.config.profile
        if msg.arbitration_id == p.nmt_cob_id:
            try:
                nmt = decode_nmt(msg, p)
            except FrameError:
                return
            if nmt.addresses(p.node_id):
                self.operational = nmt.command == nmt.command.START
        elif msg.arbitration_id == p.command_cob_id:
            try:
                cmd = decode_command(msg, p).command
            except FrameError:
                return
            self.commands.append(cmd)
            with self._lock:
                if cmd == ScaleCommand.CLEAR_TARE:
                    self._tare_g = None
                elif self.stable and not (self.invalid or self.overload or self.underload):
                    if cmd == ScaleCommand.SET_TARE:
                        self._tare_g = self.load_g - self._zero_g
                    elif cmd == ScaleCommand.SET_ZERO:
                        self._zero_g = self.load_g
                        self._tare_g = None

    def _run(self) -> None:
        assert self._bus is not None
        period = self.config.period_s
        while not self._worker.stop_event.is_set():
            msg = self._bus.recv(timeout=period)
            if msg is not None:
                self._handle(msg)
                continue
            if self.operational and not self.silent:
                self._bus.send(self._frame())
