"""The robot's state and its commands as the Baxter SDK does them, and the guarded paths
keeping the robot's state (a hardware state wins over the watchdog's).

``BaxterArm`` runs here against :class:`FakeBridge`, a stand-in for the link session with a
robot behind it that is built from the robot's documentation, not from the driver:

- topics, message types and the enable/reset behaviour from RethinkRobotics/
  baxter_interface (``robot_enable.py``: ``robot/set_super_enable`` std_msgs/Bool,
  confirmed by ``robot/state``; ``reset()`` puts std_msgs/Empty on ``robot/set_super_reset``
  and waits for enabled/stopped/error false and both e-stop fields 0, refused while the
  e-stop button is pressed; ``limb.py``: ``set_speed_ratio`` and ``joint_command_timeout``
  std_msgs/Float64, default speed ratio 0.3; baxter_examples: ``robot/
  joint_state_publish_rate`` std_msgs/UInt16);
- the bytes, packed by hand from the message definitions (ROS1 serialisation: little
  endian, bool = 1 byte, arrays and strings prefixed by a uint32 length):
  baxter_common ``baxter_core_msgs/AssemblyState`` (bool ready, enabled, stopped, error;
  uint8 estop_button, estop_source; the constants ESTOP_BUTTON_PRESSED = 1,
  ESTOP_SOURCE_USER = 1), sensor_msgs/JointState (Header seq, stamp, frame_id; name[],
  position[], velocity[], effort[]);
- zenoh-bridge-ros1's key: ``<hex of the ROS type name>/<md5>/[<namespace>/]<topic>``
  (zenoh-plugin-ros1): the fake reads the topic from the key's tail and the type from its
  first chunk, so it works with either key format.
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
import threading
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import msgspec
import pytest

from drivers.arm.guarded import GuardedArm
from drivers.arm.kinematic import KinematicArm
from drivers.arm.stream import StreamAborted, stream_joint_trajectory
from drivers.baxter import arm as baxter_arm
from drivers.baxter.arm import BaxterArm, BaxterConfig, assembly_status
from drivers.errors import ArmError
from drivers.limits import BAXTER_LEFT_JOINTS, baxter_left_arm_limits
from drivers.link.messages import ArmStatus, JointState

HOME = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
_ARM = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
# Baxter's joint_states order (head, then the left arm, then the right arm).
ALL_JOINTS = ("head_pan", *(f"left_{j}" for j in _ARM), *(f"right_{j}" for j in _ARM))


def _string(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _float64s(values: list[float]) -> bytes:
    return struct.pack(f"<I{len(values)}d", len(values), *values)


def assembly_state(*, ready: bool, enabled: bool, stopped: bool = False, error: bool = False,
                   estop_button: int = 0, estop_source: int = 0) -> bytes:
    return struct.pack("<4?2B", ready, enabled, stopped, error, estop_button, estop_source)


def joint_states(seq: int, q: dict[str, float]) -> bytes:
    header = struct.pack("<III", seq, 0, 0) + _string("")
    names = struct.pack("<I", len(ALL_JOINTS)) + b"".join(_string(n) for n in ALL_JOINTS)
    pos = [q[n] for n in ALL_JOINTS]
    return header + names + _float64s(pos) + _float64s([0.0] * len(pos)) + _float64s(
        [0.0] * len(pos))


class _Entity:
    def __init__(self, bridge: FakeBridge, key: str) -> None:
        self.bridge, self.key = bridge, key
        self.topic = key[key.index("robot/"):]
        self.type_name = bytes.fromhex(key.split("/", 1)[0]).decode()
        self.matching_status = SimpleNamespace(matching=True)

    def put(self, payload: bytes) -> None:
        self.bridge.robot_receives(self.topic, self.type_name, bytes(payload))

    def undeclare(self) -> None:
        self.bridge.declared.discard(self)


class FakeBridge:
    """The LinkSession calls BaxterArm makes, delivered to and from a documented robot."""

    is_open = True

    def __init__(self) -> None:
        self.q = dict.fromkeys(ALL_JOINTS, 0.0)
        self.q.update({f"left_{j}": v for j, v in zip(_ARM, HOME, strict=True)})
        self.ready = True
        self.enabled = False
        self.stopped = False
        self.error = False
        self.estop_button = 0
        self.estop_source = 0
        self.drop_enables = 0
        self.received: list[tuple[str, Any]] = []
        self.subscribers: dict[str, Callable[[Any], None]] = {}
        self.declared: set[_Entity] = set()
        self.speed_ratio = 0.3
        self.lock = threading.Lock()
        self.seq = 0

    # -- LinkSession's surface --------------------------------------------------------------
    def publisher(self, key: str, qos: object = None) -> _Entity:
        e = _Entity(self, key)
        self.declared.add(e)
        return e

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> _Entity:
        e = _Entity(self, key)
        self.declared.add(e)
        self.subscribers[e.topic] = callback
        return e

    def undeclare(self, entity: _Entity) -> None:
        entity.undeclare()

    # -- the robot --------------------------------------------------------------------------
    def _deliver(self, topic: str, payload: bytes) -> None:
        cb = self.subscribers.get(topic)
        if cb is not None:
            cb(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload),
                               key_expr=topic))

    def publish_state(self) -> None:
        self._deliver("robot/state", assembly_state(
            ready=self.ready, enabled=self.enabled, stopped=self.stopped, error=self.error,
            estop_button=self.estop_button, estop_source=self.estop_source))

    def publish_joints(self) -> None:
        self.seq += 1
        self._deliver("robot/joint_states", joint_states(self.seq, self.q))

    @contextlib.contextmanager
    def streaming(self, rate_hz: float = 100.0) -> Iterator[None]:
        """joint_states at ``rate_hz`` from a thread, as the robot publishes them."""
        stop = threading.Event()

        def run() -> None:
            while not stop.wait(1.0 / rate_hz):
                self.publish_joints()

        thread = threading.Thread(target=run, name="fake-joint-states")
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def press_estop(self) -> None:
        """The red button: motors off, stopped, source user (AssemblyState's constants)."""
        self.enabled, self.stopped, self.estop_button, self.estop_source = False, True, 1, 1
        self.publish_state()

    def release_estop(self) -> None:
        self.estop_button = 3  # ESTOP_BUTTON_RELEASED: still stopped until a reset
        self.publish_state()

    def robot_receives(self, topic: str, type_name: str, payload: bytes) -> None:
        expected = {"robot/set_super_enable": "std_msgs/Bool",
                    "robot/set_super_reset": "std_msgs/Empty",
                    "robot/joint_state_publish_rate": "std_msgs/UInt16",
                    "robot/limb/left/set_speed_ratio": "std_msgs/Float64",
                    "robot/limb/left/joint_command_timeout": "std_msgs/Float64",
                    "robot/limb/left/joint_command": "baxter_core_msgs/JointCommand"}
        assert expected[topic] == type_name, (topic, type_name)
        if topic == "robot/set_super_enable":
            (on,) = struct.unpack("<?", payload)
            self.received.append((topic, on))
            if self.drop_enables > 0:  # lost: the bridge's ROS publisher is not latched
                self.drop_enables -= 1
                return
            if not self.stopped:
                self.enabled = on
            self.publish_state()
        elif topic == "robot/set_super_reset":
            assert payload == b""
            self.received.append((topic, None))
            if self.estop_button != 1:  # a pressed button keeps the robot stopped
                self.enabled = self.stopped = self.error = False
                self.estop_button = self.estop_source = 0
            self.publish_state()
        elif topic == "robot/joint_state_publish_rate":
            self.received.append((topic, struct.unpack("<H", payload)[0]))
        elif topic.endswith(("set_speed_ratio", "joint_command_timeout")):
            (value,) = struct.unpack("<d", payload)
            self.received.append((topic, value))
            if topic.endswith("set_speed_ratio"):
                self.speed_ratio = value
        else:
            self.received.append((topic, payload))

    def sent(self, topic: str) -> list[Any]:
        return [v for t, v in self.received if t == topic]


@pytest.fixture
def bridge() -> FakeBridge:
    return FakeBridge()


def _arm(bridge: FakeBridge, **cfg: Any) -> BaxterArm:
    # No discovery: this stand-in is no bridge (keys of a namespaced one, as configured).
    cfg = {"discover": False, "bridge_format": "namespaced", "namespace": "lab1", **cfg}
    arm = BaxterArm(BaxterConfig(resend_period_s=0.01, **cfg), bridge)  # type: ignore[arg-type]
    arm.connect()
    bridge.publish_state()
    bridge.publish_joints()
    return arm


# -- the mapping --------------------------------------------------------------------------
@pytest.mark.parametrize(("fields", "status", "said"), [
    (dict(ready=True, enabled=True), None, ""),
    (dict(ready=True, enabled=False), ArmStatus.DISABLED, "not enabled"),
    (dict(ready=False, enabled=True), ArmStatus.NOT_READY, "not ready"),
    (dict(ready=False, enabled=False, stopped=True, estop_button=1, estop_source=1),
     ArmStatus.ESTOP, "e-stop button pressed, e-stop source user"),
    (dict(ready=False, enabled=False, stopped=True, estop_button=2, estop_source=3),
     ArmStatus.ESTOP, "e-stop source a joint fault"),
    (dict(ready=False, enabled=False, stopped=True), ArmStatus.STOPPED, "stopped"),
    (dict(ready=False, enabled=True, error=True), ArmStatus.ERROR, "error"),
])
def test_assembly_state_maps_to_the_arm_status_with_what_the_robot_said(
        fields: dict[str, Any], status: ArmStatus | None, said: str) -> None:
    got, reason = assembly_status(SimpleNamespace(**{"stopped": False, "error": False,
                                                      "estop_button": 0, "estop_source": 0,
                                                      **fields}))
    assert got == status
    assert said in reason


def test_an_rsdk_1_1_assembly_state_without_ready_counts_enabled_as_ready() -> None:
    msg = SimpleNamespace(enabled=True, stopped=False, error=False, estop_button=0,
                          estop_source=0)
    assert assembly_status(msg) == (None, "")


def test_read_state_reports_the_robot_s_state(bridge: FakeBridge) -> None:
    arm = _arm(bridge)
    st = arm.read_state(timeout_s=0.0)
    assert (st.status, st.reason) == ("disabled", "robot/state: not enabled")
    arm.enable(timeout_s=1.0)
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.IDLE
    bridge.press_estop()  # between two joint_states: the state read says so at once
    st = arm.read_state(timeout_s=0.0)
    assert st.status == ArmStatus.ESTOP
    assert "e-stop button pressed" in st.reason
    bridge.publish_joints()
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.ESTOP


def test_a_stale_robot_state_makes_the_status_say_so_and_stale_joints_are_an_error(
        bridge: FakeBridge, monkeypatch: pytest.MonkeyPatch) -> None:
    now = [1000.0]
    monkeypatch.setattr(baxter_arm, "time", SimpleNamespace(monotonic=lambda: now[0]))
    arm = _arm(bridge, robot_state_timeout_s=1.0, state_max_age_s=0.5)
    arm.enable(timeout_s=1.0)
    now[0] += 0.4
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.IDLE
    now[0] += 0.7  # robot/state 1.1 s old; joints 1.1 s old
    with pytest.raises(ArmError, match=r"joint_states stale: the last one is 1\.100 s old"):
        arm.read_state(timeout_s=0.0)
    bridge.publish_joints()
    st = arm.read_state(timeout_s=0.0)
    assert st.status == ArmStatus.NOT_READY
    assert "robot/state stale: the last one is 1.100 s old" in st.reason


# -- enable, settings, reset, close ---------------------------------------------------------
def test_a_lost_first_enable_is_re_sent_with_the_settings(bridge: FakeBridge) -> None:
    arm = _arm(bridge, speed_ratio=0.8)
    bridge.drop_enables = 1
    before = len(bridge.sent("robot/limb/left/set_speed_ratio"))
    arm.enable(timeout_s=1.0)
    assert bridge.enabled
    assert bridge.sent("robot/set_super_enable") == [True, True]
    assert len(bridge.sent("robot/limb/left/set_speed_ratio")) >= before + 2
    assert bridge.speed_ratio == 0.8


def test_enable_resends_the_settings_every_time_and_is_cheap_when_enabled(
        bridge: FakeBridge) -> None:
    arm = _arm(bridge, speed_ratio=0.8)
    assert bridge.sent("robot/joint_state_publish_rate") == [100]  # set on connect
    arm.enable(timeout_s=1.0)
    enables = len(bridge.sent("robot/set_super_enable"))
    bridge.speed_ratio = 0.3  # e.g. a lost setting, or another program's
    arm.enable(timeout_s=1.0)  # before the next trial
    assert bridge.speed_ratio == 0.8
    assert len(bridge.sent("robot/set_super_enable")) == enables  # nothing else to do
    assert bridge.sent("robot/joint_state_publish_rate")[-1] == 100
    assert bridge.sent("robot/limb/left/joint_command_timeout")[-1] == 0.2


def test_enable_of_an_estopped_robot_fails_at_once_naming_the_state(
        bridge: FakeBridge) -> None:
    arm = _arm(bridge)
    bridge.press_estop()
    with pytest.raises(ArmError, match=r"did not confirm enabled=True.*e-stop button pressed"):
        arm.enable(timeout_s=5.0)
    assert len(bridge.sent("robot/set_super_enable")) == 1


def test_reset_clears_a_released_estop_and_is_refused_while_pressed(
        bridge: FakeBridge) -> None:
    arm = _arm(bridge)
    arm.enable(timeout_s=1.0)
    bridge.press_estop()
    with pytest.raises(ArmError, match="e-stop button is pressed"):
        arm.reset()
    assert bridge.sent("robot/set_super_reset") == []
    bridge.release_estop()
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.ESTOP  # released: still stopped
    arm.reset()
    assert bridge.sent("robot/set_super_reset") == [None]
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.DISABLED
    arm.enable(timeout_s=1.0)
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.IDLE


def test_close_never_disables_and_restores_the_speed_ratio(
        bridge: FakeBridge, caplog: pytest.LogCaptureFixture) -> None:
    arm = _arm(bridge, speed_ratio=1.0, command_timeout_s=0.25)
    arm.enable(timeout_s=1.0)
    assert bridge.speed_ratio == 1.0
    with caplog.at_level(logging.INFO, logger="drivers.baxter.arm"):
        arm.close()
    assert bridge.enabled
    assert False not in bridge.sent("robot/set_super_enable")
    assert bridge.speed_ratio == 0.3  # Baxter's default: the ratio outlives the program
    assert bridge.sent("robot/limb/left/joint_command_timeout")[-1] == 0.2
    assert not bridge.declared
    assert any("speed ratio back to Baxter's default 0.3" in r.getMessage()
               for r in caplog.records)


def test_disable_is_explicit_and_confirmed(bridge: FakeBridge) -> None:
    arm = _arm(bridge)
    arm.enable(timeout_s=1.0)
    arm.disable()
    assert not bridge.enabled
    assert arm.read_state(timeout_s=0.0).status == ArmStatus.DISABLED


# -- the guarded paths keep the robot's state ----------------------------------------------
def test_guarded_baxter_reports_an_estop_mid_stream_and_the_watchdog_holds(
        bridge: FakeBridge) -> None:
    arm = _arm(bridge)
    now = [0.0]
    guarded = GuardedArm(arm, baxter_left_arm_limits(), clock=lambda: now[0])
    guarded.enable(timeout_s=1.0)
    q = list(HOME)
    with bridge.streaming():
        for _ in range(3):
            q[0] += 0.005
            now[0] += 0.01
            guarded.send(q)
        assert guarded.read_state(timeout_s=0.0).status == ArmStatus.TRACKING
        bridge.press_estop()
        st = guarded.read_state(timeout_s=0.0)
    assert st.status == ArmStatus.ESTOP
    assert "e-stop button pressed" in st.reason
    assert st.command_seq == 3
    assert guarded.watchdog.status == ArmStatus.HOLDING
    assert "arm estop" in guarded.watchdog.reason


class EstopArm(KinematicArm):
    """An arm whose robot reports an e-stop once ``estop_after`` commands were sent."""

    estop_after = 10**9

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        st = super().read_state(timeout_s)
        if len(self.sent) < self.estop_after:
            return st
        return msgspec.structs.replace(st, status=ArmStatus.ESTOP.value,
                                       reason="robot/state: e-stop button pressed")


def test_an_estop_mid_stream_through_the_guard_aborts_with_the_robot_s_reason() -> None:
    arm = EstopArm(BAXTER_LEFT_JOINTS, HOME)
    arm.estop_after = 3
    clock = SimpleNamespace(t=0.0)
    clock.now_s = lambda: clock.t
    clock.sleep_until = lambda t: setattr(clock, "t", max(clock.t, t))
    guarded = GuardedArm(arm, baxter_left_arm_limits(), clock=clock.now_s)
    n = 10
    q = [[h + 0.001 * k for h in HOME] for k in range(n)]
    with guarded:
        guarded.enable()
        with pytest.raises(StreamAborted,
                           match="arm estop during the pour: robot/state: e-stop button"):
            stream_joint_trajectory(guarded, clock, [0.01 * k for k in range(n)], q,
                                    [[0.1] * 7] * n, t_start_s=0.0, period_s=0.01)
    assert len(arm.sent) == 3


def test_an_estop_mid_pour_aborts_the_trial_with_the_robot_s_reason() -> None:
    from test_trial_executor import CELL, SHORT, ManualClock, ScriptedScale

    from baxter_pour.trial import ExecutorConfig, TrialExecutor, TrialStatus

    arm = EstopArm(BAXTER_LEFT_JOINTS, CELL.home_q_rad)
    arm.estop_after = 50
    clock = ManualClock()
    guarded = GuardedArm(arm, baxter_left_arm_limits(), clock=clock.now_s)
    with guarded:
        guarded.enable()
        out = TrialExecutor(guarded, ScriptedScale(), clock, CELL, config=ExecutorConfig(),
                            simulated=True).run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert "estop" in out.reason
    assert "e-stop button pressed" in out.reason
    assert not math.isnan(out.tracking_error_rad)


def test_the_endpoint_publishes_the_robot_s_estop_and_closing_does_not_disable() -> None:
    from test_arm_contract import WATCHDOG, Controller, Target

    from drivers.arm.endpoint import ArmEndpoint, ArmEndpointConfig
    from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

    port, cell = free_port(), "robot-state-ep"
    arm = EstopArm(BAXTER_LEFT_JOINTS, HOME)
    limits = baxter_left_arm_limits()
    session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell, node="arm")
    with session, ArmEndpoint(ArmEndpointConfig(cell=cell, watchdog=WATCHDOG), session, arm,
                              limits) as endpoint:
        target = Target(cell, "left", port, BAXTER_LEFT_JOINTS, HOME, limits, WATCHDOG)
        with Controller(target) as ctrl:
            q = list(HOME)
            q[0] += 0.01
            seq = ctrl.send(q)
            ctrl.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
            arm.estop_after = 0
            s = ctrl.wait(lambda s: s.status == ArmStatus.ESTOP)
            assert s.reason == "robot/state: e-stop button pressed"
            assert endpoint.watchdog.status == ArmStatus.HOLDING
            assert "arm estop" in endpoint.watchdog.reason
    assert arm.enabled  # the endpoint closed; the arm still holds the bottle
