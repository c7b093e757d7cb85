"""The command watchdog every arm endpoint runs (real Baxter bridge, simulated arm).

Mirrors Baxter's own safety behaviour: no command for ``timeout_s`` (0.2 s, Baxter's
default ``joint_command_timeout``) or the controller's liveliness token gone → stop
tracking, hold position, report why. Every guarded path (the link's
:class:`~drivers.arm.endpoint.ArmEndpoint`, the in-process
:class:`~drivers.arm.guarded.GuardedArm`) runs these same rules; a bad command is rejected
with a typed error (a :class:`~drivers.errors.CommandRejected`) naming the offending value
— never clipped — and the arm holds:

- positions outside the joint limits, NaN, unknown joints (:class:`LimitViolation`);
- a joint further than ``max_step_rad`` from the reference (last accepted command while
  tracking; measured position after a hold) (:class:`JumpTooLarge`);
- motion per second, not per command: each joint has a displacement budget that fills at
  its URDF velocity limit (``JointLimits.velocity_rad_s``) up to ``rate_window_s`` of it
  and that every step spends, so a stream of small steps sent fast is refused as surely
  as one big step (:class:`RateLimitExceeded`), while a late sample followed by an early
  one is not;
- feed-forward velocities above the URDF limits (:class:`VelocityLimitExceeded`) or that
  the step does not explain: over the interval ``dt`` since the last accepted command
  (``period_s`` for the first command after a hold), the distance ``v·dt`` the velocity
  implies may be at most twice the step plus ``velocity_step_tol_rad`` and never more
  than ``velocity_step_tol_rad`` against it (:class:`VelocityInconsistent`) — a set point
  at the current position with 15 rad/s is refused, a sample a period late is not;
- on the link only (a :class:`JointCommand`): a sequence number not above the last
  accepted one (:class:`CommandReplayed`), a stamp more than ``stamp_tolerance_s`` old or
  ahead of this host's wall clock (:class:`CommandStale`), a command not naming the bound
  controller (:class:`UnknownController`).

The controller's identity. Liveliness tokens on one key are merged by Zenoh: while a
second token ``pour/<cell>/alive/controller`` exists, the first one's disappearance is
never seen. So each controller declares a token of its own,
``pour/<cell>/alive/<controller>/<id>`` (:func:`drivers.link.keys.controller_alive`, ``id``
its Zenoh session's id) and names that id in every command
(``JointCommand.controller_id``). The watchdog binds to the first such token it sees
(:meth:`Watchdog.controller_token`), accepts commands naming only that id, and holds when
that token goes, whatever other tokens exist; it then binds to the next token that
appears. A second token is logged and ignored. With the lab profile's access control only
the controller's user may declare ``pour/<cell>/alive/controller/**`` and publish
commands, so the binding is to an authenticated peer.

The watchdog is pure logic with injectable clocks (a monotonic one for timing, the wall
clock for stamps); the endpoint calls :meth:`accept` for each command and :meth:`poll`
periodically. Every hold and every rejection is one log line with its reason (WARNING;
a hold the owner asked for is INFO). The per-command checks are plain scalar loops over
the joints with no allocation (they run once per streamed sample of every trial).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from drivers.errors import (
    CommandRejected,
    CommandReplayed,
    CommandStale,
    JumpTooLarge,
    RateLimitExceeded,
    UnknownController,
    VelocityInconsistent,
    VelocityLimitExceeded,
)
from drivers.limits import BAXTER_COMMAND_TIMEOUT_S, JointLimits, check_positions, known_joint
from drivers.link.messages import ArmStatus, JointCommand

__all__ = ["Watchdog", "WatchdogConfig"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class WatchdogConfig:
    """``timeout_s``: longest silence between commands; ``max_step_rad``: largest allowed
    change of any joint between consecutive commands (rad). The other rules: see the
    module doc."""

    timeout_s: float = BAXTER_COMMAND_TIMEOUT_S
    max_step_rad: float = 0.05
    require_controller_token: bool = True
    """Refuse commands until the controller's liveliness token has been seen, and then
    any command not naming it."""
    rate_window_s: float = 0.05
    """Each joint may move at most its velocity limit times this in a burst (s): the
    budget of the per-second rate limit (absorbs a late sample followed by an early one)."""
    period_s: float = 0.01
    """The interval assumed for the first command after a hold (s; the controller's
    100 Hz): what its feed-forward velocity must be consistent with."""
    velocity_step_tol_rad: float = 0.01
    """Slack of the velocity/step consistency check (rad)."""
    stamp_tolerance_s: float = 0.2
    """A command stamped more than this before or after this host's wall clock is
    refused (s; the hosts' clocks must agree to well within it)."""

    def __post_init__(self) -> None:
        values = (self.timeout_s, self.max_step_rad, self.rate_window_s, self.period_s,
                  self.velocity_step_tol_rad, self.stamp_tolerance_s)
        if not all(v > 0 for v in values):  # NaN too
            raise ValueError(f"WatchdogConfig needs positive values, got {self}")


class Watchdog:
    """Decides, per command and per poll, whether the arm tracks or holds."""

    def __init__(
        self,
        config: WatchdogConfig,
        limits: JointLimits,
        joint_names: Sequence[str],
        clock: Callable[[], float] = time.monotonic,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.config = config
        self.limits = limits
        self.joint_names = tuple(joint_names)
        idx = [known_joint(limits, name) for name in self.joint_names]  # unknown: now
        self._vmax = [float(limits.velocity_rad_s[i]) for i in idx]
        self._cap = [v * config.rate_window_s for v in self._vmax]
        self._budget = list(self._cap)  # rad each joint may still move now (rate limit)
        self._scratch = list(self._cap)
        self._step, self._tol = config.max_step_rad, config.velocity_step_tol_rad
        self._period_s = config.period_s
        self._clock = clock
        self._wall_ns = wall_clock_ns
        self._lock = threading.Lock()
        self._status = ArmStatus.IDLE
        self._reason = ""
        self._last_command_t: float | None = None
        self._reference: list[float] | None = None
        self._controller_alive = not config.require_controller_token
        self._controller: str | None = None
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

    @property
    def controller(self) -> str | None:
        """The id of the controller this arm is bound to (None: none)."""
        return self._controller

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

    def _reject_locked(self, seq: int, exc: CommandRejected) -> CommandRejected:
        self._hold_locked(f"rejected command seq {seq}: {exc}")
        return exc

    def accept(self, cmd: JointCommand, measured_rad: Sequence[float] | None) -> list[float]:
        """Validate ``cmd`` (a command from the link: its controller, seq and stamp too);
        the positions to send, in :attr:`joint_names` order.

        ``measured_rad``: current measured positions (the reference after a hold).
        Raises :class:`CommandRejected` (and holds; not for an :class:`UnknownController`:
        another peer's command leaves the arm as it is) on a bad command.
        """
        return self.accept_command(cmd, measured_rad)[0]

    def accept_command(self, cmd: JointCommand, measured_rad: Sequence[float] | None,
                       ) -> tuple[list[float], list[float] | None]:
        """:meth:`accept`, returning the positions and the velocities (None: none), both
        in :attr:`joint_names` order."""
        with self._lock:
            exc = self._check_origin(cmd)
            if isinstance(exc, UnknownController):  # not ours: ignored, the arm carries on
                logger.warning("arm %s rejected command seq %d: %s", self._arm, cmd.seq, exc)
                raise exc
            if exc is not None:
                raise self._reject_locked(cmd.seq, exc)
        if tuple(cmd.names) == self.joint_names:  # the usual case: already in arm order
            positions = list(cmd.positions_rad)
            velocities = list(cmd.velocities_rad_s) if cmd.velocities_rad_s else None
        elif sorted(cmd.names) != sorted(self.joint_names):
            with self._lock:
                raise self._reject_locked(cmd.seq, CommandRejected(
                    f"command names {cmd.names} are not the arm's {self.joint_names}"))
        else:
            order = [cmd.names.index(n) for n in self.joint_names]
            positions = [cmd.positions_rad[i] for i in order]
            velocities = ([cmd.velocities_rad_s[i] for i in order] if cmd.velocities_rad_s
                          else None)
        return self.accept_positions(cmd.seq, positions, measured_rad,
                                     velocities_rad_s=velocities), velocities

    def _check_origin(self, cmd: JointCommand) -> CommandRejected | None:
        """The link-only checks: the bound controller, the seq, the stamp."""
        if self.config.require_controller_token and (
                self._controller is None or cmd.controller_id != self._controller):
            bound = self._controller or "no controller (no liveliness token seen)"
            return UnknownController(f"command from controller {cmd.controller_id!r}, but the "
                                     f"arm is bound to {bound}")
        if cmd.seq <= self.last_seq:
            return CommandReplayed(f"seq {cmd.seq} is not above the last accepted seq "
                                   f"{self.last_seq} (replayed or reordered)")
        age_s = (self._wall_ns() - cmd.stamp_ns) / 1e9
        tol = self.config.stamp_tolerance_s
        if not -tol <= age_s <= tol:
            when = f"{age_s:.3f} s old" if age_s > 0 else f"{-age_s:.3f} s in the future"
            return CommandStale(f"stamp_ns {cmd.stamp_ns} is {when} (more than "
                                f"stamp_tolerance_s = {tol} s off this host's clock)")
        return None

    def accept_positions(self, seq: int, positions_rad: list[float],
                         measured_rad: Sequence[float] | None,
                         now_s: float | None = None,
                         velocities_rad_s: list[float] | None = None) -> list[float]:
        """:meth:`accept` for a command already in :attr:`joint_names` order (rad, and
        rad/s for ``velocities_rad_s``, None: none): the limit, step, rate and velocity
        checks, without a :class:`JointCommand` (an arm in the controller's own process).
        Returns ``positions_rad``. ``now_s``: the clock's time of this command when the
        caller just read it (default: read it now)."""
        with self._lock:
            now = self._clock() if now_s is None else now_s
            try:
                self._validate(positions_rad, velocities_rad_s, measured_rad, now)
            except CommandRejected as exc:
                raise self._reject_locked(seq, exc) from None
            if not self._controller_alive:
                reason = f"command seq {seq} without the controller's liveliness token"
                if self._status != ArmStatus.IDLE:
                    self._hold_locked("controller liveliness token gone")
                logger.warning("arm %s rejected %s", self._arm, reason)
                raise UnknownController(reason)
            self._budget, self._scratch = self._scratch, self._budget
            self._reference = positions_rad
            self._last_command_t = now
            self._status = ArmStatus.TRACKING
            self._reason = ""
            self.last_seq = seq
            return positions_rad

    def _validate(self, positions: Sequence[float], velocities: Sequence[float] | None,
                  measured: Sequence[float] | None, now: float) -> None:
        """Raise the first rule ``positions`` (and ``velocities``) break; the joints'
        rate budgets after this command go to ``self._scratch``. One pass over the joints
        that only detects a breach; :meth:`_breach` then says which rule and why."""
        n = len(self.joint_names)
        if len(positions) != n:
            raise CommandRejected(f"{len(positions)} positions for the arm's "
                                  f"{n} joints {self.joint_names}")
        check_positions(self.limits, self.joint_names, positions)
        vmax, cap, new = self._vmax, self._cap, self._scratch
        if velocities is not None and (len(velocities) != n
                                       or not math.isfinite(sum(velocities))):
            raise CommandRejected(f"velocities_rad_s {list(velocities)} must be {n} "
                                      "finite numbers")
        tracking = self._status == ArmStatus.TRACKING and self._last_command_t is not None
        ref = self._reference if tracking else measured
        if ref is None or len(ref) != n:
            new[:] = cap  # no reference: nothing moved yet
            if velocities is not None:
                for i, (v, vm) in enumerate(zip(velocities, vmax, strict=True)):
                    if abs(v) > vm:
                        self._breach(i, 0.0, 0.0, 0.0, v, positions)
            return
        if tracking:
            dt = now - self._last_command_t  # type: ignore[operator]
            dt = dt if dt > 0.0 else 0.0
            budget = self._budget
        else:  # the budget is full (b + vm * dt is clipped to the cap below)
            dt, budget = self._period_s, cap
        step, tol = self._step, self._tol
        i = 0
        if velocities is None:
            for q, r, vm, c, b in zip(positions, ref, vmax, cap, budget, strict=True):
                d = q - r
                ad = abs(d)
                b += vm * dt
                if b > c:
                    b = c
                if ad > step or ad > b:
                    self._breach(i, d, b, dt, None, ref)
                new[i] = b - ad
                i += 1
            return
        for q, r, v, vm, c, b in zip(positions, ref, velocities, vmax, cap, budget,
                                     strict=True):
            d = q - r
            ad = abs(d)
            b += vm * dt
            if b > c:
                b = c
            if ad > step or ad > b or abs(v * dt - d) > ad + tol or abs(v) > vm:
                self._breach(i, d, b, dt, v, ref)
            new[i] = b - ad
            i += 1

    def _breach(self, i: int, d: float, b: float, dt: float, v: float | None,
                ref: Sequence[float]) -> None:
        """Raise the rule joint ``i`` breaks, in the module doc's order: velocity ``v``
        (rad/s), step ``d`` (rad) from ``ref[i]``, budget ``b`` (rad), ``dt`` (s) since
        the last command."""
        name, vm, step = self.joint_names[i], self._vmax[i], self._step
        if v is not None and abs(v) > vm:
            raise VelocityLimitExceeded(f"joint {name} velocity {v:+.4f} rad/s exceeds its "
                                        f"limit {vm} rad/s")
        if abs(d) > step:
            r = ref[i]
            raise JumpTooLarge(f"joint {name} jumps {d:+.4f} rad (from {r:.4f} to "
                               f"{r + d:.4f}), more than the {step} rad step allowed")
        if abs(d) > b:
            raise RateLimitExceeded(
                f"joint {name} moves {d:+.4f} rad {dt:.4f} s after the last command: "
                f"faster than its {vm} rad/s limit allows (it may move {b:.4f} rad now; at "
                f"most {self._cap[i]:.4f} rad in a burst)")
        assert v is not None
        raise VelocityInconsistent(
            f"joint {name} velocity {v:+.4f} rad/s over {dt:.4f} s implies {v * dt:+.4f} "
            f"rad, but the set point steps {d:+.4f} rad (allowed: within "
            f"{abs(d) + self._tol:.4f} rad of the step)")

    def controller_token(self, controller_id: str, alive: bool) -> None:
        """Controller ``controller_id``'s liveliness token appeared (True) or vanished
        (False): bind to the first, hold when the bound one goes (see the module doc)."""
        with self._lock:
            if alive:
                if self._controller is None:
                    logger.info("arm %s: bound to controller %s", self._arm, controller_id)
                    self._controller = controller_id
                    self._controller_alive = True
                    self.last_seq = -1  # a new controller's stream starts afresh
                elif controller_id != self._controller:
                    logger.warning("arm %s: ignoring controller token %s: bound to %s",
                                   self._arm, controller_id, self._controller)
                return
            if controller_id != self._controller:
                logger.info("arm %s: unbound controller token %s gone", self._arm,
                            controller_id)
                return
            logger.info("arm %s: controller %s liveliness token gone", self._arm,
                        controller_id)
            self._controller = None
            self._controller_alive = not self.config.require_controller_token
            if self._status == ArmStatus.TRACKING:
                self._hold_locked(f"controller {controller_id} liveliness token gone")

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
