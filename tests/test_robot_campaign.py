"""The robot cell through whole campaigns (issue 13, deliverable 4 and its end-to-end
checks), in wall-clock time against the fake Baxter (drivers/baxter/fake.py, a Zenoh peer
on loopback speaking zenoh-bridge-ros1's bytes) and an emulated CAN transmitter on
python-can's virtual bus whose load follows the fake arm's tilt (tests/robot_world.py:
the fake does not pour). The operator step between pours is answered over Zenoh."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from robot_world import PouringBaxter, lab
from test_robot_cell import _config

from baxter_pour.campaign import LibraryConfig, LinkRunner, ensure_library, run_search
from baxter_pour.campaign.runner import wait_for_cell
from baxter_pour.cell import (
    CellController,
    RobotCell,
    RobotCellConfig,
    confirm_operator,
    operator_status,
)
from baxter_pour.cli import main
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialStatus
from drivers.link import SessionError
from drivers.link.messages import JointState
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

ROOT = Path(__file__).resolve().parents[1]
SHORT = (0.3, 0.5, 0.3, 0.3, 0.5)  # a short pour (about 5 s of plan)
#: The smallest library the learners start from (n + 2 for the five tilt parameters).
LIBRARY_POURS = 7
#: No library pour lands within tolerance (85-389 g): the learner pours.
TARGET_G, TOL_G = 250.0, 40.0


class ZenohOperator:
    """The operator at the robot, answering each step over Zenoh from its own session:
    ``poll`` (another process's cell: ask its status) or ``on_wait`` (a cell in this
    process: its desk says when a step starts)."""

    def __init__(self, cell: str, port: int) -> None:
        self.cell = cell
        self.session = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                                 connect=(loopback_endpoint(port),)),
                                   cell=cell, node="operator")
        self.step = threading.Event()
        self.stop = threading.Event()
        self.confirmed: list[str] = []
        self._thread = threading.Thread(target=self._run, name="zenoh-operator")
        self.poll_s: float | None = None

    def on_wait(self, _st: object) -> None:
        self.step.set()

    def _run(self) -> None:
        while not self.stop.is_set():
            if self.poll_s is not None:
                self.stop.wait(self.poll_s)
            elif not self.step.wait(0.5):
                continue
            try:
                st = operator_status(self.session, self.cell, timeout_s=2.0)
                if st.state == "waiting":
                    done = confirm_operator(self.session, self.cell, operator="tester",
                                            step_id=st.step_id, timeout_s=2.0)
                    self.confirmed.append(done.step_id)
                    self.step.clear()
                else:
                    self.stop.wait(0.05)
            except SessionError:  # not reached yet, or the step ended: look again
                self.stop.wait(0.05)

    def __enter__(self) -> ZenohOperator:
        self.session.open()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self._thread.join(10.0)
        self.session.close()


@contextlib.contextmanager
def robot_cell(tmp_path: Path) -> Iterator[tuple[RobotCell, PouringBaxter, int]]:
    """A RobotCell of the example config (loopback, virtual CAN) against the fake Baxter
    and the pouring world, its trial service running; yields (cell, fake, its port)."""
    baxter_port, cell_port, turntable_port = free_port(), free_port(), free_port()
    channel = f"robot-campaign-{uuid.uuid4().hex[:8]}"
    rc = RobotCellConfig.from_toml(_config(tmp_path, baxter_port=baxter_port,
                                           listen_port=cell_port, channel=channel,
                                           turntable_port=turntable_port))
    with lab(channel, baxter_port, turntable_port=turntable_port) as (fake, _world):
        session = LinkSession(rc.session_config(), cell=rc.name, node="controller")
        with session, RobotCell(rc, session) as cell, CellController(cell, session):
            yield cell, fake, cell_port


@pytest.mark.slow
def test_after_an_aborted_pour_the_next_trial_homes_first(tmp_path: Path) -> None:
    """The arm is lost mid-pour (its joint states stop): the executor holds in place,
    tilted, away from home. The next trial is not refused "not at home": the cell moves
    the arm home (a Ruckig move through its watchdog), waits for the operator (answered
    over Zenoh) and pours."""
    with robot_cell(tmp_path) as (cell, fake, port), ZenohOperator(cell.name, port) as op:
        cell.operator.on_wait = op.on_wait
        publish = fake._publish_joints
        lost = threading.Event()

        def joints(seq: int) -> None:
            if not lost.is_set():
                publish(seq)

        fake._publish_joints = joints  # type: ignore[method-assign]

        def on_step(k: int, _st: JointState) -> None:
            if k == 200:
                lost.set()

        cell.on_step = on_step
        first = cell.run_trial(SHORT)
        assert first.status is TrialStatus.ABORTED, first.reason
        assert "arm endpoint lost" in first.reason
        assert "arm held in place, no retreat (arm lost" in first.reason
        cell.on_step = None
        # Still lost: the pour cannot be prepared (the move home aborts): failed, nothing
        # poured, and the cell tries again before the next trial.
        unprepared = cell.run_trial(SHORT)
        assert unprepared.status is TrialStatus.FAILED
        assert "could not be prepared" in unprepared.reason
        assert "move home failed" in unprepared.reason
        assert op.confirmed == []
        lost.clear()
        held = np.asarray(cell.arm.read_state().positions_rad)
        off = np.max(np.abs(held - np.asarray(cell.geometry.home_q_rad)))
        assert off > 0.2  # left mid-pour
        speed_topic = "robot/limb/left/set_speed_ratio"
        n_before, settings_before = len(fake.commands), fake.received.get(speed_topic, 0)
        second = cell.run_trial(SHORT)
        assert second.status is TrialStatus.OK, second.reason
        # Enabled again before the trial: the robot is still enabled, so only the one-shot
        # settings go out again (the speed ratio among them), not only at start.
        assert fake.received.get(speed_topic, 0) > settings_before
        assert len(op.confirmed) == 1  # one operator step, before the second pour
        # The move home went first: commands from the held pose to home, each step small.
        home_move = np.asarray([c.command for c in fake.commands[n_before:]])
        assert np.max(np.abs(home_move[0] - held)) < 0.05
        reached = np.max(np.abs(home_move - np.asarray(cell.geometry.home_q_rad)), axis=1)
        assert reached.min() < 1e-6


@pytest.mark.slow
def test_a_whole_campaign_runs_against_the_fake_baxter_in_process(tmp_path: Path) -> None:
    """The library and the learner's pours, through the trial service over Zenoh, each
    pour after the first prepared (home, then the operator over Zenoh)."""
    with robot_cell(tmp_path) as (cell, _fake, port), ZenohOperator(cell.name, port) as op, \
            TrialStore(tmp_path / "trials.db") as store:
        cell.operator.on_wait = op.on_wait
        client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                           connect=(loopback_endpoint(port),)),
                             cell=cell.name, node="campaign")
        with client:
            runner = LinkRunner(client, cell.name, timeout_s=120.0)
            info = wait_for_cell(runner)
            assert not info.simulated
            lib = ensure_library(store, runner, LibraryConfig(pours=LIBRARY_POURS),
                                 campaign="robot")
            s = run_search(store, runner, lib.X, lib.y, target_g=TARGET_G, tol_g=TOL_G,
                           method="local", campaign="robot", search="robot/local",
                           max_pours=4, ids0=lib.trial_ids, show=False)
        rows = store.trials()
    assert len(lib.y) == LIBRARY_POURS
    assert len(set(np.round(lib.y, 1))) == LIBRARY_POURS  # the pours differ: a response
    assert all(row["status"] == "measured" for row in rows), [r["reason"] for r in rows]
    assert s.pours >= 1  # the learner poured
    assert len(rows) == LIBRARY_POURS + s.pours
    assert s.success, s.summary()
    # An operator step after every pour but the last (which the service's close ends).
    assert len(op.confirmed) >= len(rows) - 1


@pytest.mark.slow
def test_learn_against_a_robot_cell_process_completes_a_campaign(tmp_path: Path) -> None:
    """``baxter-pour learn --cell lab1`` against ``baxter-pour cell --robot`` in another
    process (with its fake Baxter and its transmitter: tests/robot_world.py), the operator
    step answered over Zenoh from this process."""
    baxter_port, cell_port, turntable_port = free_port(), free_port(), free_port()
    channel = f"robot-learn-{uuid.uuid4().hex[:8]}"
    config = _config(tmp_path, baxter_port=baxter_port, listen_port=cell_port,
                     channel=channel, turntable_port=turntable_port)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "robot_world.py"), str(config),
         str(baxter_port), str(turntable_port)], env=env, stdin=subprocess.DEVNULL,
        cwd=tmp_path,  # the cell records into ./recordings (no --store): not the checkout
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        with ZenohOperator("lab1", cell_port) as op:
            op.poll_s = 0.1
            code = main(["learn", "--cell", "lab1", "--real", "--connect",
                         loopback_endpoint(cell_port), "--connect-timeout", "60",
                         "--store", str(tmp_path / "trials.db"), "--library-pours",
                         str(LIBRARY_POURS), "--target", str(TARGET_G), "--tol", str(TOL_G),
                         "--max-pours", "4"])
        assert code == 0
        assert len(op.confirmed) >= LIBRARY_POURS - 1
        with TrialStore(tmp_path / "trials.db") as store:
            rows = store.trials()
        assert len(rows) >= LIBRARY_POURS + 1
        assert all(row["status"] == "measured" for row in rows), [r["reason"] for r in rows]
        assert all(row["simulated"] in (0, False) for row in rows)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert "cell lab1 (robot) serving pour/lab1/trial" in out, out[-2000:]
