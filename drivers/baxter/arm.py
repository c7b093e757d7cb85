"""Baxter's arm through zenoh-bridge-ros1 (the :class:`~drivers.arm.interface.ArmInterface`).

- commands: ``baxter_core_msgs/JointCommand`` on ``robot/limb/<limb>/joint_command``, one
  per :meth:`BaxterArm.send` (the caller streams at the control rate, 100 Hz default);
- state: ``sensor_msgs/JointState`` from ``robot/joint_states`` (all of Baxter's joints;
  this arm's are picked out by name);
- enable: ``std_msgs/Bool`` on ``robot/set_super_enable``, confirmed by
  ``baxter_core_msgs/AssemblyState.enabled`` on ``robot/state``;
- on connect and on every :meth:`BaxterArm.enable`: ``std_msgs/Float64``
  ``robot/limb/<limb>/joint_command_timeout`` (s) and ``robot/limb/<limb>/set_speed_ratio``
  (0–1, POSITION_MODE only), ``std_msgs/UInt16`` ``robot/joint_state_publish_rate`` (Hz);
- reset: ``std_msgs/Empty`` on ``robot/set_super_reset`` (:meth:`BaxterArm.reset`).

Hold = stop streaming: Baxter itself leaves command mode and holds position after its
``joint_command_timeout`` (set to the watchdog's 0.2 s by default).

The bridge's ROS publishers are not latched, and a matching subscriber on the Zenoh side
says nothing about Baxter's TCPROS connection (DESIGN.md): like the SDK's
``RobotEnable`` (which publishes the enable in a loop until ``robot/state`` confirms it),
:meth:`BaxterArm.enable` re-sends the enable, and with it the one-shot settings, every
``resend_period_s`` until confirmed or ``timeout_s`` passes — one log line per re-send.
The SDK latches its settings publishers (``Limb``: ``latch=True``); the bridge cannot, so
every :meth:`~BaxterArm.enable` sends them again, and an enable of an arm ``robot/state``
already reports enabled costs only those puts: a cell calls it before every trial.

The robot's state (``robot/state``, ``baxter_core_msgs/AssemblyState``) is mapped into
:attr:`JointState.status <drivers.link.messages.JointState.status>` by
:func:`assembly_status`: e-stop, stopped, error, disabled, not ready (RSDK 1.2's ``ready``),
each with a reason that says what the robot said; a robot/state older than
``robot_state_timeout_s`` makes the status ``not_ready`` ("robot/state stale"). A
``joint_states`` older than ``state_max_age_s`` is an :class:`~drivers.errors.ArmError`
naming its age. The guarded paths (the watchdog's) never overwrite a hardware status.

Closing never disables the arm (a disabled Baxter goes limp, with a full bottle in its
gripper): only an explicit :meth:`~BaxterArm.disable` does. Closing puts the robot-global
settings back to Baxter's defaults (speed ratio 0.3, command timeout 0.2 s): they
persist after the program ends.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np
import zenoh

from drivers.arm.interface import ArmInterface
from drivers.baxter import ros1
from drivers.baxter.discovery import BridgeInfo, discover_bridge
from drivers.errors import ArmError, NotConnected
from drivers.limits import (
    BAXTER_COMMAND_TIMEOUT_S,
    BAXTER_DEFAULT_SPEED_RATIO,
    BAXTER_LEFT_JOINTS,
)
from drivers.link.messages import ArmStatus, JointState
from drivers.link.session import COMMAND_QOS, SERVICE_QOS, LinkSession, wait_matching

__all__ = ["POSITION_MODE", "RAW_POSITION_MODE", "BaxterArm", "BaxterConfig", "assembly_status"]

POSITION_MODE = 1
VELOCITY_MODE = 2
TORQUE_MODE = 3
RAW_POSITION_MODE = 4

logger = logging.getLogger(__name__)

# std_msgs types only this driver sends (RobotEnable.reset: std_msgs/Empty on
# robot/set_super_reset; baxter_examples: std_msgs/UInt16 on robot/joint_state_publish_rate).
EMPTY = ros1.EMPTY
UINT16 = ros1.UINT16

# baxter_core_msgs/AssemblyState's constants (baxter_common, AssemblyState.msg).
ESTOP_BUTTON_UNPRESSED, ESTOP_BUTTON_PRESSED = 0, 1
ESTOP_SOURCE_NONE = 0
_ESTOP_BUTTON = {0: "unpressed", 1: "pressed", 2: "unknown", 3: "released"}
_ESTOP_SOURCE = {0: "none", 1: "user (the e-stop button)", 2: "unknown",
                 3: "a joint fault", 4: "a lapse of the brain heartbeat"}
#: How long RobotEnable.disable waits for robot/state to confirm (s, the SDK's 5.0).
DISABLE_TIMEOUT_S = 5.0
#: How long RobotEnable.reset waits for robot/state to show the reset (s, the SDK's 3.0).
RESET_TIMEOUT_S = 3.0

_force_setattr = msgspec.structs.force_setattr


def assembly_status(msg: Any) -> tuple[ArmStatus | None, str]:
    """A ``baxter_core_msgs/AssemblyState`` as an arm status and its reason; ``(None, "")``
    for an enabled, ready robot (the watchdog's status then stands). RSDK 1.0/1.1's
    AssemblyState has no ``ready``: enabled counts as ready there.

    Precedence: e-stop (button pressed, or stopped with an e-stop source), stopped,
    error, disabled, not ready."""
    button, source = int(msg.estop_button), int(msg.estop_source)
    said = (f"robot/state: e-stop button {_ESTOP_BUTTON.get(button, button)}, "
            f"e-stop source {_ESTOP_SOURCE.get(source, source)}")
    if button == ESTOP_BUTTON_PRESSED or (msg.stopped and source != ESTOP_SOURCE_NONE):
        return ArmStatus.ESTOP, f"{said}: release the e-stop, reset, then enable"
    if msg.stopped:
        return ArmStatus.STOPPED, "robot/state: stopped (no e-stop source): reset, then enable"
    if msg.error:
        return ArmStatus.ERROR, ("robot/state: error (a component of the assembly has an "
                                 "error): check the robot's diagnostics, reset, then enable")
    if not msg.enabled:
        return ArmStatus.DISABLED, "robot/state: not enabled"
    if not getattr(msg, "ready", True):
        return ArmStatus.NOT_READY, "robot/state: enabled but not ready (e.g. homing)"
    return None, ""


@dataclass(frozen=True)
class BaxterConfig:
    """``namespace``: zenoh-bridge-ros1's ``--bridge_namespace`` (a NAMESPACED bridge; never
    ``*``: commands there reach every bridge); None: the one discovery finds.
    ``bridge_format``: ``"namespaced"`` or ``"legacy"`` (:class:`~drivers.baxter.ros1.
    BridgeFormat`); None: as discovered; set, a bridge of the other format is an error.
    ``discover``: read the format, namespace and md5s from the bridge's beacons at connect
    (False: the configured format and namespace, the RSDK 1.2 definitions).
    ``command_timeout_s``: Baxter's joint_command_timeout. ``speed_ratio``: POSITION_MODE
    speed (0–1; Baxter's default 0.3 is too slow for a time-optimal trajectory)."""

    limb: str = "left"
    joint_names: tuple[str, ...] = BAXTER_LEFT_JOINTS
    namespace: str | None = None
    bridge_format: str | None = None
    discover: bool = True
    discovery_timeout_s: float = 3.0
    mode: int = POSITION_MODE
    command_timeout_s: float = BAXTER_COMMAND_TIMEOUT_S
    speed_ratio: float = 1.0
    connect_timeout_s: float = 5.0
    resend_period_s: float = 0.1
    """Re-send an unconfirmed enable (and the settings) this often, s."""
    joint_state_rate_hz: int = 100
    """``robot/joint_state_publish_rate`` set on connect and every enable (Hz)."""
    state_max_age_s: float = 0.5
    """A ``joint_states`` older than this is stale: :meth:`BaxterArm.read_state` raises."""
    robot_state_timeout_s: float = 2.0
    """A ``robot/state`` older than this is stale: the status says ``not_ready``."""

    def __post_init__(self) -> None:
        if self.limb not in ("left", "right"):
            raise ArmError(f"limb {self.limb!r} is not left or right")
        if self.mode not in (POSITION_MODE, RAW_POSITION_MODE):
            raise ArmError(f"mode {self.mode} is not POSITION_MODE (1) or RAW_POSITION_MODE (4)")
        if not 0.0 < self.speed_ratio <= 1.0:
            raise ArmError(f"speed_ratio {self.speed_ratio} is not in (0, 1]")
        if not self.command_timeout_s > 0:
            raise ArmError(f"command_timeout_s {self.command_timeout_s} must be > 0")
        if not self.resend_period_s > 0:
            raise ArmError(f"resend_period_s {self.resend_period_s} must be > 0")
        if not self.discovery_timeout_s > 0:
            raise ArmError(f"discovery_timeout_s {self.discovery_timeout_s} must be > 0")
        formats = [f.value for f in ros1.BridgeFormat]
        if self.bridge_format is not None and self.bridge_format not in formats:
            raise ArmError(f"bridge_format {self.bridge_format!r} is not one of {formats}")
        if self.namespace is not None:
            ros1.check_command_namespace(self.namespace)
        if self.format is ros1.BridgeFormat.LEGACY and self.namespace is not None:
            raise ArmError(f"namespace {self.namespace!r} with bridge_format 'legacy': a "
                           f"released bridge has no namespace ({self.format.layout})")
        if not self.discover and (self.format is None or (
                self.format is ros1.BridgeFormat.NAMESPACED and self.namespace is None)):
            raise ArmError("discover = false needs bridge_format (and, namespaced, the "
                           "namespace) in the cell's [baxter] section")
        if not 1 <= self.joint_state_rate_hz <= 1000:
            raise ArmError(f"joint_state_rate_hz {self.joint_state_rate_hz} is not 1-1000")
        if not self.state_max_age_s > 0 or not self.robot_state_timeout_s > 0:
            raise ArmError(f"state_max_age_s {self.state_max_age_s} and robot_state_timeout_s "
                           f"{self.robot_state_timeout_s} must be > 0")

    @property
    def format(self) -> ros1.BridgeFormat | None:
        return None if self.bridge_format is None else ros1.BridgeFormat(self.bridge_format)


class BaxterArm(ArmInterface):
    """One of Baxter's arms over a :class:`LinkSession` connected to the bridge."""

    def __init__(self, config: BaxterConfig, session: LinkSession) -> None:
        self.config = config
        self.session = session
        self.joint_names = config.joint_names
        self._connected = False
        self._state_lock = threading.Condition()
        self._state: JointState | None = None
        self._state_t = 0.0
        self._state_seq = 0
        self._enabled_cond = threading.Condition()
        self._enabled: bool | None = None
        self._assembly: Any = None
        """The last AssemblyState (None: none yet), its time (monotonic) and mapping."""
        self._assembly_t = 0.0
        self._hw_status: str | None = ArmStatus.DISABLED.value
        self._hw_reason = "no robot/state received yet"
        self._entities: list[object] = []
        self.on_state: Callable[[JointState], None] | None = None
        """Told every state of this arm as it arrives (each ``robot/joint_states`` with
        this arm's joints, at Baxter's ``joint_state_rate_hz``), on the Zenoh thread that
        received it: keep it short, never block or raise."""

    def connect(self) -> None:
        if self._connected:
            return
        c = self.config
        limb = f"robot/limb/{c.limb}"
        s = self.session
        self._resolve_bridge()
        self._cmd_pub = s.publisher(self._key(ros1.JOINT_COMMAND, f"{limb}/joint_command"),
                                    COMMAND_QOS)
        self._enable_pub = s.publisher(self._key(ros1.BOOL, "robot/set_super_enable"),
                                       SERVICE_QOS)
        self._entities += [self._cmd_pub, self._enable_pub]
        self._entities.append(s.subscribe(self._key(ros1.JOINT_STATE, "robot/joint_states"),
                                          self._on_joint_states))
        self._entities.append(s.subscribe(self._key(ros1.ASSEMBLY_STATE, "robot/state"),
                                          self._on_robot_state))
        f64 = ros1.FLOAT64.cls()
        self._settings: list[tuple[zenoh.Publisher, bytes]] = []
        for topic, value in (("joint_command_timeout", c.command_timeout_s),
                             ("set_speed_ratio", c.speed_ratio)):
            pub = s.publisher(self._key(ros1.FLOAT64, f"{limb}/{topic}"), SERVICE_QOS)
            self._entities.append(pub)
            if not wait_matching(pub, c.connect_timeout_s):
                raise self._fault(f"nobody subscribes to {limb}/{topic} on the bridge within "
                                  f"{c.connect_timeout_s} s: is zenoh-bridge-ros1 reachable?")
            self._settings.append((pub, ros1.serialize(ros1.FLOAT64, f64(data=value))))
        self._send_settings()
        if not wait_matching(self._enable_pub, c.connect_timeout_s):
            raise self._fault(f"nobody subscribes to robot/set_super_enable within "
                              f"{c.connect_timeout_s} s")
        self._declare_robot_topics()
        self._connected = True

    # -- keys: the bridge's format, namespace and the robot's md5s ------------------------
    _TOPICS = ("robot/joint_states", "robot/state", "robot/set_super_enable")
    bridge: BridgeInfo | None = None
    """What discovery found at connect (None before, or with ``discover = false``)."""

    def _resolve_bridge(self) -> None:
        """The format, namespace and per-topic types the keys use: discovered (checked
        against the configuration) or configured."""
        c = self.config
        self._types: dict[str, ros1.RosType] = {}
        self.bridge = None
        if not c.discover:
            assert c.format is not None  # BaxterConfig checks it
            self._format, self._namespace = c.format, c.namespace
            return
        info = discover_bridge(self.session, c.discovery_timeout_s, namespace=c.namespace,
                               topics=(*self._TOPICS, f"robot/limb/{c.limb}/joint_command"))
        if c.format is not None and info.format is not c.format:
            raise self._fault(
                f"the bridge speaks {info.format.value} keys ({info.format.layout}), the cell "
                f"is configured for {c.format.value} ({c.format.layout}): set [baxter] "
                f"bridge_format = {info.format.value!r} or run the other bridge")
        if info.namespace is not None:
            ros1.check_command_namespace(info.namespace)
        self.bridge = info
        self._format, self._namespace = info.format, info.namespace
        if info.format is ros1.BridgeFormat.LEGACY:
            logger.warning("baxter %s arm: a legacy bridge has no namespace: every legacy "
                           "zenoh-bridge-ros1 on this Zenoh network gets these commands "
                           "(one robot per network, or a namespaced bridge)", c.limb)

    def _key(self, expected: ros1.RosType, topic: str) -> str:
        """The key of ``topic``, with the definition the robot uses for it (by its md5 in
        discovery; :class:`~drivers.baxter.ros1.UnknownMd5` naming both sums if unknown)."""
        md5 = None if self.bridge is None else self.bridge.md5(topic)
        ros_type = ros1.resolve(expected, md5, topic)
        if ros_type is not expected:
            logger.info("baxter %s arm: %s uses %s %s (md5 %s)", self.config.limb, topic,
                        ros_type.name, ros_type.release, ros_type.md5)
        self._types[topic.strip("/")] = ros_type
        return ros1.bridge_key(ros_type, topic, self._format, self._namespace)

    def _type(self, topic: str, default: ros1.RosType) -> ros1.RosType:
        """The definition :meth:`_key` chose for ``topic``."""
        return self._types.get(topic, default)

    def _declare_robot_topics(self) -> None:
        """The reset topic and the joint-state rate: a one-shot setting like the others,
        put without waiting for a subscriber (Baxter's own default rate is 100 Hz)."""
        c, s = self.config, self.session
        self._reset_pub = s.publisher(self._key(EMPTY, "robot/set_super_reset"), SERVICE_QOS)
        rate_pub = s.publisher(self._key(UINT16, "robot/joint_state_publish_rate"), SERVICE_QOS)
        self._entities += [self._reset_pub, rate_pub]
        rate = ros1.serialize(UINT16, UINT16.cls()(data=c.joint_state_rate_hz))
        self._settings.append((rate_pub, rate))
        rate_pub.put(rate)
        # What close() puts back (robot-global, they outlive us); connect declared the
        # command timeout, then the speed ratio.
        f64 = ros1.FLOAT64.cls()
        self._defaults = [(pub, ros1.serialize(ros1.FLOAT64, f64(data=value))) for (pub, _), value
                          in zip(self._settings[:2], (BAXTER_COMMAND_TIMEOUT_S,
                                                      BAXTER_DEFAULT_SPEED_RATIO), strict=True)]

    def _fault(self, message: str) -> ArmError:
        logger.error("baxter %s arm: %s", self.config.limb, message)
        return ArmError(message)

    def _send_settings(self) -> None:
        """The one-shot settings (command timeout, speed ratio), once more."""
        for pub, payload in self._settings:
            pub.put(payload)

    def _need(self) -> None:
        if not self._connected:
            raise NotConnected("BaxterArm: call connect() first")

    # -- callbacks ------------------------------------------------------------------------
    def _on_joint_states(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(ros1.JOINT_STATE, sample)
        if msg is None:
            return  # a garbled state is not a state; read_state times out if none arrive
        by_name = {n: i for i, n in enumerate(msg.name)}
        if not all(n in by_name for n in self.joint_names):
            return  # e.g. a gripper-only JointState: not this arm's
        idx = [by_name[n] for n in self.joint_names]

        def pick(arr: np.ndarray) -> list[float]:
            return [float(arr[i]) for i in idx] if len(arr) == len(msg.name) else []

        pos = pick(msg.position)
        vel = pick(msg.velocity) or [0.0] * len(idx)
        stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        status, reason = self._hw_status, self._hw_reason
        with self._state_lock:
            self._state_seq += 1
            state = self._state = JointState(
                self._state_seq, stamp_ns, list(self.joint_names), pos, vel, pick(msg.effort),
                status or ArmStatus.IDLE.value, reason)
            self._state_t = time.monotonic()
            self._state_lock.notify_all()
        on_state = self.on_state
        if on_state is not None:
            on_state(state)

    def _on_robot_state(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(self._type("robot/state", ros1.ASSEMBLY_STATE), sample)
        if msg is None:
            return
        status, reason = assembly_status(msg)
        with self._enabled_cond:
            if status != self._hw_status or reason != self._hw_reason:
                logger.log(logging.INFO if status in (None, ArmStatus.DISABLED)
                           else logging.WARNING, "baxter %s arm: %s", self.config.limb,
                           reason or "robot/state: enabled and ready")
            self._assembly, self._assembly_t = msg, time.monotonic()
            self._hw_status = None if status is None else status.value
            self._hw_reason = reason
            self._enabled = bool(msg.enabled)
            self._enabled_cond.notify_all()

    def _hardware(self, now_s: float) -> tuple[str | None, str]:
        """The robot's status (None: enabled and ready) and reason at monotonic ``now_s``."""
        age = now_s - self._assembly_t
        if self._assembly is not None and age > self.config.robot_state_timeout_s:
            return ArmStatus.NOT_READY.value, (
                f"robot/state stale: the last one is {age:.3f} s old (> robot_state_timeout_s "
                f"= {self.config.robot_state_timeout_s} s): the robot's state is unknown")
        return self._hw_status, self._hw_reason

    def _robot_says(self, enabled: bool) -> bool:
        """robot/state is current and says enabled=``enabled``."""
        return self._enabled is enabled and (
            time.monotonic() - self._assembly_t <= self.config.robot_state_timeout_s)

    # -- interface ------------------------------------------------------------------------
    def _set_enable(self, on: bool, timeout_s: float) -> None:
        """Send enabled=``on`` until ``robot/state`` confirms it (see the module doc); an
        enable that robot/state shows e-stopped or stopped fails at once (it cannot
        succeed before a release and a :meth:`reset`)."""
        self._need()
        payload = ros1.serialize(ros1.BOOL, ros1.BOOL.cls()(data=on))
        deadline = time.monotonic() + timeout_s
        sends = 0
        blocked = (ArmStatus.ESTOP.value, ArmStatus.STOPPED.value)

        def settled() -> bool:
            return self._robot_says(on) or (on and self._hw_status in blocked)

        while True:
            self._enable_pub.put(payload)
            sends += 1
            remaining = deadline - time.monotonic()
            with self._enabled_cond:
                done = self._enabled_cond.wait_for(
                    settled, max(0.0, min(self.config.resend_period_s, remaining)))
                last, status, reason = self._enabled, self._hw_status, self._hw_reason
            if done and not (on and status in blocked):
                return
            if done or remaining <= self.config.resend_period_s:
                why = reason if done else f"last AssemblyState.enabled: {last}"
                raise self._fault(
                    f"Baxter did not confirm enabled={on} on robot/state within {timeout_s} s "
                    f"after {sends} send(s) ({why})")
            logger.info("baxter %s arm: enabled=%s not confirmed after %d send(s) (last "
                        "AssemblyState.enabled: %s): re-sending", self.config.limb, on, sends,
                        last)
            if on:
                self._send_settings()

    def enable(self, timeout_s: float = 2.0) -> None:
        """Send the one-shot settings (every call: the bridge does not latch them), then
        enable until robot/state confirms; an arm already enabled costs only the puts.
        Unlike the SDK's ``RobotEnable.enable`` a stopped robot is not reset on its own:
        ArmError at once, naming the state (an operator releases the e-stop and calls
        :meth:`reset`)."""
        self._need()
        self._send_settings()
        if self._robot_says(True):
            return
        self._set_enable(True, timeout_s)

    def disable(self) -> None:
        """Disable the motors (the arm goes limp), confirmed by robot/state (SDK: 5 s)."""
        if self._connected:
            logger.info("baxter %s arm: disabling (explicit disable)", self.config.limb)
            self._set_enable(False, DISABLE_TIMEOUT_S)

    def reset(self, timeout_s: float = RESET_TIMEOUT_S) -> None:
        """``RobotEnable.reset``: clear a stopped robot's faults, leaving it disabled.

        Refused (ArmError) while robot/state shows the e-stop button pressed; re-sent
        until robot/state shows the reset or ``timeout_s`` passes (ArmError, with the
        SDK's hint) — unless only a non-fatal error persists (logged: enable works)."""
        self._need()
        a = self._assembly
        if a is not None and a.stopped and int(a.estop_button) == ESTOP_BUTTON_PRESSED:
            raise self._fault("cannot reset: robot/state says the e-stop button is pressed; "
                              "release it, then reset")
        if not wait_matching(self._reset_pub, self.config.connect_timeout_s):
            raise self._fault(f"nobody subscribes to robot/set_super_reset within "
                              f"{self.config.connect_timeout_s} s")

        def is_reset() -> bool:
            m = self._assembly
            return m is not None and not (m.enabled or m.stopped or m.error or
                                          int(m.estop_button) or int(m.estop_source))

        logger.info("baxter %s arm: resetting the robot", self.config.limb)
        deadline = time.monotonic() + timeout_s
        payload = ros1.serialize(EMPTY, EMPTY.cls()())
        while True:
            self._reset_pub.put(payload)
            remaining = deadline - time.monotonic()
            with self._enabled_cond:
                if self._enabled_cond.wait_for(
                        is_reset, max(0.0, min(self.config.resend_period_s, remaining))):
                    return
                m = self._assembly
            if remaining <= self.config.resend_period_s:
                break
        if m is not None and m.error and not m.stopped:
            logger.warning("baxter %s arm: reset cleared the stopped state but a non-fatal "
                           "error persists (check the robot's diagnostics)", self.config.limb)
            return
        raise self._fault(
            f"Baxter did not show a reset on robot/state within {timeout_s} s "
            f"({self._hw_reason}): check that ROS_IP or ROS_HOSTNAME on the bridge host is "
            "an address Baxter can reach")

    def send(self, positions_rad: Sequence[float],
             velocities_rad_s: Sequence[float] | None = None) -> None:
        self._need()
        if len(positions_rad) != len(self.joint_names):
            raise ArmError(f"{len(positions_rad)} positions for joints {self.joint_names}")
        msg = ros1.JOINT_COMMAND.cls()(
            mode=self.config.mode,
            command=np.asarray(positions_rad, dtype=np.float64),
            names=list(self.joint_names),
        )
        self._cmd_pub.put(ros1.serialize(ros1.JOINT_COMMAND, msg))

    def hold(self) -> None:
        """Stop streaming; Baxter holds after its joint_command_timeout."""

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        """The latest joint state with the robot's status (see the module doc): ArmError
        if none arrives within ``timeout_s`` or the latest is older than
        ``state_max_age_s``."""
        self._need()
        with self._state_lock:
            seen = self._state_seq
            if self._state is None or timeout_s > 0:
                self._state_lock.wait_for(lambda: self._state_seq != seen, timeout_s)
            st, t = self._state, self._state_t
        if st is None:  # the caller logs it (once per fault: it polls)
            raise ArmError(f"no sensor_msgs/JointState on robot/joint_states in {timeout_s} s")
        now = time.monotonic()
        if now - t > self.config.state_max_age_s:
            raise ArmError(f"robot/joint_states stale: the last one is {now - t:.3f} s old "
                           f"(> state_max_age_s = {self.config.state_max_age_s} s)")
        status, reason = self._hardware(now)
        status = status or ArmStatus.IDLE.value
        if status != st.status or reason != st.reason:  # robot/state changed since
            st = copy.copy(st)  # validated when built: only status and reason change
            _force_setattr(st, "status", status)
            _force_setattr(st, "reason", reason)
        return st

    def close(self) -> None:
        """Undeclare everything; the robot-global settings go back to Baxter's defaults.
        Never disables (see the module doc)."""
        if self._connected and self.session.is_open:
            logger.info("baxter %s arm: closing: speed ratio back to Baxter's default %s, "
                        "command timeout %s s; the arm stays enabled", self.config.limb,
                        BAXTER_DEFAULT_SPEED_RATIO, BAXTER_COMMAND_TIMEOUT_S)
            for pub, payload in self._defaults:
                pub.put(payload)
        for e in reversed(self._entities):
            if self.session.is_open:
                self.session.undeclare(e)
        self._entities.clear()
        self._connected = False
