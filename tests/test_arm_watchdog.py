"""The watchdog's per-command checks, exactly: every position outside its range (NaN and
infinities included) is rejected with the limits' own message, every jump beyond the step
with the joint named, values on the bounds and steps of exactly ``max_step_rad`` pass; the
in-process guard measures the command timeout from each command's own time."""

from __future__ import annotations

import math

import pytest

from drivers.arm.guarded import GuardedArm
from drivers.arm.kinematic import KinematicArm
from drivers.arm.watchdog import Watchdog, WatchdogConfig
from drivers.errors import JumpTooLarge, LimitViolation
from drivers.limits import BAXTER_LEFT_JOINTS, baxter_left_arm_limits
from drivers.link.messages import ArmStatus

_LIMITS = baxter_left_arm_limits()
_LO = [float(v) for v in _LIMITS.lower_rad]
_HI = [float(v) for v in _LIMITS.upper_rad]
_MID = [(lo + hi) / 2 for lo, hi in zip(_LO, _HI, strict=True)]


def _watchdog(step_rad: float = 100.0) -> Watchdog:
    return Watchdog(WatchdogConfig(max_step_rad=step_rad, rate_window_s=math.inf,
                                   require_controller_token=False),
                    _LIMITS, BAXTER_LEFT_JOINTS, clock=lambda: 0.0)


@pytest.mark.parametrize("joint", range(7))
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "above", "below"])
def test_every_position_outside_its_range_is_rejected_with_its_message(joint: int,
                                                                        bad: str) -> None:
    q = list(_MID)
    q[joint] = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf,
                "above": math.nextafter(_HI[joint], math.inf),
                "below": math.nextafter(_LO[joint], -math.inf)}[bad]
    wd = _watchdog()
    with pytest.raises(LimitViolation) as info:
        wd.accept_positions(1, q, None)
    assert str(info.value) == _LIMITS.violation(BAXTER_LEFT_JOINTS, q)
    assert BAXTER_LEFT_JOINTS[joint] in str(info.value)
    assert wd.status == ArmStatus.HOLDING


def test_positions_on_the_bounds_pass() -> None:
    wd = _watchdog()
    assert wd.accept_positions(1, list(_LO), None) == _LO
    assert wd.accept_positions(2, list(_HI), None) == _HI
    assert wd.status == ArmStatus.TRACKING


@pytest.mark.parametrize("joint", range(7))
def test_a_step_beyond_max_step_is_rejected_and_one_of_exactly_max_step_passes(
        joint: int) -> None:
    step = 0.0625  # binary fractions: the steps below are exact
    base = [math.floor(m * 1024) / 1024 for m in _MID]
    wd = _watchdog(step)
    wd.accept_positions(1, list(base), list(base))
    ok = list(base)
    ok[joint] += step
    assert ok[joint] - base[joint] == step
    wd.accept_positions(2, ok, None)  # measured from the last accepted command
    jump = list(ok)
    jump[joint] = math.nextafter(ok[joint] + step, math.inf)
    with pytest.raises(JumpTooLarge, match=f"joint {BAXTER_LEFT_JOINTS[joint]} jumps"):
        wd.accept_positions(3, jump, None)
    assert wd.status == ArmStatus.HOLDING
    # After the hold the reference is the measured pose, not the last command.
    with pytest.raises(JumpTooLarge, match=BAXTER_LEFT_JOINTS[joint]):
        wd.accept_positions(4, ok, [*ok[:joint], ok[joint] - 2 * step, *ok[joint + 1:]])
    assert wd.last_seq == 2


def test_the_guard_times_out_from_each_command_s_own_time() -> None:
    """The guard reads its clock once per command (the timeout check and the command's
    time are that one reading): silence is counted from it, to the tick."""
    now = [0.0]
    arm = KinematicArm(BAXTER_LEFT_JOINTS, _MID)
    guarded = GuardedArm(arm, _LIMITS, WatchdogConfig(require_controller_token=False),
                         clock=lambda: now[0])
    timeout = guarded.watchdog.config.timeout_s
    with guarded:
        guarded.enable()
        guarded.send(_MID)
        now[0] = 1.0
        assert guarded.status == ArmStatus.HOLDING  # 1 s of silence
        guarded.send(_MID)  # after a hold: a state read, then the command's time
        assert guarded.status == ArmStatus.TRACKING
        for k in range(3):  # tracking: commands at 1.1, 1.2, 1.3
            now[0] = 1.1 + 0.1 * k
            guarded.send(_MID)
        now[0] = 1.3 + timeout
        assert guarded.status == ArmStatus.TRACKING  # exactly the timeout: not yet
        now[0] = math.nextafter(1.3 + timeout, math.inf)
        assert guarded.status == ArmStatus.HOLDING
        assert "no command" in guarded.reason
