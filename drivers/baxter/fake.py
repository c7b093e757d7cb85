"""A fake Baxter behind a fake zenoh-bridge-ros1, for tests and ``baxter-pour doctor``.

It stands where the bridge + Baxter's ROS master would, and is built from their sources,
never from this project's driver (it imports no key or md5 code of :mod:`.ros1`; rosbags
only serializes):

- keys: zenoh-plugin-ros1 ``topic_utilities.rs`` ``ros_mapping_format``:
  ``<hex type>/<md5>/<bridge namespace>/<topic>`` on the main branch (since 3d90897),
  ``<hex type>/<md5>/<topic>`` in releases 0.11.x / 1.0.0-rc (``bridge_format``);
- discovery beacons: ``discovery.rs`` ``discovery_format``
  ``ros1_discovery_info/*/<pub|sub>/<hex type>/<md5>/<bridge namespace or *>/<topic>``,
  empty payload, every second (``aloha_declaration.rs``), for each ROS publisher (``pub``)
  and subscriber (``sub``) the bridge serves, with the md5 the ROS node declared;
- md5 sums: ROS's own (``genmsg``, tests/data/ros1/golden.json), typed in below;
- the unlatched bridge publisher: its first messages before Baxter's TCPROS connection
  are lost (``drop_first`` per topic, again after :meth:`reconnect`);
- robot behaviour: RethinkRobotics/baxter_interface (``robot_enable.py``: enable until
  ``robot/state.enabled`` agrees, ``robot/set_super_reset`` clears stopped/error/e-stop to
  ``enabled=False stopped=False error=False estop_button=0 estop_source=0`` and is refused
  while the button is pressed, ``robot/set_super_stop`` sets ``stopped``; ``limb.py``:
  speed ratio default 0.3, ``joint_command_timeout``), baxter_common's ``AssemblyState``
  (RSDK 1.2 has ``ready``, 1.0/1.1 not; e-stop button/source codes) and ``baxter.urdf``
  (velocity limits), the SDK wiki (``robot/joint_state_publish_rate``, std_msgs/UInt16, Hz);
- ``robot/joint_states``: all 17 joints in the real robot's order (alphabetical: head_nod,
  head_pan, left_e0, left_e1, left_s0, ..., right_w2, torso_t0; as real robots' recordings
  in public Baxter code show, e.g. "Length 17: Real Baxter 'head_nod', 'head_pan',
  'left_e0', ..., 'torso_t0'"), plus, like the real robot, a one-joint gripper JointState
  now and then (``gripper_every``).

POSITION_MODE moves each joint toward its command by at most ``speed_ratio`` x its URDF
velocity limit per second (tracking lags as on the robot); RAW_POSITION_MODE goes straight
there. Without a command for ``joint_command_timeout`` the robot leaves command mode and
holds.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import logging
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Self

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drivers import resources
from drivers.link.session import (
    STATE_QOS,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
)
from drivers.worker import Worker

__all__ = ["ALL_JOINTS", "MD5", "FakeBaxter", "FakeFormat", "fake_baxter_cell"]

logger = logging.getLogger(__name__)

_ARM = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
#: The real robot's robot/joint_states order (module doc).
ALL_JOINTS = ("head_nod", "head_pan",
              *(f"left_{j}" for j in sorted(_ARM)), *(f"right_{j}" for j in sorted(_ARM)),
              "torso_t0")
#: baxter_description/urdf/baxter.urdf ``<limit velocity=...>`` (rad/s), per arm joint.
URDF_VELOCITY_RAD_S = {"s0": 1.5, "s1": 1.5, "e0": 1.5, "e1": 1.5,
                       "w0": 4.0, "w1": 4.0, "w2": 4.0}
#: baxter_interface limb.py: "The default ratio is `0.3`".
DEFAULT_SPEED_RATIO = 0.3
#: Baxter's joint_command_timeout default (RSDK: 0.2 s).
DEFAULT_COMMAND_TIMEOUT_S = 0.2
BEACON_PERIOD_S = 1.0
POSITION_MODE = 1  # baxter_core_msgs/JointCommand constants
RAW_POSITION_MODE = 4
ESTOP_BUTTON_UNPRESSED, ESTOP_BUTTON_PRESSED, ESTOP_BUTTON_UNKNOWN, ESTOP_BUTTON_RELEASED = (
    0, 1, 2, 3)
ESTOP_SOURCE_NONE, ESTOP_SOURCE_USER, ESTOP_SOURCE_UNKNOWN, ESTOP_SOURCE_FAULT = 0, 1, 2, 3

#: md5 sums as ROS's genmsg computes them (tests/data/ros1/golden.json; a test checks).
MD5 = {
    ("baxter_core_msgs/JointCommand", "1.2"): "19bfec8434dd568ab3c633d187c36f2e",
    ("baxter_core_msgs/AssemblyState", "1.2"): "356d9dd237ce73b2667da9235f541933",
    ("baxter_core_msgs/AssemblyState", "1.1"): "d7ff2b9fa7d5f688665ce44db4ee2af8",
    ("sensor_msgs/JointState", ""): "3066dcd76a6cfaef579bd0f34173e9fd",
    ("std_msgs/Bool", ""): "8b94c1b53db61fb6aed406028ad6332a",
    ("std_msgs/Float64", ""): "fdb28210bfa9d7c91146260178d9a584",
    ("std_msgs/UInt16", ""): "1df79edf208b629fe6b81923a544552d",
    ("std_msgs/Empty", ""): "d41d8cd98f00b204e9800998ecf8427e",
}

_MSG_DIR = Path(__file__).with_name("msg")


class FakeFormat(enum.Enum):
    """The bridge build the fake plays."""

    NAMESPACED = "namespaced"  # main branch, --bridge_namespace
    LEGACY = "legacy"  # 0.11.x, 1.0.0-rc


def _store(rsdk: str) -> Any:
    """rosbags types: RSDK 1.2's vendored definitions, 1.1's AssemblyState if asked."""
    store = get_typestore(Stores.ROS1_NOETIC)
    files = {p.stem: p for p in (_MSG_DIR / "baxter_core_msgs").glob("*.msg")}
    if rsdk == "1.1":
        files["AssemblyState"] = _MSG_DIR / "rsdk-1.1" / "baxter_core_msgs" / "AssemblyState.msg"
    types: dict[str, Any] = {}
    for stem, path in sorted(files.items()):
        types.update(get_types_from_msg(path.read_text(), f"baxter_core_msgs/msg/{stem}"))
    store.register(types)
    return store


class FakeBaxter:
    """``FakeBaxter(port, bridge_format="legacy", rsdk="1.1", ...)``; see the module doc.

    Events a test triggers: :meth:`press_estop`, :meth:`release_estop`, :meth:`disable`,
    :meth:`fault`, :meth:`set_ready`, :meth:`reconnect`. Faults to inject (e.g. for
    ``doctor``): no bridge (do not open it, or ``beacons=False``), the other key format
    (``bridge_format``), an RSDK 1.1 robot (``rsdk="1.1"``), a wildcard bridge
    (``namespace="*"``), an unknown robot version (``md5_override``), e-stop, disabled, not
    ready, slow ``joint_states`` (``rate_hz``), lost first messages (``drop_first``)."""

    def __init__(self, port: int, *, bridge_format: FakeFormat | str = FakeFormat.NAMESPACED,
                 namespace: str = "baxter", rsdk: str = "1.2", rate_hz: float = 100.0,
                 home_rad: Sequence[float] | None = None, limb: str = "left",
                 drop_first: int = 1, beacons: bool = True, gripper_every: int = 10,
                 md5_override: dict[str, str] | None = None, enabled: bool = False) -> None:
        if rsdk not in ("1.1", "1.2"):
            raise ValueError(f"rsdk {rsdk!r} is not '1.1' or '1.2'")
        if rate_hz <= 0:
            raise ValueError(f"rate_hz {rate_hz} must be > 0")
        self.port = port
        self.format = FakeFormat(bridge_format)
        self.namespace = namespace
        self.rsdk = rsdk
        self.rate_hz = float(rate_hz)
        self.limb = limb
        self.drop_first = drop_first
        """Messages lost on each subscribed topic before the TCPROS link is up."""
        self.beacons = beacons
        """False: no discovery beacons (a bridge whose discovery is blocked)."""
        self.gripper_every = gripper_every
        self.md5_override = dict(md5_override or {})
        """type name -> md5 the robot claims (a robot software version nobody vendored)."""
        self._types = _store(rsdk)
        self.q = dict.fromkeys(ALL_JOINTS, 0.0)
        self.qd = dict.fromkeys(ALL_JOINTS, 0.0)
        """Each joint's velocity over the last tick, rad/s (joint_states' velocity)."""
        if home_rad is not None:
            for j, v in zip(_ARM, home_rad, strict=True):
                self.q[f"{limb}_{j}"] = float(v)
        self.target: dict[str, float] = {}
        self.mode = POSITION_MODE
        self.enabled = enabled
        """At start: False as after power-on; True as after ``enable_robot.py -e``."""
        self.stopped = self.error = False
        self.ready_flag = True
        self.estop_button = ESTOP_BUTTON_UNPRESSED
        self.estop_source = ESTOP_SOURCE_NONE
        self.enable_requests = self.resets = 0
        self.reset_requests = 0
        """Reset requests received, refused ones included (``resets`` counts the obeyed)."""
        self.command_timeout_s = DEFAULT_COMMAND_TIMEOUT_S
        self.speed_ratio = DEFAULT_SPEED_RATIO
        self.commands: list[Any] = []
        self.received: dict[str, int] = {}
        """Messages that got through, per topic."""
        self.dropped: dict[str, int] = {}
        self.in_command_mode = False
        self._last_cmd_t = 0.0
        self._mode_start_t = 0.0
        self._lock = threading.Lock()
        self._put_lock = threading.Lock()
        """One put at a time (a Zenoh publisher is not shared across threads) and none once
        closing; events, callbacks and the worker all publish."""
        self._closing = False
        self._worker = Worker("fake-baxter", self._run)
        self.session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)),
                                   cell="fake-baxter", node="baxter")
        self.got_timeout = threading.Event()
        self.got_speed_ratio = threading.Event()
        self.got_enable = threading.Event()

    # -- the bridge's keys (module doc), independently of drivers.baxter.ros1 -------------
    def _md5(self, type_name: str) -> str:
        if type_name in self.md5_override:
            return self.md5_override[type_name]
        version = self.rsdk if type_name.startswith("baxter_core_msgs/") else ""
        if type_name == "baxter_core_msgs/JointCommand":
            version = "1.2"  # unchanged since RSDK 1.0
        return MD5[(type_name, version)]

    def key(self, type_name: str, topic: str) -> str:
        head = f"{type_name.encode().hex()}/{self._md5(type_name)}"
        topic = topic.strip("/")
        if self.format is FakeFormat.LEGACY:
            return f"{head}/{topic}"
        return f"{head}/{self.namespace}/{topic}"

    def beacon_key(self, kind: str, type_name: str, topic: str) -> str:
        ns = "*" if self.format is FakeFormat.LEGACY else self.namespace
        return (f"ros1_discovery_info/*/{kind}/{type_name.encode().hex()}/"
                f"{self._md5(type_name)}/{ns}/{topic.strip('/')}")

    def _cls(self, type_name: str) -> Any:
        pkg, _, name = type_name.partition("/")
        return self._types.types[f"{pkg}/msg/{name}"]

    def _ser(self, type_name: str, msg: Any) -> bytes:
        pkg, _, name = type_name.partition("/")
        return bytes(self._types.serialize_ros1(msg, f"{pkg}/msg/{name}"))

    def _de(self, type_name: str, sample: zenoh.Sample) -> Any:
        pkg, _, name = type_name.partition("/")
        return self._types.deserialize_ros1(sample.payload.to_bytes(), f"{pkg}/msg/{name}")

    # -- lifecycle ------------------------------------------------------------------------
    def open(self) -> Self:
        s = self.session.open()
        limb = f"robot/limb/{self.limb}"
        subs: list[tuple[str, str, Any]] = [
            ("baxter_core_msgs/JointCommand", f"{limb}/joint_command", self._on_cmd),
            ("std_msgs/Bool", "robot/set_super_enable", self._on_enable),
            ("std_msgs/Empty", "robot/set_super_reset", self._on_reset),
            ("std_msgs/Empty", "robot/set_super_stop", self._on_stop),
            ("std_msgs/Float64", f"{limb}/joint_command_timeout", self._on_timeout),
            ("std_msgs/Float64", f"{limb}/set_speed_ratio", self._on_speed),
            ("std_msgs/UInt16", "robot/joint_state_publish_rate", self._on_rate),
        ]
        self._beacon_keys: list[str] = []
        for type_name, topic, handler in subs:
            s.subscribe(self.key(type_name, topic), self._guard(type_name, topic, handler))
            self._beacon_keys.append(self.beacon_key("sub", type_name, topic))
        pubs = (("sensor_msgs/JointState", "robot/joint_states"),
                ("baxter_core_msgs/AssemblyState", "robot/state"))
        self._js, self._as = (s.publisher(self.key(t, topic), STATE_QOS) for t, topic in pubs)
        self._beacon_keys += [self.beacon_key("pub", t, topic) for t, topic in pubs]
        resources.track(self, "fake-baxter", f"port {self.port}")
        self._worker.start()
        return self

    def close(self) -> None:
        self._worker.stop()
        with self._put_lock:
            self._closing = True
        self.session.close()
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- events a test triggers -----------------------------------------------------------
    def press_estop(self) -> None:
        """The red button: disabled and stopped until released and reset."""
        self._assert_stop(ESTOP_BUTTON_PRESSED, ESTOP_SOURCE_USER)

    def _assert_stop(self, button: int, source: int, *, error: bool = False) -> None:
        with self._lock:
            self.enabled = False
            self.stopped = True
            self.error = self.error or error
            self.estop_button = button
            self.estop_source = source
            self._hold()
        self._publish_assembly()

    def release_estop(self) -> None:
        """Released but still stopped: only robot/set_super_reset clears it."""
        with self._lock:
            if self.estop_button == ESTOP_BUTTON_PRESSED:
                self.estop_button = ESTOP_BUTTON_RELEASED
        self._publish_assembly()

    def disable(self) -> None:
        """Disabled from outside (another program, the robot's own safety)."""
        with self._lock:
            self.enabled = False
            self._hold()
        self._publish_assembly()

    def fault(self) -> None:
        """A joint fault: the motor controller asserts the e-stop (source FAULT)."""
        self._assert_stop(ESTOP_BUTTON_UNKNOWN, ESTOP_SOURCE_FAULT, error=True)

    def set_ready(self, ready: bool) -> None:
        """``ready`` False: enabled but not ready to operate (e.g. homing; RSDK 1.2)."""
        with self._lock:
            self.ready_flag = ready
        self._publish_assembly()

    def reconnect(self) -> None:
        """The bridge's ROS publishers are recreated: the next ``drop_first`` messages on
        each topic are lost again."""
        with self._lock:
            self.received.clear()
            self.dropped.clear()

    @property
    def ready(self) -> bool:
        return self.enabled and self.ready_flag and not self.stopped

    # -- subscriptions --------------------------------------------------------------------
    def _guard(self, type_name: str, topic: str, handler: Any) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            with self._lock:
                lost = self.dropped.get(topic, 0)
                if lost < self.drop_first and not self.received.get(topic):
                    self.dropped[topic] = lost + 1
                    logger.info("fake baxter: %s message %d lost (bridge publisher not yet "
                                "connected to Baxter)", topic, lost + 1)
                    return
            try:
                msg = self._de(type_name, sample)
            except Exception as exc:  # the real robot's rospy drops a bad message
                logger.warning("fake baxter: dropped a garbled %s on %s: %s", type_name,
                               topic, exc)
                return
            with self._lock:
                self.received[topic] = self.received.get(topic, 0) + 1
            handler(msg)
        return on_sample

    def _hold(self) -> None:
        self.in_command_mode = False
        self.target.clear()

    def _on_cmd(self, msg: Any) -> None:
        with self._lock:
            self.commands.append(msg)
            if not self.enabled:
                return
            self._last_cmd_t = time.monotonic()
            if not self.in_command_mode:
                self._mode_start_t = self._last_cmd_t  # motion starts now, not at the tick
            self.in_command_mode = True
            self.mode = int(msg.mode)
            for n, v in zip(msg.names, msg.command, strict=True):
                if n in self.q:
                    self.target[n] = float(v)
                    if self.mode == RAW_POSITION_MODE:
                        self.q[n] = float(v)

    def _on_enable(self, msg: Any) -> None:
        with self._lock:
            self.enable_requests += 1
            on = bool(msg.data)
            if on and self.stopped:
                logger.info("fake baxter: enable refused: robot stopped (reset first)")
            else:
                self.enabled = on
                if not on:
                    self._hold()
        self.got_enable.set()
        self._publish_assembly()

    def _on_reset(self, msg: Any) -> None:
        with self._lock:
            self.reset_requests += 1
            if self.stopped and self.estop_button == ESTOP_BUTTON_PRESSED:
                logger.info("fake baxter: reset refused: e-stop button pressed")
            else:
                self.resets += 1
                self.enabled = self.stopped = self.error = False
                self.estop_button = ESTOP_BUTTON_UNPRESSED
                self.estop_source = ESTOP_SOURCE_NONE
                self._hold()
        self._publish_assembly()

    def _on_stop(self, msg: Any) -> None:
        # AssemblyState: button UNKNOWN "when estop was asserted by a non-user source"
        self._assert_stop(ESTOP_BUTTON_UNKNOWN, ESTOP_SOURCE_UNKNOWN)

    def _on_timeout(self, msg: Any) -> None:
        self.command_timeout_s = float(msg.data)
        self.got_timeout.set()

    def _on_speed(self, msg: Any) -> None:
        self.speed_ratio = min(1.0, max(0.0, float(msg.data)))  # limb.py: clipped
        self.got_speed_ratio.set()

    def _on_rate(self, msg: Any) -> None:
        if int(msg.data) > 0:
            self.rate_hz = float(msg.data)

    # -- publications ---------------------------------------------------------------------
    def assembly_state(self) -> Any:
        with self._lock:
            fields = {"enabled": self.enabled, "stopped": self.stopped, "error": self.error,
                      "estop_button": self.estop_button, "estop_source": self.estop_source}
            if self.rsdk == "1.2":
                fields["ready"] = self.ready
        return self._cls("baxter_core_msgs/AssemblyState")(**fields)

    def _put(self, publisher: zenoh.Publisher, payload: bytes) -> None:
        with self._put_lock:
            if not self._closing:
                publisher.put(payload)

    def _publish_assembly(self) -> None:
        self._put(self._as, self._ser("baxter_core_msgs/AssemblyState", self.assembly_state()))

    def _header(self, seq: int) -> Any:
        ts = self._types.types
        now = time.time_ns()
        return ts["std_msgs/msg/Header"](
            seq=seq, stamp=ts["builtin_interfaces/msg/Time"](sec=now // 1_000_000_000,
                                                            nanosec=now % 1_000_000_000),
            frame_id="")

    def _publish_joints(self, seq: int) -> None:
        with self._lock:
            q = np.array([self.q[n] for n in ALL_JOINTS], dtype=np.float64)
            qd = np.array([self.qd[n] for n in ALL_JOINTS], dtype=np.float64)
        js = self._cls("sensor_msgs/JointState")
        msg = js(header=self._header(seq), name=list(ALL_JOINTS), position=q,
                 velocity=qd, effort=np.zeros_like(q))
        self._put(self._js, self._ser("sensor_msgs/JointState", msg))
        if self.gripper_every and seq % self.gripper_every == 0:
            one = np.zeros(1)
            grip = js(header=self._header(seq), name=[f"{self.limb[0]}_gripper_l_finger_joint"],
                      position=one, velocity=one, effort=one)
            self._put(self._js, self._ser("sensor_msgs/JointState", grip))

    def _publish_beacons(self) -> None:
        with self._put_lock:
            for key in self._beacon_keys if not self._closing else ():
                self.session.raw.put(key, b"", priority=zenoh.Priority.BACKGROUND,
                                     congestion_control=zenoh.CongestionControl.DROP)

    def _step(self, last: float, now: float) -> None:
        with self._lock:
            for name in self.qd:
                self.qd[name] = 0.0
            dt = now - max(last, self._mode_start_t)
            if self.in_command_mode and (
                    time.monotonic() - self._last_cmd_t > self.command_timeout_s):
                self._hold()  # Baxter drops out of command mode, holds
                logger.info("fake baxter: no command for %s s: out of command mode, holding",
                            self.command_timeout_s)
            if not (self.enabled and self.in_command_mode) or dt <= 0:
                return
            for name, goal in self.target.items():
                joint = name.partition("_")[2]
                step = self.speed_ratio * URDF_VELOCITY_RAD_S.get(joint, 1.5) * dt
                q = self.q[name]
                self.q[name] = min(goal, q + step) if goal >= q else max(goal, q - step)
                self.qd[name] = (self.q[name] - q) / dt

    def _run(self) -> None:
        seq = 0
        now = time.monotonic()
        next_t = next_beacon = next_state = now
        last = now
        while not self._worker.stop_event.is_set():
            now = time.monotonic()
            if self.beacons and now >= next_beacon:
                self._publish_beacons()
                next_beacon = now + BEACON_PERIOD_S
            self._step(last, now)
            last = now
            seq += 1
            self._publish_joints(seq)
            if now >= next_state:
                self._publish_assembly()
                next_state = now + 0.1
            next_t += 1.0 / self.rate_hz
            self._worker.stop_event.wait(max(0.0, next_t - time.monotonic()))


@contextlib.contextmanager
def fake_baxter_cell(
    *, cell: str, home_rad: Sequence[float], watchdog: Any = None,
    baxter: dict[str, Any] | None = None, **fake_options: Any
) -> Iterator[tuple[int, FakeBaxter]]:
    """A fake Baxter plus the real bridge-side arm endpoint serving ``cell`` on the link.

    Yields ``(port, fake)``: the controller connects to ``port``. ``fake_options`` go to
    :class:`FakeBaxter` (``bridge_format``, ``namespace``, ``rsdk``, ``drop_first``...),
    ``baxter`` to the driver's ``BaxterConfig`` (default: the fake's namespace, if any).
    """
    from drivers.arm.endpoint import ArmEndpoint, ArmEndpointConfig
    from drivers.arm.watchdog import WatchdogConfig
    from drivers.baxter.arm import BaxterArm, BaxterConfig
    from drivers.limits import baxter_left_arm_limits

    baxter_port, link_port = free_port(), free_port()
    with FakeBaxter(baxter_port, home_rad=home_rad, **fake_options) as fake:
        session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(link_port),),
                          connect=(loopback_endpoint(baxter_port),)),
            cell=cell, node="arm",
        )
        with session, ArmEndpoint(
            ArmEndpointConfig(cell=cell, watchdog=watchdog or WatchdogConfig()),
            session,
            BaxterArm(BaxterConfig(**(baxter if baxter is not None else {
                "namespace": fake.namespace if fake.format is FakeFormat.NAMESPACED else None
            })), session),
            baxter_left_arm_limits(),
        ):
            yield link_port, fake


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.baxter.fake --port N [fault options]``: a fake Baxter + bridge
    until SIGINT/SIGTERM, for trying ``baxter-pour doctor`` or a cell by hand or from a
    test's subprocess. Prints one line ``fake baxter on <endpoint>`` once it listens."""
    parser = argparse.ArgumentParser(prog="python -m drivers.baxter.fake",
                                     description=main.__doc__)
    parser.add_argument("--port", type=int, required=True, help="loopback port to listen on")
    parser.add_argument("--bridge-format", choices=[f.value for f in FakeFormat],
                        default=FakeFormat.NAMESPACED.value)
    parser.add_argument("--namespace", default="baxter", help="bridge namespace (namespaced)")
    parser.add_argument("--rsdk", choices=("1.1", "1.2"), default="1.2")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="joint_states rate")
    parser.add_argument("--drop-first", type=int, default=1,
                        help="messages lost per topic before the link is up")
    parser.add_argument("--home", type=float, nargs=7, metavar="RAD", help="left arm start")
    parser.add_argument("--no-beacons", action="store_true", help="no discovery beacons")
    parser.add_argument("--enabled", action="store_true", help="start enabled")
    parser.add_argument("--estop", action="store_true", help="start with the e-stop pressed")
    parser.add_argument("--not-ready", action="store_true", help="enabled but not ready")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with FakeBaxter(args.port, bridge_format=args.bridge_format, namespace=args.namespace,
                    rsdk=args.rsdk, rate_hz=args.rate_hz, home_rad=args.home,
                    drop_first=args.drop_first, beacons=not args.no_beacons,
                    enabled=args.enabled) as fake:
        if args.estop:
            fake.press_estop()
        if args.not_ready:
            fake.set_ready(False)
        print(f"fake baxter on {loopback_endpoint(args.port)}", flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
