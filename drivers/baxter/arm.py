"""Baxter's arm through zenoh-bridge-ros1 (the :class:`~drivers.arm.interface.ArmInterface`).

- commands: ``baxter_core_msgs/JointCommand`` on ``robot/limb/<limb>/joint_command``, one
  per :meth:`BaxterArm.send` (the caller streams at the control rate, 100 Hz default);
- state: ``sensor_msgs/JointState`` from ``robot/joint_states`` (all of Baxter's joints;
  this arm's are picked out by name);
- enable: ``std_msgs/Bool`` on ``robot/set_super_enable``, confirmed by
  ``baxter_core_msgs/AssemblyState.enabled`` on ``robot/state``;
- on connect: ``std_msgs/Float64`` ``robot/limb/<limb>/joint_command_timeout`` (s) and
  ``robot/limb/<limb>/set_speed_ratio`` (0–1, POSITION_MODE only).

Hold = stop streaming: Baxter itself leaves command mode and holds position after its
``joint_command_timeout`` (set to the watchdog's 0.2 s by default).

The bridge's ROS publishers are not latched, and a matching subscriber on the Zenoh side
says nothing about Baxter's TCPROS connection (DESIGN.md): like the SDK's
``RobotEnable`` (which publishes the enable in a loop until ``robot/state`` confirms it),
:meth:`BaxterArm.enable` re-sends the enable, and with it the one-shot settings, every
``resend_period_s`` until confirmed or ``timeout_s`` passes — one log line per re-send.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zenoh

from drivers.arm.interface import ArmInterface
from drivers.baxter import ros1
from drivers.baxter.discovery import BridgeInfo, discover_bridge
from drivers.errors import ArmError, NotConnected
from drivers.limits import BAXTER_COMMAND_TIMEOUT_S, BAXTER_LEFT_JOINTS
from drivers.link.messages import JointState
from drivers.link.session import COMMAND_QOS, SERVICE_QOS, LinkSession, wait_matching

__all__ = ["POSITION_MODE", "RAW_POSITION_MODE", "BaxterArm", "BaxterConfig"]

POSITION_MODE = 1
VELOCITY_MODE = 2
TORQUE_MODE = 3
RAW_POSITION_MODE = 4

logger = logging.getLogger(__name__)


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
        self._state_seq = 0
        self._enabled_cond = threading.Condition()
        self._enabled: bool | None = None
        self._entities: list[object] = []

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
        with self._state_lock:
            self._state_seq += 1
            self._state = JointState(self._state_seq, stamp_ns, list(self.joint_names), pos, vel,
                                     pick(msg.effort), "idle")
            self._state_lock.notify_all()

    def _on_robot_state(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(self._type("robot/state", ros1.ASSEMBLY_STATE), sample)
        if msg is None:
            return
        with self._enabled_cond:
            self._enabled = bool(msg.enabled)
            self._enabled_cond.notify_all()

    # -- interface ------------------------------------------------------------------------
    def _set_enable(self, on: bool, timeout_s: float) -> None:
        """Send enabled=``on`` until ``robot/state`` confirms it (see the module doc)."""
        self._need()
        payload = ros1.serialize(ros1.BOOL, ros1.BOOL.cls()(data=on))
        deadline = time.monotonic() + timeout_s
        sends = 0
        while True:
            if on and sends:
                self._send_settings()
            self._enable_pub.put(payload)
            sends += 1
            remaining = deadline - time.monotonic()
            with self._enabled_cond:
                if self._enabled_cond.wait_for(
                        lambda: self._enabled is on,
                        max(0.0, min(self.config.resend_period_s, remaining))):
                    return
                last = self._enabled
            if remaining <= self.config.resend_period_s:
                raise self._fault(
                    f"Baxter did not confirm enabled={on} on robot/state within {timeout_s} s "
                    f"after {sends} send(s) (last AssemblyState.enabled: {last})")
            logger.info("baxter %s arm: enabled=%s not confirmed after %d send(s) (last "
                        "AssemblyState.enabled: %s): re-sending", self.config.limb, on, sends,
                        last)

    def enable(self, timeout_s: float = 2.0) -> None:
        self._set_enable(True, timeout_s)

    def disable(self) -> None:
        if self._connected:
            self._enable_pub.put(ros1.serialize(ros1.BOOL, ros1.BOOL.cls()(data=False)))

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
        self._need()
        with self._state_lock:
            seen = self._state_seq
            if self._state is None or timeout_s > 0:
                self._state_lock.wait_for(lambda: self._state_seq != seen, timeout_s)
            if self._state is None:  # the caller logs it (once per fault: it polls)
                raise ArmError(f"no sensor_msgs/JointState on robot/joint_states in {timeout_s} s")
            return self._state

    def close(self) -> None:
        for e in reversed(self._entities):
            if self.session.is_open:
                self.session.undeclare(e)
        self._entities.clear()
        self._connected = False

