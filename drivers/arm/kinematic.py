"""An in-process ideal arm: it is wherever it was last commanded. The reference
implementation for the endpoint and contract tests (no hardware, no physics)."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

from drivers.arm.interface import ArmInterface
from drivers.errors import NotConnected
from drivers.link.messages import JointState

__all__ = ["KinematicArm"]

logger = logging.getLogger(__name__)


class KinematicArm(ArmInterface):
    def __init__(self, joint_names: Sequence[str], initial_rad: Sequence[float]) -> None:
        self.joint_names = tuple(joint_names)
        self._q = list(initial_rad)
        self._qd = [0.0] * len(self._q)
        self._connected = False
        self.enabled = False
        self.sent: list[list[float]] = []
        self._lock = threading.Lock()
        self._seq = 0

    def connect(self) -> None:
        self._connected = True

    def _need(self) -> None:
        if not self._connected:
            raise NotConnected("KinematicArm: call connect() first")

    def enable(self, timeout_s: float = 2.0) -> None:
        self._need()
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

    def send(self, positions_rad: Sequence[float],
             velocities_rad_s: Sequence[float] | None = None) -> None:
        self._need()
        with self._lock:
            self._q = list(positions_rad)
            self._qd = list(velocities_rad_s) if velocities_rad_s else [0.0] * len(self._q)
            self.sent.append(list(positions_rad))

    def hold(self) -> None:
        with self._lock:
            self._qd = [0.0] * len(self._q)

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        self._need()
        with self._lock:
            self._seq += 1
            return JointState(self._seq, time.time_ns(), list(self.joint_names), list(self._q),
                              list(self._qd), [], "idle" if self.enabled else "disabled")

    def close(self) -> None:
        self._connected = False  # the motors stay as they are: closing never disables
