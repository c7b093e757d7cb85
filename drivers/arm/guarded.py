"""An arm behind the :class:`~drivers.arm.watchdog.Watchdog` without the link.

For a controller in the same process as the arm — the trial executor stepping a
``sim.arm.SimArm`` in SIM_TIME — so that it meets the same rules as a controller on the
link (the watchdog's rules: limits, steps, rate per second, velocities; not the link-only
seq, stamp and controller checks): a bad command is rejected
(:class:`~drivers.errors.CommandRejected`, the arm holds), and no command for
``timeout_s`` *on the given clock* (sim time for a SIM_TIME arm) makes it hold and report.
There is no liveliness token in process, so ``require_controller_token`` defaults off.

The arm's own hardware status (disabled, e-stop, stopped, error, not ready: the
``HARDWARE_STATES``) wins over the watchdog's in :meth:`GuardedArm.read_state`: a robot
e-stopped mid-pour reads ``estop`` with the robot's reason, never "tracking"; the
watchdog then holds, so that a command after the recovery is measured from the measured
pose. :attr:`GuardedArm.status` is the watchdog's own.
"""

from __future__ import annotations

import copy
import itertools
import logging
import time
from collections.abc import Callable, Sequence

import msgspec

from drivers.arm.interface import ArmInterface
from drivers.arm.watchdog import Watchdog, WatchdogConfig
from drivers.errors import CommandRejected
from drivers.limits import JointLimits
from drivers.link.messages import HARDWARE_STATES, ArmStatus, JointState

__all__ = ["IN_PROCESS_WATCHDOG", "GuardedArm"]

# Holds and rejections are logged by the watchdog (drivers.arm.watchdog), once each.
logger = logging.getLogger(__name__)

#: The link's defaults, minus the liveliness token (there is none in process).
IN_PROCESS_WATCHDOG = WatchdogConfig(require_controller_token=False)

_force_setattr = msgspec.structs.force_setattr


class GuardedArm(ArmInterface):
    """``GuardedArm(arm, limits, clock=sim_arm.sim_time_s)``: ``arm`` with the watchdog."""

    def __init__(self, arm: ArmInterface, limits: JointLimits,
                 config: WatchdogConfig = IN_PROCESS_WATCHDOG,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.arm = arm
        self.joint_names = arm.joint_names
        self.watchdog = Watchdog(config, limits, arm.joint_names, clock)
        self._clock = clock
        self._seq = itertools.count(1)

    @property
    def status(self) -> ArmStatus:
        self.poll()
        return self.watchdog.status

    @property
    def reason(self) -> str:
        return self.watchdog.reason

    def poll(self, now_s: float | None = None) -> bool:
        """Check the command timeout (at ``now_s`` on the clock, default now); True when
        this call started a hold."""
        if self.watchdog.poll(now_s):
            self.arm.hold()
            return True
        return False

    def connect(self) -> None:
        self.arm.connect()

    def enable(self, timeout_s: float = 2.0) -> None:
        self.arm.enable(timeout_s)

    def disable(self) -> None:
        self.arm.disable()

    def reset(self) -> None:
        self.watchdog.hold("arm reset requested", requested=True)
        self.arm.reset()

    def send(self, positions_rad: Sequence[float],
             velocities_rad_s: Sequence[float] | None = None) -> None:
        """Validate and forward one set point (rad, rad/s, in :attr:`joint_names` order);
        :class:`CommandRejected` (and a hold) if bad.

        The checks of a command on the link (the endpoint's), without building a
        :class:`~drivers.link.messages.JointCommand` message for it: one per streamed sample."""
        now = self._clock()
        self.poll(now)
        seq = next(self._seq)
        positions = list(map(float, positions_rad))
        velocities = list(map(float, velocities_rad_s)) if velocities_rad_s else None
        # The measured pose is the jump reference only when not tracking (the first command,
        # after a hold): then wait for a fresh state. While tracking the watchdog measures
        # jumps from the last accepted command, so no state is read (a read costs a state
        # message per command, ~10% of a simulated trial).
        # While tracking, the command's time is the one the timeout was checked at (no read
        # between them); after a state read, the clock's time after it.
        measured: list[float] | None = None
        if self.watchdog.status != ArmStatus.TRACKING:
            st = self.arm.read_state(timeout_s=1.0)
            by_name = dict(zip(st.names, st.positions_rad, strict=True))
            measured = [by_name[n] for n in self.joint_names]
        try:
            self.watchdog.accept_positions(seq, positions, measured,
                                           now if measured is None else None, velocities)
        except CommandRejected:
            self.arm.hold()
            raise
        self.arm.send(positions, velocities)

    def hold(self) -> None:
        self.watchdog.hold("hold requested", requested=True)
        self.arm.hold()

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        """The arm's state with the watchdog's status and reason (unless the arm reports a
        hardware state: that one wins) and the watchdog's last accepted seq."""
        self.poll()
        st = self.arm.read_state(timeout_s)
        # ``st`` was validated when the arm built it (finite numbers, names, lengths); only
        # status, reason and command_seq change, and those come from the watchdog (an
        # ArmStatus, a str, an int): a shallow copy with them set, instead of a second
        # validated construction per state (~3 us each, one per streamed sample).
        out = copy.copy(st)
        if st.status in HARDWARE_STATES:
            if self.watchdog.status == ArmStatus.TRACKING:
                self.watchdog.hold(f"arm {st.status}" + (f": {st.reason}" if st.reason else ""))
                self.arm.hold()
        else:
            status = self.watchdog.status
            assert isinstance(status, ArmStatus)
            _force_setattr(out, "status", status.value)
            _force_setattr(out, "reason", self.watchdog.reason)
        _force_setattr(out, "command_seq", self.watchdog.last_seq)
        return out

    def close(self) -> None:
        self.arm.close()
