"""The fake Baxter behaves as the robot's documentation and SDK say (drivers/baxter/fake.py):
its joint order, e-stop/stop/fault/reset, speed-limited POSITION_MODE, publish rate."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from drivers.baxter import ros1
from drivers.baxter.fake import ALL_JOINTS, URDF_VELOCITY_RAD_S, FakeBaxter
from drivers.link import session as link

HOME = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
ORDER = ["head_nod", "head_pan", "left_e0", "left_e1", "left_s0", "left_s1", "left_w0",
         "left_w1", "left_w2", "right_e0", "right_e1", "right_s0", "right_s1", "right_w0",
         "right_w1", "right_w2", "torso_t0"]


class Operator:
    """A ROS-side client of the fake: puts messages on its topics, collects its state."""

    def __init__(self, fake: FakeBaxter) -> None:
        self.fake = fake
        self.session = link.LinkSession(
            link.SessionConfig(listen=(link.loopback_endpoint(link.free_port()),),
                          connect=(link.loopback_endpoint(fake.port),)),
            cell="bx", node="operator")
        self.cond = threading.Condition()
        self.states: list[Any] = []
        self.joints: list[tuple[float, Any]] = []
        self.pubs: dict[str, zenoh.Publisher] = {}

    def __enter__(self) -> Operator:
        s = self.session.open()
        state = ros1.ASSEMBLY_STATE if self.fake.rsdk == "1.2" else ros1.ASSEMBLY_STATE_RSDK_1_1
        s.subscribe(self.fake.key(state.name, "robot/state"),
                    lambda sample: self._add(self.states, ros1.from_sample(state, sample)))
        s.subscribe(self.fake.key(ros1.JOINT_STATE.name, "robot/joint_states"),
                    lambda sample: self._add(self.joints, (
                        time.monotonic(), ros1.from_sample(ros1.JOINT_STATE, sample))))
        return self

    def __exit__(self, *exc: object) -> None:
        self.session.close()

    def _add(self, where: list[Any], item: Any) -> None:
        with self.cond:
            where.append(item)
            self.cond.notify_all()

    def put(self, t: ros1.RosType, topic: str, **fields: Any) -> None:
        if topic not in self.pubs:
            key = self.fake.key(t.name, topic)
            self.pubs[topic] = self.session.publisher(key, link.SERVICE_QOS)
            assert link.wait_matching(self.pubs[topic], 5.0), f"the fake ignores {topic}"
        self.pubs[topic].put(ros1.serialize(t, t.cls()(**fields)))

    def state_where(self, test: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        with self.cond:
            assert self.cond.wait_for(lambda: self.states and test(self.states[-1]),
                                      timeout_s), f"last robot/state: {self.states[-1:]}"
            return self.states[-1]

    def joint_state_where(self, test: Callable[[Any], bool], timeout_s: float = 5.0) -> Any:
        with self.cond:
            start = len(self.joints)
            found: list[tuple[float, Any]] = []

            def seen() -> bool:
                found[:] = [j for j in self.joints[start:] if len(j[1].name) > 1 and test(j[1])]
                return bool(found)

            assert self.cond.wait_for(seen, timeout_s)
            return found[0]


@pytest.fixture
def fake() -> Iterator[FakeBaxter]:
    with FakeBaxter(link.free_port(), home_rad=HOME, drop_first=0) as f:
        yield f


def test_joint_states_carry_all_joints_in_the_robots_order(fake: FakeBaxter) -> None:
    assert list(ALL_JOINTS) == ORDER
    with Operator(fake) as op:
        _, msg = op.joint_state_where(lambda m: True)
        assert list(msg.name) == ORDER
        assert [float(v) for v in msg.position[4:6]] == HOME[:2]  # left_s0, left_s1
        with op.cond:  # and, like the robot, a one-joint gripper state now and then
            assert op.cond.wait_for(lambda: any(list(j[1].name) == ["l_gripper_l_finger_joint"]
                                                for j in op.joints), 5.0)


def test_estop_release_and_reset_as_the_sdk_describes(fake: FakeBaxter) -> None:
    with Operator(fake) as op:
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)
        op.state_where(lambda m: m.enabled and m.ready)
        fake.press_estop()
        s = op.state_where(lambda m: m.stopped)
        assert (s.enabled, s.ready, s.estop_button, s.estop_source) == (False, False, 1, 1)
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)  # refused while stopped
        op.put(ros1.EMPTY, "robot/set_super_reset")  # refused while the button is pressed
        with op.cond:
            # Both refused requests were handled before the release (two topics: no order).
            op.cond.wait_for(lambda: fake.enable_requests >= 2 and fake.reset_requests >= 1,
                             5.0)
        assert fake.reset_requests == 1
        assert fake.stopped
        assert not fake.enabled
        assert fake.resets == 0
        fake.release_estop()
        assert op.state_where(lambda m: m.estop_button == 3).stopped  # released, still stopped
        op.put(ros1.EMPTY, "robot/set_super_reset")
        s = op.state_where(lambda m: not m.stopped)
        assert (s.enabled, s.error, s.estop_button, s.estop_source) == (False, False, 0, 0)
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)
        op.state_where(lambda m: m.enabled)


def test_super_stop_fault_disable_and_not_ready_show_on_robot_state(fake: FakeBaxter) -> None:
    with Operator(fake) as op:
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)
        op.state_where(lambda m: m.enabled)
        fake.set_ready(False)
        assert op.state_where(lambda m: not m.ready).enabled  # enabled, not ready (homing)
        fake.set_ready(True)
        fake.disable()
        assert not op.state_where(lambda m: not m.enabled).stopped
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)
        op.state_where(lambda m: m.enabled)
        op.put(ros1.EMPTY, "robot/set_super_stop")
        s = op.state_where(lambda m: m.stopped)
        assert (s.enabled, s.estop_button, s.estop_source) == (False, 2, 2)
        op.put(ros1.EMPTY, "robot/set_super_reset")
        op.state_where(lambda m: not m.stopped)
        fake.fault()
        s = op.state_where(lambda m: m.error)
        assert (s.stopped, s.enabled, s.estop_source) == (True, False, 3)


def test_position_mode_is_limited_by_the_speed_ratio_raw_mode_is_not(fake: FakeBaxter) -> None:
    with Operator(fake) as op:
        op.put(ros1.BOOL, "robot/set_super_enable", data=True)
        op.state_where(lambda m: m.enabled)
        op.put(ros1.FLOAT64, "robot/limb/left/set_speed_ratio", data=0.5)
        with op.cond:
            assert op.cond.wait_for(lambda: fake.speed_ratio == 0.5, 5.0)
        names = ["left_s0"]
        t0 = time.monotonic()
        for _ in range(500):  # streamed at the fake's rate, each send after a new state
            op.put(ros1.JOINT_COMMAND, "robot/limb/left/joint_command", mode=1,
                   command=np.array([1.0]), names=names)
            t, msg = op.joint_state_where(lambda m: True)
            q = float(msg.position[4])
            assert q <= 0.5 * URDF_VELOCITY_RAD_S["s0"] * (t - t0) + 1e-9  # never faster
            assert 0.0 <= float(msg.velocity[4]) <= 0.5 * URDF_VELOCITY_RAD_S["s0"] + 1e-9
            if q > 0.2:
                break
        else:
            pytest.fail("left_s0 never moved toward its command")
        assert q < 1.0  # it lags: 1 rad at 0.75 rad/s takes 1.3 s
        op.put(ros1.JOINT_COMMAND, "robot/limb/left/joint_command", mode=4,
               command=np.array([-0.5]), names=names)
        op.joint_state_where(lambda m: float(m.position[4]) == -0.5)  # raw: straight there


def test_joint_state_publish_rate_changes_the_rate(fake: FakeBaxter) -> None:
    with Operator(fake) as op:
        op.put(ros1.UINT16, "robot/joint_state_publish_rate", data=10)
        with op.cond:
            assert op.cond.wait_for(lambda: fake.rate_hz == 10.0, 5.0)
        t1, _ = op.joint_state_where(lambda m: True)
        t2, _ = op.joint_state_where(lambda m: True)
        assert t2 - t1 > 0.05


def test_the_first_messages_of_a_new_link_are_lost_then_pass() -> None:
    with FakeBaxter(link.free_port(), drop_first=2) as fake, Operator(fake) as op:
        for _ in range(3):
            op.put(ros1.FLOAT64, "robot/limb/left/set_speed_ratio", data=0.7)
        assert fake.got_speed_ratio.wait(5.0)
        assert fake.dropped["robot/limb/left/set_speed_ratio"] == 2
        assert fake.speed_ratio == pytest.approx(0.7)
        fake.reconnect()
        op.put(ros1.FLOAT64, "robot/limb/left/set_speed_ratio", data=0.2)
        op.put(ros1.FLOAT64, "robot/limb/left/set_speed_ratio", data=0.2)
        op.put(ros1.FLOAT64, "robot/limb/left/set_speed_ratio", data=0.9)
        with op.cond:
            assert op.cond.wait_for(lambda: fake.speed_ratio == pytest.approx(0.9), 5.0)
        assert fake.dropped["robot/limb/left/set_speed_ratio"] == 2


def test_the_fake_runs_as_a_process_with_faults_until_terminated() -> None:
    import subprocess
    import sys

    port = link.free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.baxter.fake", "--port", str(port), "--rsdk", "1.1",
         "--estop", "--bridge-format", "legacy"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("fake baxter on tcp/127.0.0.1:")
        probe = FakeBaxter(port, bridge_format="legacy", rsdk="1.1")  # for its keys only
        with Operator(probe) as op:
            s = op.state_where(lambda m: m.stopped)
            assert (s.enabled, s.estop_button) == (False, 1)
    finally:
        proc.terminate()
        assert proc.wait(timeout=10) == 0


def test_the_fake_can_start_enabled_as_after_enable_robot() -> None:
    assert FakeBaxter(0).assembly_state().enabled is False  # as after power-on
    started = FakeBaxter(0, enabled=True).assembly_state()
    assert (started.enabled, started.ready) == (True, True)
