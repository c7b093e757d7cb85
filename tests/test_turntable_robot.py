"""Issue 14's turntable check: a pour in the robot cell (the fake Baxter, the emulated scale
and the emulated CiA 402 drive read by a turntable node: tests/robot_world.py) lands in the
cup at three different table phases, and misses when the cell ignores the turntable.

"Lands in the cup": during the tilt's hold, the spout position from the joint positions the
fake Baxter received (forward kinematics, trajectories.robot) is over the cup's opening,
the cup placed by the EMULATED DRIVE's own angle at the instant each command arrived (not
by the plan), within the opening's radius."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
from test_robot_campaign import SHORT, ZenohOperator, robot_cell
from test_turntable import wait_until

from baxter_pour.trial import TrialStatus
from drivers.errors import TurntableStale
from trajectories.cell import CellGeometry

#: Table phases set on the drive just before each pour, rad (the stream starts a little
#: later, the table turning meanwhile).
PHASES_RAD = (-2.0, 0.4, 2.6)
#: Commands within this much of a pour's largest tilt are its hold, rad.
HOLD_TILT_BAND_RAD = 0.01


def place(cell: Any, drive: Any, phase_rad: float) -> None:
    """Put the table at ``phase_rad`` (a jump no real table makes) and wait until the
    cell's turntable state shows it (the drive's frames → the node → the link)."""
    drive.set_motion(phase_rad)

    def seen() -> bool:
        try:
            cell_rad = cell.turntable.phase_at(time.monotonic())
        except TurntableStale:
            return False
        return abs(math.remainder(cell_rad - drive.angle_rad(time.time()), 2 * math.pi)) < 0.01

    assert wait_until(seen, 5.0)


class Recorder:
    """Every command the fake Baxter obeyed: (arrival wall time, left-arm positions)."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self.got: list[tuple[float, np.ndarray]] = []
        self.lock = threading.Lock()
        self._on_command = world.on_command
        world.on_command = self.on_command

    def on_command(self, q: Any) -> None:
        with self.lock:
            self.got.append((time.time(), np.asarray(q, dtype=float)))
        self._on_command(q)

    def mark(self) -> int:
        with self.lock:
            return len(self.got)

    def since(self, start: int) -> list[tuple[float, np.ndarray]]:
        with self.lock:
            return self.got[start:]


def misses_m(world: Any, commands: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """For each command of the pour's hold: the horizontal distance (m) from the spout to
    the centre of the cup's opening where the emulated drive put the cup at that instant."""
    geometry: CellGeometry = world.geometry
    tilts = np.array([world.tilt_rad(q) for _, q in commands])
    hold = [c for c, tilt in zip(commands, tilts, strict=True)
            if tilt >= tilts.max() - HOLD_TILT_BAND_RAD]
    assert len(hold) >= 5, f"a hold of {len(hold)} commands"
    _, spout = world.arm.spout_fk_batch(np.array([q for _, q in hold]))
    spout = np.asarray(spout).reshape(len(hold), 3)
    angles = np.array([world.turntable.angle_rad(t) for t, _ in hold])
    centre = np.asarray(geometry.turntable_centre_in_world_m)
    cup = centre[:2] + geometry.cup_circle_radius_m * np.stack([np.cos(angles),
                                                                np.sin(angles)], axis=1)
    return np.linalg.norm(spout[:, :2] - cup, axis=1)


@pytest.mark.slow
def test_a_robot_pour_lands_in_the_cup_at_three_table_phases(tmp_path: Any) -> None:
    with robot_cell(tmp_path) as (cell, fake, port), ZenohOperator(cell.name, port) as op:
        cell.operator.on_wait = op.on_wait
        world = fake.world
        drive = world.turntable
        radius = world.geometry.cup_opening_radius_m
        rec = Recorder(world)
        at_hold: list[float] = []
        for phase in PHASES_RAD:
            place(cell, drive, phase)
            start = rec.mark()
            outcome = cell.run_trial(SHORT)
            assert outcome.status is TrialStatus.OK, outcome.reason
            pour = rec.since(start)
            miss = misses_m(world, pour)
            assert miss.max() < radius, (phase, miss.max())
            at_hold.append(float(np.remainder(drive.angle_rad(pour[-1][0]), 2 * np.pi)))
        # Three different table phases at the pour (not one phase three times).
        spread = np.diff(np.sort(at_hold))
        assert spread.min() > 0.5, at_hold

        # The same pour planned with the geometry's fixed phase misses the cup.
        cell.turntable_phase = None
        place(cell, drive, PHASES_RAD[-1])
        start = rec.mark()
        outcome = cell.run_trial(SHORT)
        miss = misses_m(world, rec.since(start))
        assert miss.min() > radius, miss.min()
        cell.turntable_phase = cell.turntable.phase_at

        # The drive goes silent: its node stops publishing, and the next pour (prepared:
        # home, operator) is refused before anything moves, naming the last state's age.
        cell.after_trial()
        homed = rec.mark()
        drive.go_silent()
        assert wait_until(lambda: cell.turntable.stale_reason() != "", 5.0)
        outcome = cell.run_trial(SHORT)
        assert outcome.status is TrialStatus.FAILED
        assert "turntable" in outcome.reason
        assert " s old (> stale_after_s" in outcome.reason, outcome.reason
        assert rec.since(homed) == []


def test_a_state_gone_stale_by_the_streams_start_refuses_the_pour() -> None:
    """The executor asks for the phase at the stream's start: a turntable source with no
    current state there fails the trial before the first sample, naming the age."""
    from baxter_pour.cell.simulated import SimCell

    def stale(_t_s: float) -> float:
        raise TurntableStale("the latest turntable state is 0.400 s old (> stale_after_s = "
                             "0.25 s)", 0.4)

    with SimCell("turntable-stale") as cell:
        ex = cell.executor()
        ex.turntable_phase = stale
        out = ex.run(SHORT)
    assert out.status is TrialStatus.FAILED
    assert out.reason.startswith("refused at the stream's start: the latest turntable state "
                                 "is 0.400 s old"), out.reason
    assert out.samples_streamed == 0
