"""The one streaming loop (drivers.arm.stream): pacing, tracking error, aborts with the
reason, the progress of an aborted stream."""

from __future__ import annotations

import gc

import msgspec
import pytest

from drivers.arm.kinematic import KinematicArm
from drivers.arm.stream import (
    StreamAborted,
    StreamProgress,
    gc_paused,
    stream_joint_trajectory,
)
from drivers.link.messages import ArmStatus, JointState

JOINTS = ("a", "b")


class ManualClock:
    def __init__(self) -> None:
        self.t = 10.0
        self.sleeps: list[float] = []

    def now_s(self) -> float:
        return self.t

    def sleep_until(self, t_s: float) -> None:
        self.sleeps.append(t_s)
        self.t = max(self.t, t_s)


def _arm() -> KinematicArm:
    arm = KinematicArm(JOINTS, [0.0, 0.0])
    arm.connect()
    arm.enable()
    return arm


def test_every_sample_is_sent_on_time_and_the_stream_ends_one_period_later() -> None:
    arm, clock = _arm(), ManualClock()
    seen: list[int] = []
    t = [0.0, 0.01, 0.02]
    q = [[0.0, 0.0], [0.01, -0.02], [0.02, -0.04]]
    progress = stream_joint_trajectory(
        arm, clock, t, q, [[1.0, -2.0]] * 3, t_start_s=10.0, period_s=0.01,
        after_send=lambda k, st: seen.append(k))
    assert arm.sent == q
    assert clock.sleeps == pytest.approx([10.0, 10.01, 10.02, 10.03])
    assert seen == [0, 1, 2]
    assert progress.samples_sent == 3
    # The kinematic arm lags one sample: the error is the last step, per joint.
    assert progress.tracking_error_rad == pytest.approx([0.01, 0.02])
    assert progress.max_tracking_error_rad == pytest.approx(0.02)


def test_a_tracking_error_beyond_the_limit_aborts_naming_it_and_keeps_the_progress() -> None:
    arm, clock = _arm(), ManualClock()
    progress = StreamProgress()
    q = [[0.0, 0.0], [0.0, 0.3], [0.0, 0.6], [0.0, 0.9]]
    with pytest.raises(StreamAborted, match=r"tracking error 0\.3000 rad at t = 0\.01 s"):
        stream_joint_trajectory(arm, clock, [0.0, 0.01, 0.02, 0.03], q, [[0.0, 0.0]] * 4,
                                t_start_s=10.0, period_s=0.01, tracking_error_max_rad=0.2,
                                progress=progress)
    assert progress.samples_sent == 1
    assert arm.sent == q[:1]
    assert progress.max_tracking_error_rad == pytest.approx(0.3)


def test_a_check_before_sending_stops_the_stream_with_its_own_exception() -> None:
    arm, clock = _arm(), ManualClock()

    def scale_gone(k: int, now: float) -> None:
        if k == 1:
            raise RuntimeError(f"scale stale at {now}")

    with pytest.raises(RuntimeError, match=r"scale stale at 10\.01"):
        stream_joint_trajectory(arm, clock, [0.0, 0.01], [[0.0, 0.0]] * 2, [[0.0, 0.0]] * 2,
                                t_start_s=10.0, period_s=0.01, before_send=scale_gone)
    assert len(arm.sent) == 1


class FrozenArm(KinematicArm):
    """Its state never changes after the first read (a lost endpoint)."""

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        if not hasattr(self, "_frozen"):
            self._frozen = super().read_state(timeout_s)
        return self._frozen


def test_a_state_that_stops_changing_is_a_lost_endpoint() -> None:
    arm = FrozenArm(JOINTS, [0.0, 0.0])
    arm.connect()
    arm.enable()
    n = 40
    with pytest.raises(StreamAborted, match="arm endpoint lost: no new joint state for"):
        stream_joint_trajectory(arm, ManualClock(), [k * 0.01 for k in range(n)],
                                [[0.0, 0.0]] * n, [[0.0, 0.0]] * n, t_start_s=10.0,
                                period_s=0.01, arm_state_timeout_s=0.25)
    assert 20 <= len(arm.sent) <= 27


class EstopArm(KinematicArm):
    """Its robot reports an e-stop from the third state read on."""

    reads = 0

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        st = super().read_state(timeout_s)
        self.reads += 1
        if self.reads < 3:
            return st
        return msgspec.structs.replace(st, status=ArmStatus.ESTOP.value,
                                       reason="e-stop button pressed")


def test_a_hardware_state_mid_stream_aborts_naming_it() -> None:
    arm = EstopArm(JOINTS, [0.0, 0.0])
    arm.connect()
    arm.enable()
    with pytest.raises(StreamAborted, match="arm estop during the pour: e-stop button pressed"):
        stream_joint_trajectory(arm, ManualClock(), [0.0, 0.01, 0.02, 0.03], [[0.0, 0.0]] * 4,
                                [[0.0, 0.0]] * 4, t_start_s=10.0, period_s=0.01)
    assert len(arm.sent) == 2


def test_the_cyclic_collector_is_paused_while_a_stream_runs_and_resumes_after() -> None:
    assert gc.isenabled()
    arm, clock = _arm(), ManualClock()
    during: list[bool] = []
    stream_joint_trajectory(arm, clock, [0.0, 0.01], [[0.0, 0.0], [0.01, 0.0]],
                            [[0.0, 0.0]] * 2, t_start_s=10.0, period_s=0.01,
                            after_send=lambda k, st: during.append(gc.isenabled()))
    assert during == [False, False]
    assert gc.isenabled()
    # An aborted stream resumes it too.
    with pytest.raises(StreamAborted):
        stream_joint_trajectory(arm, clock, [0.0, 0.01], [[0.0, 0.0], [0.0, 0.9]],
                                [[0.0, 0.0]] * 2, t_start_s=20.0, period_s=0.01,
                                tracking_error_max_rad=0.2)
    assert gc.isenabled()


def test_overlapping_pauses_resume_the_collector_when_the_last_ends_and_only_if_it_ran() -> None:
    with gc_paused():
        with gc_paused():  # another stream, e.g. a second cell in this process
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with gc_paused():
            pass
        assert not gc.isenabled()  # it was off before: it stays off
    finally:
        gc.enable()
