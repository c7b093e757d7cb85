"""The command watchdog every arm endpoint runs (real Baxter bridge, simulated arm).

Mirrors Baxter's own safety behaviour: no command for ``timeout_s`` (0.2 s, Baxter's
default ``joint_command_timeout``) or the controller's liveliness token gone → stop
tracking, hold position, report why. A command outside the joint limits, naming unknown
joints, or further than ``max_step_rad`` from the reference (last accepted command while
tracking; measured position after a hold) is rejected with a typed error — never clipped —
and the arm holds.

The watchdog is pure logic with an injectable clock; the endpoint calls :meth:`accept` for
each command and :meth:`poll` periodically. Every hold and every rejection is one log line
with its reason (WARNING; a hold the owner asked for is INFO).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import sub

from drivers.errors import CommandRejected, JumpTooLarge
from drivers.limits import BAXTER_COMMAND_TIMEOUT_S, JointLimits, check_positions, known_joint
from drivers.link.messages import ArmStatus, JointCommand

__all__ = ["Watchdog", "WatchdogConfig"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class WatchdogConfig:
    """``timeout_s``: longest silence between commands; ``max_step_rad``: largest allowed
    change of any joint between consecutive commands (rad)."""

    timeout_s: float = BAXTER_COMMAND_TIMEOUT_S
    max_step_rad: float = 0.05
    require_controller_token: bool = True
    """Refuse commands until the controller's liveliness token has been seen."""

    def __post_init__(self) -> None:
        if not self.timeout_s > 0 or not self.max_step_rad > 0:
            raise ValueError(f"WatchdogConfig needs positive values, got {self}")


class Watchdog:
    """Decides, per command and per poll, whether the arm tracks or holds."""

    def __init__(
        self,
        config: WatchdogConfig,
        limits: JointLimits,
        joint_names: Sequence[str],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.limits = limits
        self.joint_names = tuple(joint_names)
        for name in self.joint_names:  # an unknown joint is a configuration error: now
            known_joint(limits, name)
        self._clock = clock
        self._lock = threading.Lock()
        self._status = ArmStatus.IDLE
        self._reason = ""
        self._last_command_t: float | None = None
        self._reference: list[float] | None = None
        self._controller_alive = not config.require_controller_token
        self._waiting_reason = "waiting for the controller's liveliness token"
        self.last_seq = -1
        self._arm = self.joint_names[0].split("_", 1)[0] if self.joint_names else "?"

    @property
    def status(self) -> ArmStatus:
        return self._status

    @property
    def reason(self) -> str:
        if self._status == ArmStatus.IDLE and not self._controller_alive:
            return self._waiting_reason
        return self._reason

    def _hold_locked(self, reason: str, level: int = logging.WARNING) -> None:
        if self._status != ArmStatus.HOLDING or reason != self._reason:
            logger.log(level, "arm %s holds: %s", self._arm, reason)
        self._status = ArmStatus.HOLDING
        self._reason = reason
        self._reference = None

    def hold(self, reason: str, *, requested: bool = False) -> None:
        """Hold for an outside ``reason`` (e.g. a malformed payload). ``requested``: the
        owner asked for it (logged at INFO, not as a warning)."""
        with self._lock:
            self._hold_locked(reason, logging.INFO if requested else logging.WARNING)

    def accept(self, cmd: JointCommand, measured_rad: Sequence[float] | None) -> list[float]:
        """Validate ``cmd``; the positions to send, in :attr:`joint_names` order.

        ``measured_rad``: current measured positions (the reference after a hold).
        Raises :class:`CommandRejected` (and holds) on a bad command.
        """
        if tuple(cmd.names) == self.joint_names:  # the usual case: already in arm order
            positions = list(cmd.positions_rad)
        elif sorted(cmd.names) != sorted(self.joint_names):
            with self._lock:
                reason = f"command names {cmd.names} are not the arm's {self.joint_names}"
                self._hold_locked(f"rejected command seq {cmd.seq}: {reason}")
            raise CommandRejected(reason)
        else:
            by_name = dict(zip(cmd.names, cmd.positions_rad, strict=True))
            positions = [by_name[n] for n in self.joint_names]
        return self.accept_positions(cmd.seq, positions, measured_rad)

    def accept_positions(self, seq: int, positions_rad: list[float],
                         measured_rad: Sequence[float] | None,
                         now_s: float | None = None) -> list[float]:
        """:meth:`accept` for a command already in :attr:`joint_names` order (rad): the
        limit, finiteness and step checks, without a :class:`JointCommand` (an arm in the
        controller's own process). Returns ``positions_rad``. ``now_s``: the clock's
        time of this command when the caller just read it (default: read it now)."""
        with self._lock:
            try:
                self._validate(positions_rad, measured_rad)
            except CommandRejected as exc:
                self._hold_locked(f"rejected command seq {seq}: {exc}")
                raise
            if not self._controller_alive:
                reason = f"command seq {seq} without the controller's liveliness token"
                if self._status != ArmStatus.IDLE:
                    self._hold_locked("controller liveliness token gone")
                logger.warning("arm %s rejected %s", self._arm, reason)
                raise CommandRejected(reason)
            self._reference = positions_rad
            self._last_command_t = self._clock() if now_s is None else now_s
            self._status = ArmStatus.TRACKING
            self._reason = ""
            self.last_seq = seq
            return positions_rad

    def _validate(self, positions: Sequence[float], measured: Sequence[float] | None) -> None:
        if len(positions) != len(self.joint_names):
            raise CommandRejected(f"{len(positions)} positions for the arm's "
                                  f"{len(self.joint_names)} joints {self.joint_names}")
        check_positions(self.limits, self.joint_names, positions)
        ref = self._reference if self._status == ArmStatus.TRACKING else measured
        if ref is not None:
            step = self.config.max_step_rad
            if len(ref) == len(positions) and max(map(abs, map(sub, positions, ref)),
                                                  default=0.0) <= step:
                return  # every joint within the step: the loop below would pass too
            for name, q, r in zip(self.joint_names, positions, ref, strict=True):
                if abs(q - r) > step:
                    raise JumpTooLarge(
                        f"joint {name} jumps {q - r:+.4f} rad (from {r:.4f} to {q:.4f}), more "
                        f"than the {step} rad step allowed"
                    )

    def controller_alive(self, alive: bool) -> None:
        """The controller's liveliness token appeared (True) or vanished (False)."""
        with self._lock:
            if alive != self._controller_alive:
                logger.info("arm %s: controller liveliness token %s", self._arm,
                            "appeared" if alive else "gone")
            self._controller_alive = alive
            if not alive and self._status == ArmStatus.TRACKING:
                self._hold_locked("controller liveliness token gone")

    def poll(self, now_s: float | None = None) -> bool:
        """Check the command timeout at ``now_s`` (default: the clock's time now); True
        when this call started a hold."""
        with self._lock:
            if self._status != ArmStatus.TRACKING or self._last_command_t is None:
                return False
            silence = (self._clock() if now_s is None else now_s) - self._last_command_t
            if silence > self.config.timeout_s:
                self._hold_locked(
                    f"watchdog: no command for {silence:.3f} s (> {self.config.timeout_s} s)"
                )
                return True
            return False
