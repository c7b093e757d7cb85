"""The simulator's plan runner: a whole pour on sim time, through the one streaming loop.

:func:`run_plan` checks the plan (shape, timing, joint names, and that it was made for
this simulator's cell: :class:`~sim.errors.GeometryMismatch` otherwise), resamples it at
``command_rate_hz``, streams it into the sim's :class:`~sim.arm.SimArm` on sim time with
:func:`drivers.arm.stream.stream_joint_trajectory` (the trial executor's loop), then stops
commanding (the arm holds after its command timeout) and lets the liquid and the scale
settle (at least ``settle_min_s``, then until nothing flows or flies and the scale is
stable, at most ``settle_max_s``). Times in s, joints in rad and rad/s
(:data:`~trajectories.limits.LEFT_ARM_JOINTS` order), masses in g.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.arm.stream import StreamAborted, stream_joint_trajectory
from sim.arm import ClockMode, SimArm
from sim.config import LEFT_ARM_JOINTS
from sim.errors import GeometryMismatch, PlanError
from sim.outcome import JointPlan, PourOutcome
from sim.pour import PourSim

__all__ = ["JointPlan", "PourOutcome", "plan_arrays", "run_plan"]

logger = logging.getLogger(__name__)

#: Settling advances the sim in chunks of this long (s) between checks.
_SETTLE_CHUNK_S = 0.1


def run_plan(
    sim: PourSim,
    plan: JointPlan | tuple[Any, Any],
    *,
    start_at_plan: bool = True,
    callback: Callable[[PourSim], None] | None = None,
    callback_period_s: float = 0.04,
) -> PourOutcome:
    """Stream ``plan`` (``t (N,)`` s from 0, ``q (N, 7)`` rad; ``qd`` used when present)
    at ``command_rate_hz``, then let the pour settle. ``start_at_plan`` places the arm at
    rest at ``q[0]`` first. ``callback(sim)`` runs every ``callback_period_s`` of sim time
    (e.g. to render). The trial starts with the plan: the turntable is at ``phase_rad`` at
    the plan's t=0, as the planner assumed (it is turned there if it ran before)."""
    d = sim.data
    cfg = sim.config
    _check_geometry(sim, plan)
    t, q, qd = plan_arrays(plan)
    if start_at_plan:
        sim.set_joint_positions(q[0])
    sim.start_trial(float(t[0]))
    t0 = float(d.time)
    rate = cfg.command_rate_hz
    n_cmd = math.floor((t[-1] - t[0]) * rate + 1e-9) + 1
    tk = t[0] + np.arange(n_cmd) / rate
    q_rows = np.column_stack([np.interp(tk, t, q[:, j]) for j in range(7)]).tolist()
    qd_rows = np.column_stack([np.interp(tk, t, qd[:, j]) for j in range(7)]).tolist()
    next_cb = [float(d.time)]

    def maybe_callback(_k: int = 0, _now: float = 0.0) -> None:
        if callback is not None and d.time >= next_cb[0] - 1e-9:
            callback(sim)
            next_cb[0] += callback_period_s

    arm = SimArm(sim, ClockMode.SIM_TIME)
    arm.connect()
    arm.enable()
    try:
        progress = stream_joint_trajectory(
            arm, arm.clock(), (np.arange(n_cmd) / rate).tolist(), q_rows, qd_rows,
            t_start_s=t0, period_s=1.0 / rate,
            before_send=maybe_callback if callback is not None else None)
    except StreamAborted as exc:  # e.g. a set point outside the joint limits
        raise PlanError(f"the plan could not be streamed: {exc}") from exc
    end = float(d.time)
    chunk = min(_SETTLE_CHUNK_S, callback_period_s) if callback else _SETTLE_CHUNK_S
    while True:
        sim.step(chunk)
        maybe_callback()
        waited = d.time - end
        if (waited >= cfg.settle_min_s and sim.quiet()) or waited >= cfg.settle_max_s:
            break
    bottle, flight, cup, spilled = sim.accounts()
    reading = sim.scale.reading
    assert reading is not None
    if not reading.stable:
        logger.warning("sim pour: the scale did not settle within settle_max_s = %s s "
                       "(%.1f g)", cfg.settle_max_s, reading.net_g)
    return PourOutcome(
        cup_g=reading.net_g, cup_true_g=cup, spilled_g=spilled, bottle_g=bottle,
        in_flight_g=flight, fill_g=sim.fill_g, scale_stable=reading.stable,
        duration_s=float(d.time) - t0,
        tracking_error_rad=np.asarray(progress.tracking_error_rad, dtype=float),
        series=sim.series(),
    )


def _check_geometry(sim: PourSim, plan: object) -> None:
    """A plan that names its cell (``geometry_digest``) must be for this sim's cell."""
    digest = getattr(plan, "geometry_digest", None)
    if digest is None:
        return
    mine = sim.config.geometry_digest
    if digest != mine:
        logger.warning("sim refuses a plan for cell %s (this sim is cell %s)", digest, mine)
        raise GeometryMismatch(
            f"the plan was made for cell geometry {digest}, but this simulator is built for "
            f"cell geometry {mine}: build the sim with SimConfig.for_cell(<the plan's "
            "CellGeometry>) or plan for the sim's cell (config.geometry)"
        )


def plan_arrays(plan: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, q, qd)`` of a plan object or a ``(t, q)`` tuple, checked (:class:`PlanError`);
    ``qd`` by finite differences when the plan has none."""
    if isinstance(plan, tuple):
        if len(plan) != 2:
            raise PlanError(f"a plan tuple must be (t, q), got {len(plan)} items")
        t_raw, q_raw, qd_raw = plan[0], plan[1], None
    else:
        try:
            t_raw, q_raw = plan.t, plan.q
        except AttributeError:
            raise PlanError(f"plan {type(plan).__name__} has no t and q arrays") from None
        qd_raw = getattr(plan, "qd", None)
        names = getattr(plan, "joint_names", None)
        if names is not None and tuple(names) != LEFT_ARM_JOINTS:
            raise PlanError(f"plan joint_names={tuple(names)!r}, expected {LEFT_ARM_JOINTS!r}")
    t = np.asarray(t_raw, dtype=float)
    q = np.asarray(q_raw, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise PlanError(f"plan t must be a 1-D array of at least 2 times, shape {t.shape}")
    if q.shape != (len(t), 7):
        raise PlanError(f"plan q has shape {q.shape}, expected ({len(t)}, 7)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise PlanError("plan t and q must be finite (found NaN or infinity)")
    if np.any(np.diff(t) <= 0):
        k = int(np.nonzero(np.diff(t) <= 0)[0][0])
        raise PlanError(
            f"plan t must increase strictly: t[{k}]={t[k]!r} >= t[{k + 1}]={t[k + 1]!r}"
        )
    if qd_raw is None:
        qd = np.gradient(q, t, axis=0)
    else:
        qd = np.asarray(qd_raw, dtype=float)
        if qd.shape != q.shape or not np.all(np.isfinite(qd)):
            raise PlanError(
                f"plan qd has shape {qd.shape} or non-finite values, expected {q.shape}"
            )
    return t, q, qd
