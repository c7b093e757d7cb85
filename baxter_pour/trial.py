"""The trial executor: one pour, from five tilt parameters to measured grams.

validate the parameters (:class:`~trajectories.tilt.TiltParams`) → plan
(:func:`~trajectories.plan.plan_pour`, with the turntable's phase at the stream's start) →
check the arm is enabled and at home and the scale healthy → tare → stream the plan at its
rate while watching the arm (tracking error, a lost or holding endpoint) and the scale
(stale, faulted, re-tared) → wait for the scale to settle → weigh the bottle with the arm
→ a :class:`TrialOutcome`.

The bottle's remaining liquid (``bottle_left_g``): with ``weigh_bottle`` the executor
compares the arm's joint efforts at rest at home, averaged over ``weigh_window_s``, before
the pour (after the tare) and after it (once the scale has settled, the arm back home),
fits the change onto
the gravity torque of a point payload at the bottle's centre of mass
(:func:`trajectories.weigh.payload_change`) and subtracts the lost mass from the bottle's
fill (``cell.bottle.fill_mass_kg``, the liquid the cell starts a pour with). A cell whose
arm reports no efforts, or efforts that do not carry the payload, cannot weigh: None.
The plan's deviations (:attr:`~trajectories.plan.PourPlan.deviations`) go into the
outcome too, so the store keeps a record of every pour that left the learner's shape.

Measurement integrity: the executor keeps the tare identity of its own tare's confirming
reading (``WeightReading.tare_seq``) and compares it with every later reading (one
integer comparison per reading); any other tare, zero or clear seen on the scale during
the trial — from any node, or a button on the device — aborts it with the reason
:data:`RETARED`, never a measurement.

A trial that fails for any reason is reported as ``failed`` (nothing moved) or
``aborted`` (stopped mid-motion) with the reason, never as a measurement: ``measured_g``
is None then. After an abort the bottle must not stay tilted while liquid keeps pouring:
with the arm link healthy the executor retreats (a jerk-limited Ruckig move straight home,
the bottle upright, through the same streaming loop) and holds; with the arm lost,
disabled or e-stopped it only holds. The reason says which.

The executor talks to an :class:`~drivers.arm.interface.ArmInterface`, a
:class:`ScaleReader` and a :class:`Clock`. With :class:`WallClock` it paces a real cell;
with the simulated cell's clock (:mod:`baxter_pour.cell`) each ``sleep_until`` steps the
physics, so a simulated trial runs as fast as the simulation. All times below are on the
clock's time line (s) unless named ``_ns`` (wall-clock ``time.time_ns()``).

Observed (``run(params, observer=...)``, a :class:`~baxter_pour.recording.observer.
TrialObserver`, e.g. a recorder): the plan, every streamed set point and the arm state read
with it (the pour's and a retreat's), and the trial's events (start, tare, stream start and
end, abort or failure with the reason, retreat, settled, weighed, result), stamped on the
cell's time line (``clock.stamp_ns``), then the outcome. An observer that raises is logged
and dropped (:class:`~baxter_pour.recording.observer.Observers`): never a trial's failure.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from baxter_pour.errors import TrialError
from baxter_pour.recording.observer import Observers, TrialObserver
from drivers.arm.interface import ArmInterface
from drivers.arm.stream import StreamAborted, StreamProgress, stream_joint_trajectory
from drivers.clock import Clock, WallClock
from drivers.errors import DriverError
from drivers.limits import SETTLE_MAX_S, SETTLE_MIN_S
from drivers.link.messages import (
    DEVIATION_MAX_CHARS,
    DEVIATIONS_MAX,
    HARDWARE_STATES,
    ArmStatus,
    JointState,
    ScaleState,
    TrialResult,
    WeightReading,
)
from trajectories.cell import CellGeometry
from trajectories.errors import PlanningError
from trajectories.plan import PourPlan, plan_pour
from trajectories.robot import ArmModel, load_arm
from trajectories.tilt import TILT_PARAM_NAMES, TiltParams
from trajectories.weigh import payload_change

__all__ = [
    "RETARED",
    "Clock",
    "ExecutorConfig",
    "ScaleReader",
    "TrialError",
    "TrialExecutor",
    "TrialOutcome",
    "TrialStatus",
    "WallClock",
]

logger = logging.getLogger(__name__)

#: The reason (its start) of a trial aborted because the scale's tare changed under it.
RETARED = "scale re-tared during the trial"

#: Scale states that end a trial at once (STALE included: no frames means no measurement).
FAULT_STATES = frozenset(
    {ScaleState.STALE, ScaleState.OVERLOAD, ScaleState.UNDERLOAD, ScaleState.INVALID,
     ScaleState.BUS_ERROR}
)


class TrialStatus(StrEnum):
    OK = "ok"
    """Measured: ``measured_g`` is the settled net reading."""
    FAILED = "failed"
    """Refused or failed before anything moved (invalid parameters, infeasible plan, arm or
    scale not ready, tare refused)."""
    ABORTED = "aborted"
    """Stopped during or after the motion (tracking error, lost endpoint, scale fault,
    scale not settling): with the arm link healthy the arm retreated home (bottle
    upright, :meth:`TrialExecutor.retreat`) and holds; a lost or e-stopped arm was only
    told to hold. The reason says which."""


class ScaleReader(Protocol):
    """What the executor needs of the scale: the latest reading and a confirmed tare.

    ``tare`` may need the clock to run (a simulated scale only answers when the sim
    advances); it raises :class:`~drivers.errors.ScaleError` when refused.
    """

    def latest(self) -> WeightReading | None: ...

    def tare(self, clock: Clock, timeout_s: float) -> WeightReading: ...


@dataclass(frozen=True)
class ExecutorConfig:
    """Thresholds of the executor (units in the names; times on the clock's time line).

    ``tracking_error_max_rad``: abort when any joint is further than this from the plan's
    position at the same instant. ``home_tolerance_rad``: how far from the cell's home
    pose the arm may be at the start. ``arm_state_timeout_s``: no new arm state for this
    long = the endpoint is lost. ``scale_timeout_s``: no new scale reading for this long =
    stale. ``settle_min_s``/``settle_max_s``: after the motion, wait at least the first,
    then until the scale reads stable, at most the second (else aborted: not settled).
    ``start_lead_s``: on a wall clock, the stream starts this long after planning
    finished (the turntable phase is predicted for that instant). Weighing the bottle:
    the arm's efforts at rest are averaged over windows of ``weigh_window_s`` until two in
    a row agree within ``weigh_settle_nm`` on every joint (0.01 N·m is about 1.4 g at the
    default home pose, where 1 kg loads the joints with |J_pᵀ g| ≈ 7.4 N·m), for at most
    ``weigh_max_s``, before and after the pour. ``weigh_conservation_g``: how much more
    the cup may hold than the weighing says left the bottle (the fill's own spread, the
    scale's error) before the weighing is refused as not carrying the payload.
    """

    tracking_error_max_rad: float = 0.15
    home_tolerance_rad: float = 0.05
    arm_state_timeout_s: float = 0.25
    scale_timeout_s: float = 0.25
    tare_timeout_s: float = 2.0
    settle_min_s: float = SETTLE_MIN_S
    settle_max_s: float = SETTLE_MAX_S
    settle_poll_s: float = 0.1
    start_lead_s: float = 0.05
    rate_hz: float = 100.0
    weigh_window_s: float = 0.2
    weigh_settle_nm: float = 0.01
    weigh_max_s: float = 2.0
    weigh_conservation_g: float = 25.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise TrialError(f"ExecutorConfig.{f.name} must be a positive number, got {v!r}")
        if self.settle_max_s < self.settle_min_s:
            raise TrialError(
                f"ExecutorConfig.settle_max_s ({self.settle_max_s}) < settle_min_s "
                f"({self.settle_min_s})"
            )


@dataclass(frozen=True)
class TrialOutcome:
    """What one trial did. ``measured_g`` is set only when ``status`` is OK.

    ``tracking_error_rad``: max over joints and samples of |measured − planned| while
    streaming (NaN if nothing streamed). ``timings_s``: wall seconds of each stage
    (``plan``, ``check``, ``tare``, ``stream``, ``settle``, ``total``). ``stream_clock_s``:
    the streamed duration on the executor's clock.
    """

    status: TrialStatus
    reason: str
    params: tuple[float, ...]
    measured_g: float | None
    scale_state: str
    tracking_error_rad: float
    plan_digest: str
    plan_duration_s: float
    started_ns: int
    finished_ns: int
    timings_s: dict[str, float]
    simulated: bool
    samples_streamed: int = 0
    extras: dict[str, Any] = field(default_factory=dict)
    #: The executed plan's departures from the learner's parameters (sentences).
    deviations: tuple[str, ...] = ()
    #: Liquid left in the bottle after the pour (g) and its standard error (g), weighed
    #: by the arm; None when the cell cannot weigh (or the trial did not finish).
    bottle_left_g: float | None = None
    bottle_left_se_g: float | None = None

    @property
    def ok(self) -> bool:
        return self.status is TrialStatus.OK

    @classmethod
    def failed(cls, tilt: Any, reason: str, *, simulated: bool) -> TrialOutcome:
        """A trial that failed before the executor ran (nothing moved for it), e.g. the
        cell could not prepare the pour."""
        raw = tilt.to_array() if isinstance(tilt, TiltParams) else tilt
        now = time.time_ns()
        logger.warning("trial failed: %s", reason)
        return cls(status=TrialStatus.FAILED, reason=reason,
                   params=tuple(float(v) for v in np.asarray(raw, dtype=float).reshape(-1)),
                   measured_g=None, scale_state="", tracking_error_rad=math.nan,
                   plan_digest="", plan_duration_s=math.nan, started_ns=now,
                   finished_ns=now, timings_s={}, simulated=simulated)

    def to_result(self, trial_id: str) -> TrialResult:
        return TrialResult(
            trial_id=trial_id,
            status=self.status.value,
            measured_g=self.measured_g,
            started_ns=self.started_ns,
            finished_ns=self.finished_ns,
            timings_s=dict(self.timings_s),
            detail=self.reason,
            scale_state=self.scale_state,
            tracking_error_rad=(None if not math.isfinite(self.tracking_error_rad)
                                else self.tracking_error_rad),
            plan_digest=self.plan_digest,
            plan_duration_s=(None if not math.isfinite(self.plan_duration_s)
                             else self.plan_duration_s),
            simulated=self.simulated,
            deviations=_fit_deviations(self.deviations),
            bottle_left_g=self.bottle_left_g,
            bottle_left_se_g=self.bottle_left_se_g,
        )


def _fit_deviations(deviations: tuple[str, ...]) -> list[str]:
    """The deviations within the link's limits (:data:`DEVIATIONS_MAX` sentences of at
    most :data:`DEVIATION_MAX_CHARS` characters): a longer one is cut, the rest dropped,
    and the log says so."""
    out = [d if len(d) <= DEVIATION_MAX_CHARS else d[:DEVIATION_MAX_CHARS - 1] + "…"
           for d in deviations[:DEVIATIONS_MAX]]
    if len(deviations) > DEVIATIONS_MAX or any(len(d) > DEVIATION_MAX_CHARS
                                               for d in deviations):
        logger.warning("trial result: %d deviation(s) cut to the link's limits (%d of at "
                       "most %d characters)", len(deviations), DEVIATIONS_MAX,
                       DEVIATION_MAX_CHARS)
    return out


class _Abort(Exception):
    def __init__(self, status: TrialStatus, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


#: ``turntable_phase(t_s)``: the turntable's angle (rad) at clock time ``t_s``; None = the
#: cell geometry's own phase is taken as the phase at the stream's start.
TurntablePhase = Callable[[float], float]


class TrialExecutor:
    """Runs trials on one cell: ``executor.run(params)`` → :class:`TrialOutcome`.

    ``on_step(k, state)`` is called after each streamed sample (fault injection in tests,
    progress displays); it must not block. ``weigh_bottle``: the arm's efforts carry the
    bottle's payload (a real Baxter's do), so the executor weighs the bottle after each
    pour (``bottle_left_g``); False: it does not (None).
    """

    def __init__(
        self,
        arm: ArmInterface,
        scale: ScaleReader,
        clock: Clock,
        cell: CellGeometry,
        *,
        config: ExecutorConfig | None = None,
        turntable_phase: TurntablePhase | None = None,
        simulated: bool = False,
        on_step: Callable[[int, JointState], None] | None = None,
        weigh_bottle: bool = False,
    ) -> None:
        self.arm = arm
        self.scale = scale
        self.clock = clock
        self.cell = cell
        self.config = config or ExecutorConfig()
        self.turntable_phase = turntable_phase
        self.simulated = simulated
        self.on_step = on_step
        self.weigh_bottle = weigh_bottle
        self._arm_model: ArmModel | None = None
        self._tare_seq = -1
        """The tare identity of this trial's own tare (-1: not tared yet)."""
        self._obs: Observers | None = None
        """The running trial's observers (None: not observed)."""

    # ------------------------------------------------------------------ checks
    def _scale_reading(self, last_seq: int, last_new_t: float, status: TrialStatus,
                       now: float) -> tuple[WeightReading, float]:
        r = self.scale.latest()
        if r is None:
            raise _Abort(status, "scale silent: no reading at all; is the scale node running?")
        if r.state in FAULT_STATES:
            raise _Abort(status, f"scale fault: {r.state}" + (f" ({r.detail})" if r.detail else ""))
        if r.tare_seq != self._tare_seq:
            raise _Abort(TrialStatus.ABORTED,
                         f"{RETARED} (tare identity {self._tare_seq} at the trial's tare, "
                         f"{r.tare_seq} in reading {r.seq}: a tare, zero or clear by another "
                         "node or on the device)")
        if r.seq != last_seq:
            return r, now
        if now - last_new_t > self.config.scale_timeout_s:
            raise _Abort(
                status,
                f"scale stale: no new reading for {now - last_new_t:.3f} s "
                f"(> scale_timeout_s = {self.config.scale_timeout_s} s)",
            )
        return r, last_new_t

    def _check_ready(self) -> JointState:
        try:
            st = self.arm.read_state(timeout_s=self.config.arm_state_timeout_s)
        except DriverError as exc:
            raise _Abort(TrialStatus.FAILED, f"arm not reachable: {exc}") from exc
        if st.status == ArmStatus.DISABLED:
            raise _Abort(TrialStatus.FAILED, "arm is disabled: enable it (the cell node "
                                             "enables it on start) and retry")
        if st.status in HARDWARE_STATES:
            raise _Abort(TrialStatus.FAILED, f"arm is {st.status}"
                         + (f" ({st.reason})" if st.reason else "")
                         + ": clear it on the robot, reset and enable, then retry")
        by_name = dict(zip(st.names, st.positions_rad, strict=True))
        missing = [n for n in self.arm.joint_names if n not in by_name]
        if missing:
            raise _Abort(TrialStatus.FAILED, f"arm state lacks joints {missing}")
        q = np.array([by_name[n] for n in self.arm.joint_names])
        home = np.asarray(self.cell.home_q_rad)
        off = np.abs(q - home)
        j = int(np.argmax(off))
        if off[j] > self.config.home_tolerance_rad:
            raise _Abort(
                TrialStatus.FAILED,
                f"arm is not at home: {self.arm.joint_names[j]} = {q[j]:.4f} rad, home "
                f"{home[j]:.4f} rad (off by {off[j]:.4f} > home_tolerance_rad = "
                f"{self.config.home_tolerance_rad}); move it home first",
            )
        r = self.scale.latest()
        if r is None:
            raise _Abort(TrialStatus.FAILED, "scale silent: no reading; is the scale running?")
        if not r.usable:
            raise _Abort(TrialStatus.FAILED, f"scale not healthy: {r.state}"
                         + (f" ({r.detail})" if r.detail else ""))
        return st

    # ------------------------------------------------------------------ the trial
    def plan(self, params: TiltParams, t_start_s: float) -> PourPlan:
        """The plan of ``params`` for a stream starting at clock time ``t_start_s``."""
        cell = self.cell
        if self.turntable_phase is not None:
            cell = dataclasses.replace(cell, turntable_phase_rad=float(
                math.remainder(self.turntable_phase(t_start_s), 2 * math.pi)))
        return plan_pour(params, cell, rate_hz=self.config.rate_hz)

    def _event(self, name: str, message: str, level: str = "info",
               t_s: float | None = None) -> None:
        """An event to the observers (if any), at clock time ``t_s`` (default: now)."""
        obs = self._obs
        if obs is not None:
            clock = self.clock
            obs.event(clock.stamp_ns(clock.now_s() if t_s is None else t_s), name, message,
                      level)

    def _after_send(self, names: tuple[str, ...] | list[str], q: list[list[float]],
                    qd: list[list[float]], on_step: Callable[[int, JointState], None] | None
                    ) -> Callable[[int, JointState], None] | None:
        """The stream loop's ``after_send``: ``on_step``, and with observers the set point
        (stamped now on the cell's time line) and the state read with it (stamped by the
        arm: a cell's arm stamps on the cell's time line)."""
        obs = self._obs
        if obs is None:
            return on_step
        clock = self.clock
        now_s, stamp = clock.now_s, clock.stamp_ns
        command, joint_state = obs.command, obs.joint_state

        def after_send(k: int, st: JointState) -> None:
            command(stamp(now_s()), names, q[k], qd[k])
            joint_state(st)
            if on_step is not None:
                on_step(k, st)

        return after_send

    def run(self, tilt: Any, observer: TrialObserver | None = None) -> TrialOutcome:
        """Execute one pour of ``tilt`` (TiltParams or 5 numbers in the learner's order),
        told to ``observer`` as it goes (see the module doc)."""
        self._obs = (None if observer is None else observer
                     if isinstance(observer, Observers) else Observers(observer))
        try:
            return self._run(tilt)
        finally:
            self._obs = None

    def _run(self, tilt: Any) -> TrialOutcome:
        cfg = self.config
        started_ns = time.time_ns()
        w0 = time.perf_counter()
        timings: dict[str, float] = {}
        raw = tuple(float(v) for v in (tilt.to_array() if isinstance(tilt, TiltParams)
                                       else np.asarray(tilt, dtype=float).reshape(-1)))
        state: dict[str, Any] = {"digest": "", "duration": math.nan, "err": math.nan,
                                 "scale_state": "", "k": 0, "moving": False,
                                 "deviations": (), "bottle": (None, None)}

        def outcome(status: TrialStatus, reason: str, grams: float | None) -> TrialOutcome:
            timings["total"] = time.perf_counter() - w0
            if status is not TrialStatus.OK:
                logger.warning("trial %s: %s", status.value, reason)
            out = TrialOutcome(
                status=status, reason=reason, params=raw, measured_g=grams,
                scale_state=state["scale_state"], tracking_error_rad=state["err"],
                plan_digest=state["digest"], plan_duration_s=state["duration"],
                started_ns=started_ns, finished_ns=time.time_ns(), timings_s=timings,
                simulated=self.simulated, samples_streamed=state["k"],
                deviations=state["deviations"], bottle_left_g=state["bottle"][0],
                bottle_left_se_g=state["bottle"][1],
            )
            if self._obs is not None:
                self._event("result", f"{status.value}: " + (
                    f"measured {grams:.1f} g" if grams is not None else reason),
                    "info" if status is TrialStatus.OK else "warning")
                self._obs.finish(out)
            return out

        self._event("trial_start", "trial of tilt ("
                    + ", ".join(f"{n} = {v:g}" for n, v in zip(TILT_PARAM_NAMES, raw,
                                                                 strict=False)) + ")")
        try:
            try:
                params = tilt if isinstance(tilt, TiltParams) else TiltParams.from_array(raw)
            except (PlanningError, ValueError, TypeError) as exc:
                raise _Abort(TrialStatus.FAILED, f"invalid tilt parameters: {exc}") from exc
            t = time.perf_counter()
            self._check_ready()
            timings["check"] = time.perf_counter() - t
            t = time.perf_counter()
            self._tare_seq = -1
            try:
                reading = self.scale.tare(self.clock, cfg.tare_timeout_s)
            except DriverError as exc:
                raise _Abort(TrialStatus.FAILED, f"tare refused: {exc}") from exc
            self._tare_seq = reading.tare_seq
            state["scale_state"] = reading.state
            timings["tare"] = time.perf_counter() - t
            self._event("tare", f"tared: {reading.grams:.2f} g ({reading.state}), tare "
                        f"identity {reading.tare_seq}")
            at_rest_before = self.rest_state("before") if self.weigh_bottle else None
            t = time.perf_counter()
            lead = 0.0 if self.simulated else cfg.start_lead_s
            # Plan for a start right after planning (the wall clock runs while we plan).
            t_plan_est = 0.0 if self.simulated else 0.1
            t_start = self.clock.now_s() + t_plan_est + lead
            try:
                plan = self.plan(params, t_start)
            except PlanningError as exc:
                raise _Abort(TrialStatus.FAILED, f"infeasible pour: {exc}") from exc
            except DriverError as exc:  # no current turntable state: nothing moved
                raise _Abort(TrialStatus.FAILED, f"refused at the stream's start: {exc}") \
                    from exc
            timings["plan"] = time.perf_counter() - t
            state["digest"] = plan.digest()
            state["duration"] = plan.duration_s
            state["deviations"] = plan.deviations
            if not self.simulated and self.clock.now_s() > t_start:
                t_start = self.clock.now_s() + lead  # planning overran: start late, say so
            t = time.perf_counter()
            if self._obs is not None:
                self._obs.plan(plan, self.clock.stamp_ns(t_start))
                self._event("stream_start", f"streaming {plan.t.shape[0]} samples of "
                            f"{plan.duration_s:.2f} s at {cfg.rate_hz:g} Hz (plan "
                            f"{state['digest'][:12]})", t_s=t_start)
            state["moving"] = True
            self._stream(plan, t_start, state)
            self._event("stream_end", f"streamed {state['k']} samples")
            # The plan ended at home at rest: hold there on purpose (the scale settles and
            # the arm weighs the bottle with no command coming; the watchdog's 0.2 s
            # silence would hold it too, but as a fault).
            self._hold()
            timings["stream"] = time.perf_counter() - t
            t = time.perf_counter()
            grams, st = self._settle()
            state["scale_state"] = st
            timings["settle"] = time.perf_counter() - t
            self._event("settled", f"settled: {grams:.2f} g ({st})")
            if self.weigh_bottle:
                t = time.perf_counter()
                state["bottle"] = self.weigh(at_rest_before, grams)
                timings["weigh"] = time.perf_counter() - t
                left, se = state["bottle"]
                self._event("weighed", "bottle not weighed" if left is None else
                            f"bottle weighed: {left:.1f} ± {se:.1f} g left")
            return outcome(TrialStatus.OK, "", grams)
        except _Abort as abort:
            reason = abort.reason
            self._event("abort" if abort.status is TrialStatus.ABORTED else "failed",
                        reason, "warning")
            if state["moving"]:
                t = time.perf_counter()
                done = self.retreat()
                reason += done
                timings["retreat"] = time.perf_counter() - t
                self._event("retreat", done.removeprefix("; "), "warning")
            return outcome(abort.status, reason, None)
        except BaseException:
            if state["moving"]:
                self._hold()
            raise

    def _hold(self) -> None:
        self.arm.hold()

    # ------------------------------------------------------------------ weighing
    def rest_state(self, when: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The arm's mean joints (rad) and efforts (N·m) at rest, in the arm's joint order:
        states read every ``1 / rate_hz`` s on the clock, averaged over windows of
        ``weigh_window_s`` until two windows in a row agree within ``weigh_settle_nm`` on
        every joint (a servo still ringing after a move or a reset does not), at most
        ``weigh_max_s`` (then the last window, logged). None — logged with the reason —
        when a state has no efforts or lacks a joint, or no state comes."""
        cfg, clock = self.config, self.clock
        t0 = clock.now_s()
        last: tuple[np.ndarray, np.ndarray] | None = None
        while True:
            window = self._window(when)
            if window is None:
                return None
            if last is not None and float(np.max(np.abs(window[1] - last[1]))) \
                    <= cfg.weigh_settle_nm:
                return window
            if clock.now_s() - t0 >= cfg.weigh_max_s:
                logger.warning("bottle weighed %s the pour on efforts still changing after "
                               "%.2f s (> weigh_max_s = %s)", when, clock.now_s() - t0,
                               cfg.weigh_max_s)
                return window
            last = window

    def _window(self, when: str) -> tuple[np.ndarray, np.ndarray] | None:
        """Mean joints and efforts over one ``weigh_window_s`` (see :meth:`rest_state`)."""
        cfg, clock, names = self.config, self.clock, self.arm.joint_names
        rows: list[list[tuple[float, float]]] = []
        t_end = clock.now_s() + cfg.weigh_window_s
        try:
            while True:
                st = self.arm.read_state(timeout_s=cfg.arm_state_timeout_s)
                if not st.efforts_nm:
                    logger.warning("bottle not weighed: the arm state %s the pour has no "
                                   "efforts", when)
                    return None
                by_name = dict(zip(st.names, zip(st.positions_rad, st.efforts_nm,
                                                 strict=True), strict=True))
                if any(n not in by_name for n in names):
                    logger.warning("bottle not weighed: the arm state %s the pour lacks "
                                   "joints %s", when, [n for n in names if n not in by_name])
                    return None
                rows.append([by_name[n] for n in names])
                if clock.now_s() >= t_end:
                    break
                clock.sleep_until(clock.now_s() + 1.0 / cfg.rate_hz)
        except DriverError as exc:
            logger.warning("bottle not weighed: no arm state %s the pour (%s)", when, exc)
            return None
        mean = np.mean(np.array(rows, dtype=np.float64), axis=0)  # (7, 2)
        return mean[:, 0], mean[:, 1]

    def weigh(self, before: tuple[np.ndarray, np.ndarray] | None, cup_g: float
              ) -> tuple[float | None, float | None]:
        """The liquid left in the bottle (g) and its standard error (g): the efforts at rest
        now (back home, :meth:`rest_state`) against ``before`` (at rest at home before the
        pour), see the module doc. ``(None, None)`` — logged with the reason — when either
        has no efforts, the two poses differ by more than ``home_tolerance_rad``, or the
        weighing breaks the conservation of mass: the cup holds ``cup_g`` more than left
        the bottle by over ``weigh_conservation_g`` + 3 standard errors (efforts that do
        not carry the payload: a gravity model told about it, a fake arm's zeros)."""
        after = self.rest_state("after")
        if before is None or after is None:
            return None, None
        off = float(np.max(np.abs(before[0] - after[0])))
        if off > self.config.home_tolerance_rad:
            logger.warning("bottle not weighed: the arm is %.4f rad from its pose before the "
                           "pour (> home_tolerance_rad = %s)", off,
                           self.config.home_tolerance_rad)
            return None, None
        if self._arm_model is None or self._arm_model.bottle != self.cell.bottle:
            self._arm_model = load_arm(self.cell.bottle)
        try:
            change = payload_change(self._arm_model, before[0], before[1].tolist(),
                                    after[1].tolist())
        except PlanningError as exc:
            logger.warning("bottle not weighed: %s", exc)
            return None, None
        fill_g = self.cell.bottle.fill_mass_kg * 1e3
        left_g = fill_g + change.delta_kg * 1e3
        excess_g = cup_g - (fill_g - left_g)
        if excess_g > self.config.weigh_conservation_g + 3 * change.se_kg * 1e3:
            logger.warning("bottle not weighed: the cup holds %.1f g but the efforts say "
                           "only %.1f g left the bottle (%.1f ± %.1f g left of %.1f g): the "
                           "arm's efforts do not carry the payload", cup_g, fill_g - left_g,
                           left_g, change.se_kg * 1e3, fill_g)
            return None, None
        logger.info("bottle weighed by the arm: %.1f ± %.1f g left of %.1f g", left_g,
                    change.se_kg * 1e3, fill_g)
        return left_g, change.se_kg * 1e3

    # ------------------------------------------------------------------ after an abort
    def _arm_lost(self) -> str:
        """Why the arm cannot be moved now ("" when it can): no state, a hardware state
        (disabled, e-stop, stopped, error, not ready), or a state that stopped changing
        (waited for at most ``arm_state_timeout_s`` on the clock)."""
        clock, timeout_s = self.clock, self.config.arm_state_timeout_s
        try:
            first = self.arm.read_state(timeout_s=timeout_s)
            if first.status in HARDWARE_STATES:
                return f"arm {first.status}" + (f": {first.reason}" if first.reason else "")
            t0 = clock.now_s()
            period_s = 1.0 / self.config.rate_hz
            while True:
                clock.sleep_until(clock.now_s() + period_s)
                st = self.arm.read_state(timeout_s=timeout_s)
                if st.seq != first.seq or st.stamp_ns != first.stamp_ns:
                    return ""
                if clock.now_s() - t0 > timeout_s:
                    return f"arm lost: no new joint state for {clock.now_s() - t0:.3f} s"
        except DriverError as exc:
            return f"arm lost: {exc}"

    def retreat(self) -> str:
        """After a pour aborted while moving: with the arm link healthy, hold, then a
        jerk-limited move (Ruckig, :func:`~trajectories.move.plan_joint_move`) from where
        the arm stopped straight to the cell's home pose (the bottle upright), streamed
        through the one streaming loop, then hold; with the arm lost or in a hardware
        state, hold only. Returns what was done, to append to the abort's reason."""
        self._hold()
        why = self._arm_lost()
        if why:
            logger.warning("after the abort: holding in place, no retreat (%s)", why)
            return f"; arm held in place, no retreat ({why})"
        try:
            st = self.arm.read_state(timeout_s=self.config.arm_state_timeout_s)
            done = self.move_to(st, self.cell.home_q_rad, "retreat")
        except (DriverError, PlanningError, TrialError) as exc:
            self._hold()
            logger.warning("after the abort: retreat failed, holding: %s", exc)
            return f"; retreat to upright failed, arm holding ({exc})"
        self._hold()
        logger.warning("after the abort: %s, holding", done)
        return f"; {done}, holding"

    def move_to(self, state: JointState, target_rad: Any, what: str) -> str:
        """Move the arm at rest from ``state`` to ``target_rad`` (rad, in the arm's joint
        order; the cell's home pose): a Ruckig move through the streaming loop (tracking
        checked against ``tracking_error_max_rad``). :class:`~drivers.arm.stream.
        StreamAborted`, :class:`~trajectories.errors.PlanningError` or :class:`TrialError`
        if it cannot; returns what it did."""
        from trajectories.limits import urdf_joint_limits
        from trajectories.move import plan_joint_move

        limits = urdf_joint_limits()
        if tuple(self.arm.joint_names) != tuple(limits.joint_names):
            raise TrialError(f"{what}: the arm's joints {self.arm.joint_names} are not the "
                             f"planner's {limits.joint_names}")
        by_name = dict(zip(state.names, state.positions_rad, strict=True))
        try:
            q0 = [by_name[n] for n in self.arm.joint_names]
        except KeyError as exc:
            raise TrialError(f"{what}: arm state lacks joint {exc}") from exc
        cfg = self.config
        move = plan_joint_move(q0, list(target_rad), limits, rate_hz=cfg.rate_hz)
        logger.info("%s: %.2f s jerk-limited move to %s", what, move.duration_s,
                    [round(v, 4) for v in move.end_rad])
        stream_joint_trajectory(
            self.arm, self.clock, move.t_s, move.q_rad, move.qd_rad_s,
            t_start_s=self.clock.now_s(), period_s=1.0 / cfg.rate_hz,
            tracking_error_max_rad=cfg.tracking_error_max_rad,
            arm_state_timeout_s=cfg.arm_state_timeout_s,
            after_send=self._after_send(list(self.arm.joint_names), move.q_rad,
                                        move.qd_rad_s, None))
        return f"{what} to home (bottle upright) in {move.duration_s:.2f} s"

    def _stream(self, plan: PourPlan, t_start: float, state: dict[str, Any]) -> None:
        """The plan through the one streaming loop (:mod:`drivers.arm.stream`), with the
        scale watched before every set point."""
        cfg = self.config
        names = plan.joint_names
        if tuple(names) != tuple(self.arm.joint_names):
            raise _Abort(TrialStatus.FAILED,
                         f"plan joints {names} are not the arm's {self.arm.joint_names}")
        r = self.scale.latest()
        last_seq, last_t = (r.seq if r else -1), self.clock.now_s()

        def watch_scale(_k: int, now: float) -> None:
            nonlocal last_seq, last_t
            r, last_t = self._scale_reading(last_seq, last_t, TrialStatus.ABORTED, now)
            last_seq = r.seq

        progress = StreamProgress()
        state["progress"] = progress
        try:
            # Plain lists: the per-sample work is a handful of scalar checks, cheaper on
            # Python floats than on numpy rows.
            q, qd = plan.q.tolist(), plan.qd.tolist()
            stream_joint_trajectory(
                self.arm, self.clock, (plan.t - plan.t[0]).tolist(), q, qd,
                t_start_s=t_start, period_s=1.0 / cfg.rate_hz,
                tracking_error_max_rad=cfg.tracking_error_max_rad,
                arm_state_timeout_s=cfg.arm_state_timeout_s, before_send=watch_scale,
                after_send=self._after_send(names, q, qd, self.on_step), progress=progress)
        except StreamAborted as exc:
            raise _Abort(TrialStatus.ABORTED, str(exc)) from exc
        finally:
            state["err"] = progress.max_tracking_error_rad
            state["k"] = progress.samples_sent

    def _settle(self) -> tuple[float, str]:
        cfg = self.config
        clock = self.clock
        end = clock.now_s()
        r = self.scale.latest()
        last_seq, last_t = (r.seq if r else -1), end
        while True:
            clock.sleep_until(clock.now_s() + cfg.settle_poll_s)
            r, last_t = self._scale_reading(last_seq, last_t, TrialStatus.ABORTED,
                                            clock.now_s())
            last_seq = r.seq
            waited = clock.now_s() - end
            if waited >= cfg.settle_min_s and r.state == ScaleState.OK and r.tared:
                return float(r.grams), r.state
            if waited >= cfg.settle_max_s:
                raise _Abort(
                    TrialStatus.ABORTED,
                    f"scale did not settle within settle_max_s = {cfg.settle_max_s} s after "
                    f"the motion (last reading {r.grams:.1f} g, {r.state}"
                    + ("" if r.tared else ", not tared") + ")",
                )
