"""The physical world around the fake Baxter, for the robot cell's end-to-end tests: the
fake Baxter does not pour, so a small test-side model pours for it. The bottle's flow grows
with its tilt (forward kinematics of the commanded pose, the planner's tilt convention),
the cup collects it on an emulated CAN transmitter on python-can's virtual bus, and the
operator's step between pours (empty the cup, refill the bottle) resets the model. The
turntable is the emulated CiA 402 drive (drivers/turntable/emulator.py) on the same bus, read
by a turntable node (``baxter-pour turntable``'s) that publishes its state to the cell.

Run as a script, it is a robot cell's whole lab in one process:
``python tests/robot_world.py CONFIG BAXTER_PORT TURNTABLE_PORT`` starts the fake Baxter on
loopback ``BAXTER_PORT``, the transmitter and the drive on the config's virtual channel and
the turntable node listening on ``TURNTABLE_PORT``, then runs
``baxter-pour cell --robot --config CONFIG`` (the cell's own command line) in the same
process, so the cell's scale driver and the transmitter share the virtual bus.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from baxter_pour.cell.operator import OperatorDesk
from drivers.baxter.fake import FakeBaxter
from drivers.link.session import LinkSession, SessionConfig, loopback_endpoint
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.turntable.emulator import DriveModel, EmulatedDrive
from drivers.turntable.node import TurntableConfig, TurntableNode
from trajectories.cell import CellGeometry
from trajectories.robot import load_arm

#: The empty cup on the scale, g (tared away before each pour).
CUP_G = 212.0
#: A full bottle, g.
BOTTLE_G = 450.0
#: Below this tilt (rad) nothing flows; above it the flow grows linearly.
TILT_FLOW_START_RAD = 1.0
#: Flow per rad of tilt beyond the start, g/s.
FLOW_G_S_PER_RAD = 70.0
#: The load reads stable once nothing flowed for this long, s.
STABLE_AFTER_S = 0.1


class PouringWorld:
    """The liquid: ``on_command(positions)`` after each command the fake Baxter obeys
    (a monotone response: more tilt for longer pours more); ``refill()`` is the
    operator's step."""

    def __init__(self, device: EmulatedTransmitter, geometry: CellGeometry | None = None
                 ) -> None:
        self.geometry = geometry or CellGeometry()
        self.arm = load_arm(self.geometry.bottle)
        self.device = device
        self.turntable: EmulatedDrive | None = None
        """The emulated drive the cup rides on (set by :func:`lab`)."""
        self.lock = threading.Lock()
        self.refill()

    def refill(self) -> None:
        """The operator empties the cup and refills the bottle; returns once the
        transmitter has measured the emptied cup (two frames later: its filtered value is
        what a tare takes)."""
        with self.lock:
            self.bottle_g = BOTTLE_G
            self.cup_g = 0.0
            self._last_t: float | None = None
            self._last_flow_t = 0.0
            frames = self.device.frames_sent
            self.device.set_load(CUP_G, stable=True)
        deadline = time.monotonic() + 2.0
        while self.device.frames_sent < frames + 2 and time.monotonic() < deadline:
            threading.Event().wait(self.device.period_s / 2)

    def tilt_rad(self, q: Any) -> float:
        R, _ = self.arm.spout_fk_batch(np.atleast_2d(np.asarray(q, dtype=float)))
        z = R[0, :, 2]
        return float(np.arctan2(z @ self.geometry.pour_direction_in_world, z[2]))

    def on_command(self, q_left: Any) -> None:
        now = time.monotonic()
        tilt = self.tilt_rad(q_left)
        with self.lock:
            dt = 0.0 if self._last_t is None else min(now - self._last_t, 0.05)
            self._last_t = now
            flow = FLOW_G_S_PER_RAD * max(0.0, tilt - TILT_FLOW_START_RAD) * dt
            flow = min(flow, self.bottle_g)
            if flow > 0:
                self._last_flow_t = now
            self.bottle_g -= flow
            self.cup_g += flow
            stable = now - self._last_flow_t >= STABLE_AFTER_S
            self.device.set_load(CUP_G + self.cup_g, stable=stable)


class PouringBaxter(FakeBaxter):
    """The fake Baxter with the world poured by its left arm's commanded pose."""

    world: PouringWorld | None = None
    _LEFT = tuple(f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        super()._on_cmd(sample)
        if self.world is not None and self.enabled:
            with self._lock:
                q = [self.q[n] for n in self._LEFT]
            self.world.on_command(q)


@contextlib.contextmanager
def refill_on_confirm(world: PouringWorld) -> Iterator[None]:
    """The operator's physical step: before a cell's operator step is confirmed, the cup
    is emptied and the bottle refilled (in this process's cells)."""
    original = OperatorDesk.wait_for_operator

    def wait(self: OperatorDesk, reason: str, **kw: Any) -> str:
        world.refill()  # what the operator does before confirming
        return original(self, reason, **kw)

    OperatorDesk.wait_for_operator = wait  # type: ignore[method-assign]
    try:
        yield
    finally:
        OperatorDesk.wait_for_operator = original  # type: ignore[method-assign]


@contextlib.contextmanager
def turntable_node(channel: str, port: int, geometry: CellGeometry, *, cell: str = "lab1",
                   phase_rad: float = 0.0) -> Iterator[EmulatedDrive]:
    """The emulated drive (turning at the geometry's speed from ``phase_rad``) on the
    virtual CAN ``channel`` and a turntable node publishing its state for ``cell`` from a
    session listening on loopback ``port`` (the cell's config connects to it)."""
    drive = EmulatedDrive(DriveModel(channel=channel, speed_rad_s=geometry.turntable_speed_rad_s,
                                     phase_rad=phase_rad))
    session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell,
                          node="turntable")
    with drive, session, TurntableNode(TurntableConfig(interface="virtual", channel=channel),
                                       session, cell):
        yield drive


@contextlib.contextmanager
def lab(channel: str, baxter_port: int, geometry: CellGeometry | None = None, *,
        turntable_port: int | None = None, phase_rad: float = 0.0
        ) -> Iterator[tuple[PouringBaxter, PouringWorld]]:
    """The fake Baxter on ``baxter_port`` and the pouring world on the virtual CAN
    ``channel``, the operator's refills included; with ``turntable_port``, the turntable
    (:func:`turntable_node`, in ``world.turntable``)."""
    geometry = geometry or CellGeometry()
    device = EmulatedTransmitter(TransmitterConfig.exact(can_channel=channel, rate_hz=50.0),
                                 real_time=True)
    with contextlib.ExitStack() as stack:
        drive = (None if turntable_port is None else stack.enter_context(
            turntable_node(f"{channel}-turntable", turntable_port, geometry,
                           phase_rad=phase_rad)))
        with PouringBaxter(baxter_port, home_rad=geometry.home_q_rad) as fake, device:
            world = PouringWorld(device, geometry)
            world.turntable = drive
            fake.world = world
            with refill_on_confirm(world):
                yield fake, world


def main(argv: list[str]) -> int:
    from baxter_pour.cli import main as cli_main

    config, baxter_port, turntable_port = Path(argv[0]), int(argv[1]), int(argv[2])
    channel = tomllib.loads(config.read_text())["scale"]["channel"]
    with lab(channel, baxter_port, turntable_port=turntable_port):
        return cli_main(["cell", "--robot", "--config", str(config), *argv[3:]])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
