"""The arm endpoint contract, run against every implementation.

Each implementation is a factory in :data:`ENDPOINTS`: a context manager yielding a
:class:`Target` (a running endpoint serving the link on a loopback port). The simulated
arm plugs in by adding its factory here; every test below then runs against it too.
The tests speak only the link, as the controller does.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
import zenoh

from drivers.arm.endpoint import ArmEndpoint, ArmEndpointConfig, declare_controller
from drivers.arm.kinematic import KinematicArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.limits import BAXTER_LEFT_JOINTS, JointLimits, baxter_left_arm_limits
from drivers.link import keys
from drivers.link.messages import ArmStatus, JointCommand, JointState, decode, encode
from drivers.link.session import (
    COMMAND_QOS,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
    wait_matching,
)

HOME = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
WATCHDOG = WatchdogConfig(timeout_s=0.2, max_step_rad=0.05)


@dataclass(frozen=True)
class Target:
    cell: str
    limb: str
    port: int
    joint_names: tuple[str, ...]
    home_rad: list[float]
    limits: JointLimits
    watchdog: WatchdogConfig
    hold_tol_rad: float = 1e-3
    """How near the last command a physical arm is when it holds 0.2 s after a small step
    (an ideal arm is exactly there; the simulated servos still ring)."""


@contextlib.contextmanager
def kinematic_endpoint() -> Iterator[Target]:
    port = free_port()
    cell = "contract-kin"
    session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell, node="arm")
    limits = baxter_left_arm_limits()
    with session, ArmEndpoint(
        ArmEndpointConfig(cell=cell, watchdog=WATCHDOG),
        session,
        KinematicArm(BAXTER_LEFT_JOINTS, HOME),
        limits,
    ):
        yield Target(cell, "left", port, BAXTER_LEFT_JOINTS, HOME, limits, WATCHDOG)


@contextlib.contextmanager
def fake_baxter_endpoint() -> Iterator[Target]:
    from drivers.baxter.fake import fake_baxter_cell

    # drop_first=0: the contract sends single commands; the lost first message of a new
    # bridge link is tested in test_baxter_bridge.py.
    with fake_baxter_cell(cell="contract-baxter", home_rad=HOME, watchdog=WATCHDOG,
                          drop_first=0) as (port, _fake):
        yield Target("contract-baxter", "left", port, BAXTER_LEFT_JOINTS, HOME,
                     baxter_left_arm_limits(), WATCHDOG)


@contextlib.contextmanager
def sim_endpoint() -> Iterator[Target]:
    """The MuJoCo cell's arm, stepped in real time, behind the same ArmEndpoint."""
    from sim.arm import ClockMode, SimArm
    from sim.config import ArmConfig, LiquidConfig, ScaleConfig, SimConfig
    from sim.pour import PourSim

    port = free_port()
    cell = "contract-sim"
    config = SimConfig(arm=ArmConfig(initial_q_rad=tuple(HOME)),
                       liquid=LiquidConfig(enabled=False), scale=ScaleConfig(interface=None))
    limits = baxter_left_arm_limits()
    session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell, node="arm")
    with PourSim(config) as sim, session, ArmEndpoint(
        ArmEndpointConfig(cell=cell, watchdog=WATCHDOG),
        session,
        SimArm(sim, ClockMode.REAL_TIME),
        limits,
    ):
        yield Target(cell, "left", port, BAXTER_LEFT_JOINTS, HOME, limits, WATCHDOG,
                     hold_tol_rad=5e-3)


ENDPOINTS: dict[str, Callable[[], contextlib.AbstractContextManager[Target]]] = {
    "kinematic": kinematic_endpoint,
    "fake-baxter": fake_baxter_endpoint,
    "sim": sim_endpoint,
}


class Controller:
    """The test's controller: commands the arm and collects its states."""

    def __init__(self, target: Target) -> None:
        self.t = target
        self.states: queue.Queue[JointState] = queue.Queue()
        self.session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),),
                          connect=(loopback_endpoint(target.port),)),
            cell=target.cell, node="controller",
        )
        self.seq = 0
        self.controller_id = ""

    def __enter__(self) -> Controller:
        self.session.open()
        if self.session.node == "controller":  # a controller: its own token, named in commands
            self.controller_id = declare_controller(self.session)
        self.session.subscribe(keys.arm_state(self.t.cell, self.t.limb), self._on_state)
        self.pub = self.session.publisher(keys.arm_command(self.t.cell, self.t.limb),
                                          COMMAND_QOS)
        assert wait_matching(self.pub, 5.0), "the endpoint does not subscribe to commands"
        if self.session.node == "controller":  # the endpoint has seen our token
            self.wait(lambda s: "waiting for the controller" not in s.reason)
        return self

    def __exit__(self, *exc: object) -> None:
        self.session.close()

    def _on_state(self, sample: zenoh.Sample) -> None:
        self.states.put(decode(sample.payload.to_bytes(), JointState))

    def send(self, positions: list[float], names: tuple[str, ...] | None = None) -> int:
        self.seq += 1
        self.pub.put(encode(JointCommand(self.seq, time.time_ns(),
                                         list(names or self.t.joint_names), positions,
                                         controller_id=self.controller_id)))
        return self.seq

    def wait(self, pred: Callable[[JointState], bool], timeout_s: float = 3.0) -> JointState:
        deadline = time.monotonic() + timeout_s
        last = None
        while True:
            remaining = deadline - time.monotonic()
            try:
                last = self.states.get(timeout=max(remaining, 0.0))
            except queue.Empty:
                raise AssertionError(f"no matching state within {timeout_s} s; last {last}")\
                    from None
            if pred(last):
                return last

    def stream_towards(self, goal: list[float], start: list[float], steps: int) -> None:
        """Stream ``steps`` small commands from ``start`` to ``goal`` at ~100 Hz, each send
        paced by the arrival of a state (no sleeps)."""
        for k in range(1, steps + 1):
            q = [s + (g - s) * k / steps for s, g in zip(start, goal, strict=True)]
            self.send(q)
            self.wait(lambda s: True, 1.0)

    def keep_commanding(self, goal: list[float], pred: Callable[[JointState], bool],
                        timeout_s: float = 3.0) -> JointState:
        """Send ``goal`` once per state received (a steady stream, as a controller does)
        until a state satisfies ``pred``. A physical arm (the sim) needs time to arrive."""
        deadline = time.monotonic() + timeout_s
        while True:
            seq = self.send(goal)
            s = self.wait(lambda s: True, 1.0)
            if s.command_seq == seq and pred(s):
                return s
            if time.monotonic() > deadline:
                raise AssertionError(f"no matching state within {timeout_s} s; last {s}")


def _near(a: list[float], b: list[float], tol: float = 1e-6) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


@pytest.fixture(params=sorted(ENDPOINTS))
def target(request: pytest.FixtureRequest) -> Iterator[Target]:
    with ENDPOINTS[request.param]() as t:
        yield t


@pytest.fixture
def controller(target: Target) -> Iterator[Controller]:
    with Controller(target) as c:
        yield c


def _positions(state: JointState, names: tuple[str, ...]) -> list[float]:
    by = dict(zip(state.names, state.positions_rad, strict=True))
    return [by[n] for n in names]


def test_refuses_commands_until_the_controller_token_is_seen(target: Target) -> None:
    impostor = Controller(target)
    impostor.session = LinkSession(
        SessionConfig(listen=(loopback_endpoint(free_port()),),
                      connect=(loopback_endpoint(target.port),)),
        cell=target.cell, node="not-the-controller",
    )
    with impostor:
        s = impostor.wait(lambda s: True)
        assert s.status == ArmStatus.IDLE
        assert "waiting for the controller" in s.reason
        q = list(target.home_rad)
        q[0] += 0.01
        seq = impostor.send(q)
        s = impostor.wait(lambda s: True)
        s = impostor.wait(lambda s: True)  # a full state period after the command
        assert s.command_seq != seq
        assert _near(_positions(s, target.joint_names), target.home_rad, 1e-3)
        assert "waiting for the controller" in s.reason


def test_publishes_states_of_its_joints_before_any_command(controller: Controller) -> None:
    s = controller.wait(lambda s: True)
    assert set(controller.t.joint_names) <= set(s.names)
    assert s.status in (ArmStatus.IDLE, ArmStatus.DISABLED)
    assert _near(_positions(s, controller.t.joint_names), controller.t.home_rad, 1e-3)


def test_tracks_a_stream_of_commands(controller: Controller) -> None:
    goal = list(controller.t.home_rad)
    goal[0] += 0.2
    # 0.01 rad per ~10 ms: ~1 rad/s, inside Baxter's 1.5 rad/s shoulder limit
    controller.stream_towards(goal, controller.t.home_rad, steps=20)
    s = controller.keep_commanding(
        goal, lambda s: _near(_positions(s, controller.t.joint_names), goal, 1e-3))
    assert s.status == ArmStatus.TRACKING


def test_silence_makes_it_hold_and_report(controller: Controller) -> None:
    q = list(controller.t.home_rad)
    q[1] += 0.01
    seq = controller.send(q)
    controller.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
    t0 = time.monotonic()
    held = controller.wait(lambda s: s.status == ArmStatus.HOLDING, timeout_s=2.0)
    assert "no command" in held.reason
    assert time.monotonic() - t0 < controller.t.watchdog.timeout_s + 0.5
    assert _near(_positions(held, controller.t.joint_names), q, controller.t.hold_tol_rad)


def test_vanished_controller_makes_it_hold(target: Target) -> None:
    observer = Controller(target)
    observer.session = LinkSession(  # a second, non-controller node watching the states
        SessionConfig(listen=(loopback_endpoint(free_port()),),
                      connect=(loopback_endpoint(target.port),)),
        cell=target.cell, node="observer",
    )
    with observer:
        ctrl = Controller(target).__enter__()
        try:
            q = list(target.home_rad)
            q[2] += 0.01
            seq = ctrl.send(q)
            observer.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
            # keep commanding until the token vanishes: the hold must come from liveliness
            ctrl.send(q)
        finally:
            ctrl.__exit__()
        held = observer.wait(lambda s: s.status == ArmStatus.HOLDING, timeout_s=2.0)
        assert "controller" in held.reason


@pytest.mark.parametrize("joint", [0, 3, 6])
def test_command_outside_limits_is_rejected_not_clipped(controller: Controller,
                                                         joint: int) -> None:
    q = list(controller.t.home_rad)
    q[joint] = float(controller.t.limits.upper_rad[joint]) + 0.01
    seq = controller.send(q)
    held = controller.wait(lambda s: s.status == ArmStatus.HOLDING)
    assert f"seq {seq}" in held.reason
    assert controller.t.joint_names[joint] in held.reason
    assert held.command_seq != seq
    after = controller.wait(lambda s: True)
    assert _near(_positions(after, controller.t.joint_names), controller.t.home_rad, 1e-3)


def test_jump_larger_than_the_step_is_rejected(controller: Controller) -> None:
    q = list(controller.t.home_rad)
    q[4] += controller.t.watchdog.max_step_rad * 3
    controller.send(q)
    held = controller.wait(lambda s: s.status == ArmStatus.HOLDING)
    assert "jumps" in held.reason
    assert controller.t.joint_names[4] in held.reason
    after = controller.wait(lambda s: True)
    assert _near(_positions(after, controller.t.joint_names), controller.t.home_rad, 1e-3)


def test_wrong_joint_names_are_rejected(controller: Controller) -> None:
    names = tuple(n.replace("left", "right") for n in controller.t.joint_names)
    controller.send(list(controller.t.home_rad), names)
    held = controller.wait(lambda s: s.status == ArmStatus.HOLDING)
    assert "right_s0" in held.reason


def test_resumes_from_a_hold_near_the_measured_position(controller: Controller) -> None:
    bad = list(controller.t.home_rad)
    bad[0] += 1.0
    controller.send(bad)
    controller.wait(lambda s: s.status == ArmStatus.HOLDING)
    q = list(controller.t.home_rad)
    q[0] += 0.01
    seq = controller.send(q)
    s = controller.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
    assert s.reason == ""


def test_every_hold_and_rejection_is_one_log_line_with_its_reason(
        caplog: pytest.LogCaptureFixture) -> None:
    """The watchdog itself (what every endpoint runs), on a hand-driven clock."""
    from drivers.arm.watchdog import Watchdog
    from drivers.errors import CommandRejected

    now = [0.0]
    dog = Watchdog(WatchdogConfig(timeout_s=0.2, max_step_rad=0.05, require_controller_token=False),
                   baxter_left_arm_limits(), BAXTER_LEFT_JOINTS, clock=lambda: now[0])
    with caplog.at_level(logging.INFO, logger="drivers.arm.watchdog"):
        dog.accept_positions(1, list(HOME), HOME)
        far = list(HOME)
        far[0] += 0.5
        with pytest.raises(CommandRejected):
            dog.accept_positions(2, far, HOME)
        dog.accept_positions(3, list(HOME), HOME)
        now[0] = 0.5
        assert dog.poll()
        assert not dog.poll()  # already holding: no second line
        dog.hold("hold requested", requested=True)
    lines = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert len(lines) == 3, lines
    assert lines[0][0] == logging.WARNING
    assert "rejected command seq 2" in lines[0][1]
    assert "left_s0 jumps" in lines[0][1]
    assert lines[1][0] == logging.WARNING
    assert "no command for 0.500 s" in lines[1][1]
    assert lines[2] == (logging.INFO, "arm left holds: hold requested")
