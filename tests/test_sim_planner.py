"""The planner's PourPlan runs unchanged in the simulated cell built from its CellGeometry."""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.config import ScaleConfig, SimConfig
from sim.pour import PourSim
from trajectories.cell import CellGeometry
from trajectories.plan import plan_pour
from trajectories.tilt import TiltParams


def test_a_planned_pour_is_tracked_and_pours_into_the_cup() -> None:
    cell = CellGeometry()
    cfg = dataclasses.replace(SimConfig.for_cell(cell), scale=ScaleConfig(interface=None))
    plan = plan_pour(TiltParams(1.5, 1.0, 2.0, 1.5, 1.0), cell)
    # Same cup trajectory as the planner assumed (its t=0 = the turntable's phase).
    for k in (0, len(plan.t) // 2, len(plan.t) - 1):
        np.testing.assert_allclose(cfg.cell.cup_centre_m(float(plan.t[k])),
                                   plan.cup_in_world[k], atol=1e-6)
    with PourSim(cfg) as sim:
        outcome = sim.run(plan)
    assert outcome.tracking_error_rad.max() < 0.03, outcome.tracking_error_rad
    s = outcome.series
    run = s.t_s >= s.t_s[-1] - outcome.duration_s
    t_rel = s.t_s[run] - (s.t_s[-1] - outcome.duration_s)
    inside = t_rel <= plan.t[-1]
    planned_tilt = np.interp(t_rel[inside], plan.t, np.abs(plan.tilt))
    assert np.max(np.abs(s.tilt_rad[run][inside] - planned_tilt)) < 0.06
    assert outcome.cup_g > 100.0
    assert outcome.spilled_g < outcome.cup_g
