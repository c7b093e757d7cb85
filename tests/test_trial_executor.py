"""The trial executor against ideal parts (fake clock, scripted scale, kinematic arm) and
against the simulated cell with injected faults."""

from __future__ import annotations

import math
import threading
import uuid
from collections.abc import Sequence

import pytest
from scale_frames import scale_stopped_at_step

from baxter_pour.cell import SimCell
from baxter_pour.trial import RETARED, ExecutorConfig, TrialExecutor, TrialStatus
from drivers.arm.kinematic import KinematicArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.errors import ArmError, JumpTooLarge, LimitViolation, TareRefused
from drivers.link.messages import ArmStatus, JointState, ScaleState, WeightReading
from sim.config import ArmConfig, SimConfig
from trajectories.cell import CellGeometry
from trajectories.plan import plan_pour
from trajectories.tilt import TiltParams

CELL = CellGeometry()
#: A sim whose arm's gravity model knows the fill (by default it knows only the empty
#: bottle, and the arm sags under the liquid by up to ~9 mrad at the wrist).
KNOWS_FILL = SimConfig(arm=ArmConfig(nominal_payload_g=CELL.bottle.fill_mass_kg * 1000))
JOINTS = ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2")
SHORT = (0.3, 0.5, 0.3, 0.3, 0.5)  # a short pour (about 5 s of plan)


class ManualClock:
    simulated = True

    def __init__(self) -> None:
        self.t = 0.0

    def now_s(self) -> float:
        return self.t

    def sleep_until(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


class ScriptedScale:
    """Readings with a fresh seq on every call (unless frozen), a chosen state."""

    def __init__(self, grams: float = 123.4, state: ScaleState = ScaleState.OK) -> None:
        self.grams = grams
        self.state = state
        self.seq = 0
        self.frozen = False
        self.tares = 0
        self.refuse_tare = False
        self.tare_seq = 3  # the tare identity (changes seen by the driver)

    def latest(self) -> WeightReading:
        if not self.frozen:
            self.seq += 1
        return WeightReading(seq=self.seq, stamp_ns=0, grams=self.grams, state=self.state.value,
                             stable=self.state == ScaleState.OK, tared=self.tares > 0,
                             tare_seq=self.tare_seq)

    def tare(self, clock: object, timeout_s: float) -> WeightReading:
        if self.refuse_tare:
            raise TareRefused("SET_TARE refused: scale is unstable")
        self.tares += 1
        return self.latest()


class TrackingArm(KinematicArm):
    """A kinematic arm that reports the last command; optionally fails or lags."""

    def __init__(self, initial: Sequence[float]) -> None:
        super().__init__(JOINTS, initial)
        self.fail_after: int | None = None
        self.freeze = False
        self.reads = 0
        self.holds = 0

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        self.reads += 1
        if self.fail_after is not None and self.reads > self.fail_after:
            raise ArmError("no JointState within 0.0 s")
        if self.freeze and self.sent:
            with self._lock:
                self._q = list(self.sent[0])
        return super().read_state(timeout_s)

    def hold(self) -> None:
        self.holds += 1
        super().hold()


def _executor(arm: TrackingArm, scale: ScriptedScale, **cfg: float) -> TrialExecutor:
    arm.connect()
    arm.enable()
    return TrialExecutor(arm, scale, ManualClock(), CELL, config=ExecutorConfig(**cfg),
                         simulated=True)


def test_a_clean_trial_measures_the_settled_reading() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale(grams=151.7)
    out = _executor(arm, scale).run(SHORT)
    assert out.status is TrialStatus.OK, out.reason
    assert out.measured_g == pytest.approx(151.7)
    assert scale.tares == 1
    plan = plan_pour(TiltParams(*SHORT), CELL)
    assert out.samples_streamed == len(plan.t) == len(arm.sent)
    assert out.plan_digest == plan.digest()
    assert out.tracking_error_rad < 0.05
    assert out.to_result("t1").measured_g == pytest.approx(151.7)


@pytest.mark.parametrize("bad", [(math.nan, 0.5, 0.3, 0.3, 0.5), (0.3, 5.0, 0.3, 0.3, 0.5),
                                 (0.3, 0.5, 0.3), (-1.0, 0.5, 0.3, 0.3, 0.5)])
def test_invalid_parameters_are_rejected_before_any_motion(bad: tuple[float, ...]) -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    out = _executor(arm, scale).run(bad)
    assert out.status is TrialStatus.FAILED
    assert "invalid tilt parameters" in out.reason
    assert out.measured_g is None
    assert arm.sent == []
    assert scale.tares == 0


def test_an_arm_away_from_home_is_refused_naming_the_joint() -> None:
    q = list(CELL.home_q_rad)
    q[3] += 0.3
    arm, scale = TrackingArm(q), ScriptedScale()
    out = _executor(arm, scale).run(SHORT)
    assert out.status is TrialStatus.FAILED
    assert "not at home" in out.reason
    assert "left_e1" in out.reason
    assert arm.sent == []


@pytest.mark.parametrize("state", [ScaleState.STALE, ScaleState.INVALID, ScaleState.BUS_ERROR])
def test_a_faulted_scale_is_refused_before_motion(state: ScaleState) -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale(state=state)
    out = _executor(arm, scale).run(SHORT)
    assert out.status is TrialStatus.FAILED
    assert state.value in out.reason
    assert arm.sent == []


def test_a_refused_tare_fails_the_trial_before_motion() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    scale.refuse_tare = True
    out = _executor(arm, scale).run(SHORT)
    assert out.status is TrialStatus.FAILED
    assert "tare refused" in out.reason
    assert arm.sent == []


def test_a_scale_going_stale_mid_pour_aborts_and_holds() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    ex = _executor(arm, scale, scale_timeout_s=0.2)
    ex.on_step = lambda k, _st: setattr(scale, "frozen", k >= 100)
    out = ex.run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert "scale stale" in out.reason
    assert arm.holds == 2  # before and after the retreat home
    assert "retreat to home" in out.reason
    assert arm.sent[-1] == pytest.approx(CELL.home_q_rad, abs=1e-9)
    assert out.measured_g is None
    # The pour stopped within the timeout (0.2 s = 20 samples).
    assert 100 < out.samples_streamed < 130


def test_a_tare_identity_change_mid_pour_aborts_never_a_measurement() -> None:
    """Another tare (another node, a button on the device) under the pour: the readings
    are net of a tare that is not the trial's; aborted, the arm held, nothing measured."""
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale(grams=0.0)
    ex = _executor(arm, scale)
    ex.on_step = lambda k, _st: setattr(scale, "tare_seq", 4) if k == 100 else None
    out = ex.run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert out.reason.startswith(RETARED), out.reason
    assert "tare identity 3 at the trial's tare, 4" in out.reason
    assert out.measured_g is None
    assert out.to_result("t1").measured_g is None
    assert arm.holds == 2  # before and after the retreat home
    assert out.samples_streamed == 101  # the very next reading


def test_a_tare_identity_change_while_settling_aborts() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    ex = _executor(arm, scale)
    plan_len = len(plan_pour(TiltParams(*SHORT), CELL).t)
    # The last set point is sent: the change comes while the executor waits to settle.
    ex.on_step = lambda k, _st: setattr(scale, "tare_seq", 9) if k == plan_len - 1 else None
    out = ex.run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert out.reason.startswith(RETARED), out.reason
    assert out.measured_g is None


def test_a_lost_arm_endpoint_aborts_and_holds() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    arm.fail_after = 80
    out = _executor(arm, scale).run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert "arm endpoint lost" in out.reason
    assert "arm held in place, no retreat (arm lost" in out.reason
    assert arm.holds == 1  # hold only: nothing is sent to a lost arm
    assert len(arm.sent) < 80


def test_a_tracking_error_beyond_the_threshold_aborts() -> None:
    arm, scale = TrackingArm(CELL.home_q_rad), ScriptedScale()
    arm.freeze = True  # the arm stays at its first set point
    out = _executor(arm, scale, tracking_error_max_rad=0.05).run(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert "tracking error" in out.reason
    assert out.tracking_error_rad > 0.05
    assert arm.holds == 2  # before and after the retreat home


# --------------------------------------------------------------------- the simulated cell


def test_the_sim_cell_measures_what_the_sim_poured() -> None:
    with SimCell("exec-ok") as cell:
        out = cell.run_trial(SHORT)
        truth = cell.sim.state()
    assert out.status is TrialStatus.OK, out.reason
    assert out.simulated
    assert out.measured_g is not None
    assert abs(out.measured_g - truth.cup_g) < 1.0  # the CAN reading vs the sim's count
    assert out.tracking_error_rad < 0.05


def test_a_reset_cell_pours_as_a_fresh_cell_of_that_seed() -> None:
    """The second trial of a cell (reset in place with seed + 1) measures, to the gram and
    beyond, what the first trial of a fresh cell of seed + 1 measures."""
    with SimCell("exec-reset", seed=4) as cell:
        cell.run_trial(SHORT)
        again = cell.run_trial(SHORT)
        truth_again = cell.sim.state()
    with SimCell("exec-fresh", seed=5) as cell:
        fresh = cell.run_trial(SHORT)
        truth_fresh = cell.sim.state()
    assert again.status is TrialStatus.OK, again.reason
    assert fresh.status is TrialStatus.OK, fresh.reason
    assert again.measured_g == fresh.measured_g
    assert truth_again.cup_g == truth_fresh.cup_g
    assert again.tracking_error_rad == fresh.tracking_error_rad


def test_sim_arm_killed_mid_trajectory_fails_cleanly_and_the_arm_holds() -> None:
    with SimCell("exec-kill") as cell:
        cell.on_step = lambda k, _st: cell.arm.close() if k == 150 else None
        out = cell.run_trial(SHORT)
        assert cell.sim.state().holding
    assert out.status is TrialStatus.ABORTED
    assert "arm endpoint lost" in out.reason
    assert out.measured_g is None
    assert out.samples_streamed == 151


def test_sim_scale_stopped_over_can_mid_pour_aborts_as_stale() -> None:
    with SimCell("exec-stale") as cell, scale_stopped_at_step(cell, 120):
        out = cell.run_trial(SHORT)
    assert out.status is TrialStatus.ABORTED
    assert "scale stale" in out.reason
    assert out.measured_g is None
    assert 120 < out.samples_streamed < 160


# ------------------------------------------------------------ the sim cell's watchdog


def test_the_sim_cell_rejects_a_jump_before_it_moves_and_holds() -> None:
    with SimCell("exec-jump") as cell:
        arm = cell.guarded
        home = cell.arm.read_state().positions_rad
        far = list(home)
        far[3] += 2 * cell.watchdog.max_step_rad
        with pytest.raises(JumpTooLarge, match="left_e1 jumps"):
            arm.send(far)
        st = arm.read_state()
        assert st.status == ArmStatus.HOLDING
        assert "rejected command" in st.reason
        cell.arm.advance(0.5)
        assert cell.sim.state().holding
        assert cell.arm.read_state().positions_rad == pytest.approx(home, abs=1e-3)
        outside = list(home)
        outside[3] = 3.0  # beyond left_e1's URDF upper limit (2.618 rad)
        with pytest.raises(LimitViolation, match="left_e1"):
            arm.send(outside)


def test_the_sim_cell_holds_after_silence_on_sim_time() -> None:
    with SimCell("exec-silence") as cell:
        arm = cell.guarded
        home = cell.arm.read_state().positions_rad
        for _ in range(5):
            arm.send(home)
            cell.arm.advance(0.01)
        assert arm.read_state().status == ArmStatus.TRACKING
        cell.arm.advance(cell.watchdog.timeout_s + 0.05)  # sim time only: no wall wait
        st = arm.read_state()
        assert st.status == ArmStatus.HOLDING
        assert "no command for" in st.reason


def test_a_trial_stepping_further_than_the_watchdog_allows_aborts_with_the_reason() -> None:
    strict = WatchdogConfig(require_controller_token=False, max_step_rad=0.005)
    # The gravity model knows the fill here: unknown, it sags the wrist by more than the
    # 5 mrad this watchdog allows before the first step (the jump it should catch is the
    # plan's own, mid-trial).
    with SimCell("exec-strict", watchdog=strict, sim_config=KNOWS_FILL) as cell:
        out = cell.run_trial(SHORT)
        assert cell.sim.state().holding
        assert cell.guarded.read_state().status == ArmStatus.HOLDING
    assert out.status is TrialStatus.ABORTED
    assert "arm refused a set point" in out.reason
    assert "0.005 rad step allowed" in out.reason
    assert out.measured_g is None
    assert 0 < out.samples_streamed < len(plan_pour(TiltParams(*SHORT), CELL).t)


def test_sim_cell_trials_after_a_reset_pass_the_watchdog() -> None:
    with SimCell("exec-twice") as cell:
        first = cell.run_trial(SHORT)
        second = cell.run_trial(SHORT)
    assert first.status is TrialStatus.OK, first.reason
    assert second.status is TrialStatus.OK, second.reason


def test_the_result_reaches_the_client_before_the_cell_moves_on(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The controller finalises the query before the cell's after-trial work: Zenoh hands
    a consolidated reply to the client only with the final response, so work done before
    that would be waited for in every trial's round trip."""
    from baxter_pour.campaign import embedded_sim_cell

    client_has_result = threading.Event()
    seen_in_after_trial: list[bool] = []

    def after_trial(self: SimCell) -> None:
        seen_in_after_trial.append(client_has_result.wait(timeout=20.0))

    monkeypatch.setattr(SimCell, "after_trial", after_trial)
    with embedded_sim_cell("reply-first") as runner:
        first = runner.run(uuid.uuid4().hex, SHORT, 0.0, {})
        client_has_result.set()
        second = runner.run(uuid.uuid4().hex, SHORT, 0.0, {})  # on the reset cell
    assert first.ok, first.reason
    assert second.ok, second.reason
    assert seen_in_after_trial[0] is True
    assert second.measured_g == first.measured_g  # a refilled bottle, a fresh pour
