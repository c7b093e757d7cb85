"""A fake Baxter for tests: a Zenoh peer speaking zenoh-bridge-ros1's bytes on its keys.

It stands where ``zenoh-bridge-ros1`` + Baxter's ROS master would: it subscribes to the
joint command, enable, command-timeout and speed-ratio topics and publishes
``robot/joint_states`` (all of Baxter's arm joints plus the head) and ``robot/state`` at
``rate_hz``. Enabled, it goes to each commanded position at once; like the real robot it
drops out of command mode after ``joint_command_timeout`` without a command.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any, Self

import numpy as np
import zenoh

from drivers import resources
from drivers.baxter import ros1
from drivers.link.session import (
    STATE_QOS,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
)
from drivers.worker import Worker

__all__ = ["FakeBaxter", "fake_baxter_cell"]

_ARM = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
ALL_JOINTS = ("head_pan", *(f"left_{j}" for j in _ARM), *(f"right_{j}" for j in _ARM))

logger = logging.getLogger(__name__)


class FakeBaxter:
    def __init__(self, port: int, *, namespace: str = "*", rate_hz: float = 100.0,
                 home_rad: Sequence[float] | None = None) -> None:
        self.port = port
        self.namespace = namespace
        self.rate_hz = rate_hz
        self.q = dict.fromkeys(ALL_JOINTS, 0.0)
        if home_rad is not None:
            for j, v in zip(_ARM, home_rad, strict=True):
                self.q[f"left_{j}"] = v
        self.enabled = False
        self.estop = False
        """Set to simulate the e-stop: enable requests are refused, robot/state stopped."""
        self.drop_enables = 0
        """Lose this many enable requests (the bridge's unlatched ROS publisher before
        Baxter's TCPROS connection is up): only a re-sent one arrives."""
        self.enable_requests = 0
        # Baxter's own default (RSDK joint_command_timeout, 0.2 s), typed here on purpose:
        # a fake is built from the robot's documentation, not from the project's code.
        self.command_timeout_s = 0.2
        self.speed_ratio = 0.3
        self.commands: list[Any] = []
        self.in_command_mode = False
        self._last_cmd_t = 0.0
        self._lock = threading.Lock()
        self._worker = Worker("fake-baxter", self._run)
        self.session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)),
                                   cell="fake-baxter", node="baxter")
        self.got_timeout = threading.Event()
        self.got_speed_ratio = threading.Event()

    def key(self, t: ros1.RosType, topic: str) -> str:
        return ros1.bridge_key(t, topic, self.namespace)

    def open(self) -> Self:
        s = self.session.open()
        s.subscribe(self.key(ros1.JOINT_COMMAND, "robot/limb/left/joint_command"), self._on_cmd)
        s.subscribe(self.key(ros1.BOOL, "robot/set_super_enable"), self._on_enable)
        s.subscribe(self.key(ros1.FLOAT64, "robot/limb/left/joint_command_timeout"),
                    self._on_timeout)
        s.subscribe(self.key(ros1.FLOAT64, "robot/limb/left/set_speed_ratio"), self._on_speed)
        self._js = s.publisher(self.key(ros1.JOINT_STATE, "robot/joint_states"), STATE_QOS)
        self._as = s.publisher(self.key(ros1.ASSEMBLY_STATE, "robot/state"), STATE_QOS)
        resources.track(self, "fake-baxter", f"port {self.port}")
        self._worker.start()
        return self

    def close(self) -> None:
        self._worker.stop()
        self.session.close()
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(ros1.JOINT_COMMAND, sample)
        if msg is None:
            return
        with self._lock:
            self.commands.append(msg)
            if not self.enabled:
                return
            self.in_command_mode = True
            self._last_cmd_t = time.monotonic()
            for n, v in zip(msg.names, msg.command, strict=True):
                if n in self.q:
                    self.q[n] = float(v)

    def _on_enable(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(ros1.BOOL, sample)
        if msg is None:
            return
        with self._lock:
            self.enable_requests += 1
            if self.drop_enables > 0:
                self.drop_enables -= 1
                return
            self.enabled = bool(msg.data) and not self.estop
        self._publish_assembly()

    def _on_timeout(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(ros1.FLOAT64, sample)
        if msg is not None:
            self.command_timeout_s = float(msg.data)
            self.got_timeout.set()

    def _on_speed(self, sample: zenoh.Sample) -> None:
        msg = ros1.from_sample(ros1.FLOAT64, sample)
        if msg is not None:
            self.speed_ratio = float(msg.data)
            self.got_speed_ratio.set()

    def _publish_assembly(self) -> None:
        cls = ros1.ASSEMBLY_STATE.cls()
        msg = cls(ready=self.enabled, enabled=self.enabled, stopped=self.estop, error=False,
                  estop_button=1 if self.estop else 0, estop_source=1 if self.estop else 0)
        self._as.put(ros1.serialize(ros1.ASSEMBLY_STATE, msg))

    def _publish_joints(self, seq: int) -> None:
        ts = ros1.typestore().types
        now = time.time_ns()
        header = ts["std_msgs/msg/Header"](
            seq=seq, stamp=ts["builtin_interfaces/msg/Time"](sec=now // 1_000_000_000,
                                                            nanosec=now % 1_000_000_000),
            frame_id="")
        with self._lock:
            q = np.array([self.q[n] for n in ALL_JOINTS], dtype=np.float64)
        msg = ros1.JOINT_STATE.cls()(header=header, name=list(ALL_JOINTS), position=q,
                                     velocity=np.zeros_like(q), effort=np.zeros_like(q))
        self._js.put(ros1.serialize(ros1.JOINT_STATE, msg))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        seq = 0
        next_t = time.monotonic()
        while not self._worker.stop_event.is_set():
            seq += 1
            with self._lock:
                if self.in_command_mode and (
                        time.monotonic() - self._last_cmd_t > self.command_timeout_s):
                    self.in_command_mode = False  # Baxter drops out of command mode, holds
                    logger.info("fake baxter: no command for %s s: out of command mode, "
                                "holding", self.command_timeout_s)
            self._publish_joints(seq)
            if seq % 10 == 0:
                self._publish_assembly()
            next_t += period
            self._worker.stop_event.wait(max(0.0, next_t - time.monotonic()))


@contextlib.contextmanager
def fake_baxter_cell(
    *, cell: str, home_rad: Sequence[float], watchdog: Any = None
) -> Iterator[tuple[int, FakeBaxter]]:
    """A fake Baxter plus the real bridge-side arm endpoint serving ``cell`` on the link.

    Yields ``(port, fake)``: the controller connects to ``port``.
    """
    from drivers.arm.endpoint import ArmEndpoint, ArmEndpointConfig
    from drivers.arm.watchdog import WatchdogConfig
    from drivers.baxter.arm import BaxterArm, BaxterConfig
    from drivers.limits import baxter_left_arm_limits

    baxter_port, link_port = free_port(), free_port()
    with FakeBaxter(baxter_port, home_rad=home_rad) as fake:
        session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(link_port),),
                          connect=(loopback_endpoint(baxter_port),)),
            cell=cell, node="arm",
        )
        with session, ArmEndpoint(
            ArmEndpointConfig(cell=cell, watchdog=watchdog or WatchdogConfig()),
            session,
            BaxterArm(BaxterConfig(), session),
            baxter_left_arm_limits(),
        ):
            yield link_port, fake
