"""The scale under the cup: the drivers layer's one emulated transmitter
(:class:`drivers.scale.emulator.EmulatedTransmitter`) fed by the MuJoCo force sensor.

The simulator adds the sensor's vertical force at every physics step
(:meth:`EmulatedScale.add_force`, newtons → grams) and calls ``tick(t_s)`` at every
device period on sim time; everything else — filter, motion, zero/tare, NMT, frames — is
the transmitter's. Its errors reach the simulator's callers as :class:`~sim.errors.SimError`.
"""

from __future__ import annotations

import logging
from typing import Self

import numpy as np

from drivers.errors import ScaleError
from drivers.scale.emulator import EmulatedTransmitter, ScaleReading
from sim.errors import SimError
from sim.liquid import G_M_S2

__all__ = ["EmulatedScale", "ScaleReading"]

logger = logging.getLogger(__name__)


class EmulatedScale(EmulatedTransmitter):
    """The transmitter on simulated time (no thread: the simulator ticks it)."""

    def add_force(self, force_up_n: float) -> None:
        """One physics step's vertical force of the platform on the cup, newtons."""
        self.add_sample(force_up_n / G_M_S2 * 1000.0)

    def open(self) -> Self:
        try:
            return super().open()
        except ScaleError as exc:
            raise SimError(str(exc)) from exc

    def restart(self, rng: np.random.Generator | None = None, *, reboot: bool = True) -> None:
        """A new cell's scale (:meth:`PourSim.reset`) with noise stream ``rng``, and no
        input or fault injected before the reset survives it. ``reboot``: power-cycled,
        as a newly opened sim's (boot-up, pre-operational, SDO settings lost); False: the
        transmitter stays powered and only its weighing starts over
        (:meth:`~drivers.scale.emulator.EmulatedTransmitter.restart_signal`), as in a lab
        cell between pours."""
        with self._lock:
            if reboot:
                super().restart(rng)
            else:
                self.restart_signal(rng)
            self.reset_inputs()

    def tick(self, t_s: float) -> ScaleReading:
        try:
            return super().tick(t_s)
        except ScaleError as exc:
            logger.error("emulated scale at sim time %.3f s: %s", t_s, exc)
            raise SimError(str(exc)) from exc
