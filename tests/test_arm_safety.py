"""The watchdog's safety rules, shared by every guarded path: URDF velocity limits,
velocities the step explains, motion limited per second (not per command), replayed
sequence numbers, stale and future stamps, and one bound controller identity.

The rules are driven on the watchdog itself (hand-driven clocks), through the in-process
:class:`GuardedArm`, and through the link's :class:`ArmEndpoint` as a controller sees it.
"""

from __future__ import annotations

import logging
import queue
import time
from pathlib import Path

import pytest
from test_arm_contract import HOME, WATCHDOG, Controller, kinematic_endpoint

from drivers.arm.endpoint import declare_controller
from drivers.arm.guarded import GuardedArm
from drivers.arm.kinematic import KinematicArm
from drivers.arm.watchdog import Watchdog, WatchdogConfig
from drivers.errors import (
    CommandReplayed,
    CommandStale,
    RateLimitExceeded,
    UnknownController,
    VelocityInconsistent,
    VelocityLimitExceeded,
)
from drivers.limits import BAXTER_LEFT_JOINTS, baxter_left_arm_limits
from drivers.link import keys
from drivers.link.messages import ArmStatus, JointCommand, encode
from drivers.link.session import LinkSession, free_port, wait_matching

LIMITS = baxter_left_arm_limits()
VMAX = [float(v) for v in LIMITS.velocity_rad_s]  # URDF: 1.5 shoulders/elbows, 4 wrists
NAMES = list(BAXTER_LEFT_JOINTS)


class Clocks:
    """The watchdog's monotonic clock (s) and wall clock (ns), driven by hand."""

    def __init__(self) -> None:
        self.t = 100.0
        self.wall_ns = 1_700_000_000_000_000_000

    def mono(self) -> float:
        return self.t

    def wall(self) -> int:
        return self.wall_ns


def _dog(clocks: Clocks, **cfg: object) -> Watchdog:
    config = WatchdogConfig(**{"require_controller_token": False, **cfg})  # type: ignore[arg-type]
    return Watchdog(config, LIMITS, BAXTER_LEFT_JOINTS, clock=clocks.mono,
                    wall_clock_ns=clocks.wall)


def _guarded(clocks: Clocks) -> tuple[GuardedArm, KinematicArm]:
    arm = KinematicArm(BAXTER_LEFT_JOINTS, HOME)
    guarded = GuardedArm(arm, LIMITS, clock=clocks.mono)
    guarded.connect()
    guarded.enable()
    return guarded, arm


# -- velocities ---------------------------------------------------------------------------
@pytest.mark.parametrize("joint", [0, 3, 6])
def test_a_velocity_above_the_urdf_limit_is_rejected_naming_it(joint: int) -> None:
    clocks = Clocks()
    guarded, arm = _guarded(clocks)
    v = [0.0] * 7
    v[joint] = VMAX[joint] * 1.01
    with pytest.raises(VelocityLimitExceeded, match=f"joint {NAMES[joint]} velocity "
                                                    rf"\+{v[joint]:.4f} rad/s exceeds its "
                                                    rf"limit {VMAX[joint]} rad/s"):
        guarded.send(HOME, v)
    assert arm.sent == []
    assert guarded.watchdog.status == ArmStatus.HOLDING
    v[joint] = VMAX[joint]  # on the limit: allowed (with a step that explains it)
    q = list(HOME)
    q[joint] += VMAX[joint] * 0.01
    guarded.send(q, v)
    assert arm.sent == [q]


def test_fifty_rad_s_feed_forward_is_rejected_at_the_endpoint() -> None:
    with kinematic_endpoint() as target, Controller(target) as ctrl:
        v = [0.0] * 7
        v[0] = 50.0
        ctrl.seq += 1
        ctrl.pub.put(encode(JointCommand(ctrl.seq, time.time_ns(), NAMES, list(HOME), v,
                                         controller_id=ctrl.controller_id)))
        held = ctrl.wait(lambda s: s.status == ArmStatus.HOLDING)
        assert "left_s0 velocity +50.0000 rad/s exceeds its limit 1.5 rad/s" in held.reason
        assert held.command_seq != ctrl.seq


def test_a_set_point_at_the_current_position_with_15_rad_s_is_rejected() -> None:
    clocks = Clocks()
    guarded, arm = _guarded(clocks)
    v = [0.0] * 7
    v[4] = 15.0
    with pytest.raises(VelocityLimitExceeded, match="left_w0 velocity"):
        guarded.send(HOME, v)
    # Within the limit but not explained by the step: 3.9 rad/s over the 10 ms period
    # implies 0.039 rad, the set point moves none.
    v[4] = 3.9
    with pytest.raises(VelocityInconsistent, match=r"left_w0 velocity \+3\.9000 rad/s over "
                                                   r"0\.0100 s implies \+0\.0390 rad"):
        guarded.send(HOME, v)
    # ... nor a velocity against the step, while tracking.
    guarded.send(HOME)
    clocks.t += 0.01
    q = list(HOME)
    q[4] += 0.01
    v[4] = -1.0
    with pytest.raises(VelocityInconsistent, match="left_w0"):
        guarded.send(q, v)
    assert arm.sent == [HOME]


def test_a_plan_s_samples_pass_even_late_or_early() -> None:
    """Consistent samples (the step ≈ v·period) pass, whatever the jitter of the clock
    up to a period: the velocity may imply up to twice the step."""
    clocks = Clocks()
    guarded, arm = _guarded(clocks)
    q, v = list(HOME), [1.2, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0]
    guarded.send(q, [0.0] * 7)  # a plan starts at rest
    for k, late_s in enumerate([0.0, 0.009, -0.009, 0.0, 0.01, -0.01, 0.0], start=1):
        clocks.t = 100.0 + 0.01 * k + late_s
        q = [a + b * 0.01 for a, b in zip(q, v, strict=True)]
        guarded.send(q, v)
    assert len(arm.sent) == 8
    assert guarded.watchdog.status == ArmStatus.TRACKING


# -- rate per second ----------------------------------------------------------------------
def test_a_1_ms_stream_of_0_049_rad_steps_is_rejected() -> None:
    """Each step is within max_step_rad (0.05), but 0.049 rad a millisecond is 49 rad/s."""
    clocks = Clocks()
    dog = _dog(clocks)
    q = list(HOME)
    dog.accept_positions(1, list(q), HOME)
    clocks.t += 0.001
    q[0] += 0.049
    dog.accept_positions(2, list(q), None)  # one step of the burst budget
    clocks.t += 0.001
    q[0] += 0.049
    with pytest.raises(RateLimitExceeded, match=r"joint left_s0 moves \+0\.0490 rad 0\.0010 s "
                                                r"after the last command: faster than its "
                                                r"1\.5 rad/s limit"):
        dog.accept_positions(3, list(q), None)
    assert dog.last_seq == 2  # one burst step, then the budget is spent
    assert dog.status == ArmStatus.HOLDING


def test_the_rate_is_per_second_however_the_motion_is_cut() -> None:
    """At 1 kHz the arm may move at its limit; 10 % faster is refused once the burst
    budget is spent."""
    clocks = Clocks()
    dog = _dog(clocks)
    q = list(HOME)
    dog.accept_positions(1, list(q), HOME)
    for seq in range(2, 502):  # half a second at exactly the limit
        clocks.t += 0.001
        q[0] += VMAX[0] * 0.001
        dog.accept_positions(seq, list(q), None)
    def faster() -> None:
        for seq in range(502, 2002):
            clocks.t += 0.001
            q[0] += VMAX[0] * 0.0011
            dog.accept_positions(seq, list(q), None)

    with pytest.raises(RateLimitExceeded, match="left_s0"):
        faster()
    # the burst budget (1.5 rad/s x 0.05 s = 0.075 rad) lasts 0.075 / 0.00015 = 500 steps
    assert 900 < dog.last_seq < 1100


# -- replay, stamps -----------------------------------------------------------------------
def _cmd(seq: int, stamp_ns: int, controller_id: str = "") -> JointCommand:
    return JointCommand(seq, stamp_ns, NAMES, list(HOME), controller_id=controller_id)


def test_a_replayed_sequence_number_is_rejected(caplog: pytest.LogCaptureFixture) -> None:
    clocks = Clocks()
    dog = _dog(clocks)
    dog.accept(_cmd(5, clocks.wall_ns), HOME)
    with caplog.at_level(logging.WARNING, logger="drivers.arm.watchdog"), pytest.raises(
            CommandReplayed, match="seq 5 is not above the last accepted seq 5"):
        dog.accept(_cmd(5, clocks.wall_ns), None)
    assert [r.getMessage() for r in caplog.records] == [
        "arm left holds: rejected command seq 5: seq 5 is not above the last accepted seq 5 "
        "(replayed or reordered)"]
    with pytest.raises(CommandReplayed, match="seq 4"):
        dog.accept(_cmd(4, clocks.wall_ns), HOME)
    dog.accept(_cmd(6, clocks.wall_ns), HOME)
    assert dog.last_seq == 6


@pytest.mark.parametrize(("offset_s", "said"), [(0.5, "0.500 s old"),
                                                 (-0.3, "0.300 s in the future")])
def test_a_stale_or_future_stamp_is_rejected(offset_s: float, said: str) -> None:
    clocks = Clocks()
    dog = _dog(clocks)
    stamp = clocks.wall_ns - int(offset_s * 1e9)
    with pytest.raises(CommandStale, match=f"stamp_ns {stamp} is {said}"):
        dog.accept(_cmd(1, stamp), HOME)
    assert dog.status == ArmStatus.HOLDING
    dog.accept(_cmd(2, clocks.wall_ns - int(0.19e9)), HOME)  # within 0.2 s: fine
    assert dog.status == ArmStatus.TRACKING


def test_a_replayed_command_on_the_link_is_rejected() -> None:
    with kinematic_endpoint() as target, Controller(target) as ctrl:
        q = list(HOME)
        q[0] += 0.01
        seq = ctrl.send(q)
        ctrl.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
        ctrl.pub.put(encode(JointCommand(seq, time.time_ns(), NAMES, list(HOME),
                                         controller_id=ctrl.controller_id)))
        held = ctrl.wait(lambda s: s.status == ArmStatus.HOLDING)
        assert f"seq {seq} is not above the last accepted seq {seq}" in held.reason
        assert held.command_seq == seq


# -- one controller -----------------------------------------------------------------------
def test_the_watchdog_binds_one_controller_and_holds_when_it_goes() -> None:
    clocks = Clocks()
    dog = _dog(clocks, require_controller_token=True)
    with pytest.raises(UnknownController, match="bound to no controller"):
        dog.accept(_cmd(1, clocks.wall_ns, "a"), HOME)
    assert dog.status == ArmStatus.IDLE
    dog.controller_token("a", True)
    dog.controller_token("b", True)  # a second one: ignored
    assert dog.controller == "a"
    dog.accept(_cmd(1, clocks.wall_ns, "a"), HOME)
    with pytest.raises(UnknownController, match="controller 'b', but the arm is bound to a"):
        dog.accept(_cmd(2, clocks.wall_ns, "b"), None)
    assert dog.status == ArmStatus.TRACKING  # another peer's command leaves the arm be
    dog.controller_token("a", False)
    assert dog.status == ArmStatus.HOLDING
    assert dog.reason == "controller a liveliness token gone"
    with pytest.raises(UnknownController):
        dog.accept(_cmd(3, clocks.wall_ns, "b"), HOME)  # b's token was seen before: no bind
    dog.controller_token("c", True)  # a new controller
    dog.accept(_cmd(1, clocks.wall_ns, "c"), HOME)  # its own seq from 1
    assert dog.status == ArmStatus.TRACKING


def test_a_second_controller_token_does_not_keep_the_arm_tracking() -> None:
    """Today's bug: while a second ``alive/controller`` token exists Zenoh never reports the
    first one gone, and the arm kept taking commands from anyone."""
    with kinematic_endpoint() as target:
        real = Controller(target).__enter__()
        try:
            q = list(HOME)
            q[2] += 0.01
            seq = real.send(q)
            real.wait(lambda s: s.command_seq == seq and s.status == ArmStatus.TRACKING)
            with Controller(target) as rogue:  # same node name, its own token too
                seq = real.send(q)  # the real one still commands
                rogue.wait(lambda s: s.command_seq == seq)
                real.__exit__()
                held = rogue.wait(lambda s: s.status == ArmStatus.HOLDING, timeout_s=2.0)
                assert held.reason == (f"controller {real.controller_id} liveliness token "
                                       "gone")
                rseq = rogue.send(q)
                after = rogue.wait(lambda s: True)
                after = rogue.wait(lambda s: True)  # a full state period after the command
                assert after.status == ArmStatus.HOLDING
                assert after.command_seq not in (rseq, -1)
        finally:
            real.__exit__()


def test_the_watchdog_needs_positive_settings() -> None:
    for field in ("rate_window_s", "period_s", "velocity_step_tol_rad", "stamp_tolerance_s"):
        with pytest.raises(ValueError, match="positive"):
            WatchdogConfig(**{field: 0.0})  # type: ignore[arg-type]
    assert WATCHDOG.rate_window_s > 0


@pytest.mark.parametrize("bad", ["a/b", "x" * 65, "*", "id$"])
def test_a_controller_id_is_a_short_plain_name(bad: str) -> None:
    from drivers.link import MessageError

    with pytest.raises(MessageError, match="controller_id"):
        JointCommand(1, 2, ["a"], [0.5], controller_id=bad)
    assert JointCommand(1, 2, ["a"], [0.5], controller_id="0123abcdef").controller_id


def test_only_a_controller_user_can_declare_the_token_an_arm_binds_to(tmp_path: Path) -> None:
    """With the lab profile a node user (authenticated, not a controller) may declare its
    own token but not a controller session's: the arm never sees it, so never binds to it."""
    from test_link_session import _lab

    dictionary = tmp_path / "zenoh-users.txt"
    dictionary.write_text("controller:ctrl-pw\narm:arm-pw\nobserver:obs-pw\n")
    port, cell = free_port(), "acl"
    tokens: queue.Queue[tuple[str, bool]] = queue.Queue()
    weights: queue.Queue[bytes] = queue.Queue()
    with LinkSession(_lab(port, "arm", "arm-pw", dictionary), cell=cell, node="arm") as arm:
        arm.watch_liveliness(keys.controller_alive_all(cell, "controller"),
                             lambda k, a: tokens.put((k, a)))
        arm.subscribe(keys.scale_weight(cell), lambda s: weights.put(s.payload.to_bytes()))
        obs = LinkSession(_lab(free_port(), "observer", "obs-pw", dictionary, port), cell=cell,
                          node="observer").open()
        ctrl = LinkSession(_lab(free_port(), "controller", "ctrl-pw", dictionary, port),
                           cell=cell, node="controller").open()
        try:
            rogue = declare_controller(obs)
            # a sentinel after the token, on a key the observer may publish, on the same link
            obs_pub = obs.publisher(keys.scale_weight(cell))
            assert wait_matching(obs_pub, 5.0)
            obs_pub.put(b"sentinel")
            assert weights.get(timeout=5.0) == b"sentinel"
            real = declare_controller(ctrl)
            assert tokens.get(timeout=5.0) == (keys.controller_alive(cell, "controller", real),
                                               True)
            assert tokens.empty(), f"the arm saw {tokens.get_nowait()} (rogue {rogue})"
        finally:
            ctrl.close()
            obs.close()
