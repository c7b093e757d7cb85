"""plan_pour: limits on every sample, accuracy, the spout follows the cup, errors, exports."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from baxter_pour.cli import main
from trajectories.cell import CellGeometry
from trajectories.errors import InfeasiblePour, PlanningError
from trajectories.plan import PourPlan, plan_pour
from trajectories.robot import ArmModel, load_arm
from trajectories.tilt import TILT_PARAM_BOUNDS, TiltParams

DEFAULT = TiltParams(1.0, 0.8, 1.0, 1.0, 0.8)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return load_arm(CellGeometry().bottle)


@pytest.fixture(scope="module")
def plan(arm: ArmModel) -> PourPlan:
    return plan_pour(DEFAULT, CellGeometry(), arm=arm)


def _assert_within_limits(p: PourPlan) -> None:
    lim = p.limits
    tol = 1e-6
    assert np.all(p.q >= lim.lower_safe_rad - 1e-9)
    assert np.all(p.q <= lim.upper_safe_rad + 1e-9)
    assert np.all(np.abs(p.qd) <= lim.velocity_rad_s * (1 + tol))
    assert np.all(np.abs(p.qdd) <= lim.acceleration_rad_s2 * (1 + tol))
    assert np.all(np.abs(p.jerk) <= lim.jerk_rad_s3 * (1 + tol) + 1e-6)


def test_default_pour_accuracy_and_limits(plan: PourPlan) -> None:
    _assert_within_limits(plan)
    assert plan.max_spout_error_m <= 1e-3
    assert math.degrees(plan.max_tilt_error_rad) <= 0.5
    # independent check by FK on the tracking samples
    tr = plan.tracking
    err = np.linalg.norm(plan.spout_in_world[tr] - plan.spout_desired_in_world[tr], axis=1)
    assert np.max(err) <= 1e-3
    assert np.max(np.abs(plan.tilt[tr] - plan.tilt_desired[tr])) <= math.radians(0.5)
    assert not plan.deviations


def test_velocities_are_derivatives_of_positions(plan: PourPlan) -> None:
    dt = 1.0 / plan.rate_hz
    fd = (plan.q[2:] - plan.q[:-2]) / (2 * dt)
    np.testing.assert_allclose(plan.qd[1:-1], fd, atol=0.02)
    fda = (plan.qd[2:] - plan.qd[:-2]) / (2 * dt)
    np.testing.assert_allclose(plan.qdd[1:-1], fda, atol=0.5)


def test_plan_starts_and_ends_at_home_at_rest(plan: PourPlan) -> None:
    home = np.array(CellGeometry().home_q_rad)
    np.testing.assert_allclose(plan.q[0], home, atol=1e-9)
    np.testing.assert_allclose(plan.q[-1], home, atol=1e-9)
    assert np.abs(plan.qd[[0, -1]]).max() < 1e-9


def test_spout_follows_the_turntable(plan: PourPlan) -> None:
    cell = CellGeometry()
    tr = plan.tracking
    offset = plan.spout_in_world[tr] - plan.cup_in_world[tr]
    np.testing.assert_allclose(offset, np.broadcast_to(cell.spout_offset_from_cup_in_world(),
                                                       offset.shape), atol=1e-6)
    # the cup (and so the spout) really moves: it sweeps the turntable's angle
    travelled = cell.turntable_speed_rad_s * (plan.t[tr][-1] - plan.t[tr][0])
    chord = np.linalg.norm(plan.spout_in_world[tr][-1] - plan.spout_in_world[tr][0])
    assert chord == pytest.approx(2 * cell.cup_circle_radius_m * math.sin(travelled / 2),
                                  rel=1e-6)


def test_tilt_timing_in_the_plan_matches_the_params(plan: PourPlan) -> None:
    ph = plan.phases_s
    assert ph["forward_tilt"][1] - ph["forward_tilt"][0] == pytest.approx(DEFAULT.t_f_s)
    assert ph["steady"][1] - ph["steady"][0] == pytest.approx(DEFAULT.t_s_s)
    assert ph["reverse_tilt"][1] - ph["reverse_tilt"][0] == pytest.approx(DEFAULT.t_r_s)
    mid = (plan.t > ph["steady"][0] + 0.2) & (plan.t < ph["steady"][1] - 0.2)
    start = CellGeometry().start_tilt_rad
    np.testing.assert_allclose(plan.tilt[mid], start + DEFAULT.rate_f_rad_s * DEFAULT.t_f_s,
                               atol=1e-6)


@pytest.mark.slow
def test_limits_hold_on_a_grid_of_parameter_sets(arm: ArmModel) -> None:
    cell = CellGeometry()
    grid = [np.array(x) for x in itertools.product(*TILT_PARAM_BOUNDS.tolist())]
    grid.append(TILT_PARAM_BOUNDS.mean(axis=1))
    for x in grid:  # the 32 corners of the box and its centre
        p = plan_pour(TiltParams.from_array(x), cell, arm=arm)
        _assert_within_limits(p)
        assert p.timings_s["replans"] == 0, x  # the corner prediction was good enough
        assert p.max_spout_error_m <= 1e-3
        assert p.max_tilt_error_rad <= math.radians(0.5)


def test_high_rate_plan_keeps_limits(arm: ArmModel) -> None:
    p = plan_pour(DEFAULT, CellGeometry(), arm=arm, rate_hz=500.0)
    _assert_within_limits(p)
    assert p.max_spout_error_m <= 1e-3


def test_cup_out_of_reach_raises_infeasible(arm: ArmModel) -> None:
    cell = CellGeometry(turntable_centre_in_world_m=(2.5, 0.45, -0.15))
    with pytest.raises(InfeasiblePour) as exc:
        plan_pour(DEFAULT, cell, arm=arm)
    assert "out of reach" in str(exc.value)
    assert "t = " in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_a_limit_that_would_break_names_time_joint_and_limit(arm: ArmModel) -> None:
    # a tenth of the URDF velocities: Ruckig slows the approach and return to fit, but
    # the tracking phase (its speed set by the tilt rates and the cup) cannot
    slow = load_arm(arm.bottle, dataclasses.replace(
        arm.limits, velocity_rad_s=arm.limits.velocity_rad_s * 0.1))
    with pytest.raises(InfeasiblePour) as exc:
        plan_pour(TiltParams(2.0, 1.0, 0.3, 2.0, 1.0), CellGeometry(), arm=slow)
    msg = str(exc.value)
    assert re.search(r"t = \d+\.\d{3} s: joint left_\w+ velocity -?[\d.]+ rad/s breaks its "
                     r"velocity limit", msg), msg


def test_gentler_corners_are_reported(arm: ArmModel) -> None:
    p = plan_pour(TiltParams(2.0, 0.9, 3.0, 2.0, 0.9), CellGeometry(), arm=arm)
    _assert_within_limits(p)
    assert any("tilt corners rounded" in d for d in p.deviations)


def test_corner_limits_are_predicted_without_a_replan(arm: ArmModel) -> None:
    """The bench's default pour needs gentler corners (left_w2 would pass its acceleration
    and jerk limits): the prediction from the knots finds them in one pass, no gentler than
    the replanning fallback would, and the tracking joints end up close to (not far below)
    their limits."""
    params = TiltParams(2.0, 0.9, 3.0, 2.0, 0.9)
    predicted = plan_pour(params, CellGeometry(), arm=arm)
    replanned = plan_pour(params, CellGeometry(), arm=arm, predict_corners=False)
    assert predicted.timings_s["replans"] == 0
    assert replanned.timings_s["replans"] >= 1
    assert replanned.timings_s["corner_scale"] <= predicted.timings_s["corner_scale"] < 1.0
    for p in (predicted, replanned):
        _assert_within_limits(p)
        assert p.max_spout_error_m <= 1e-3
        assert p.max_tilt_error_rad <= math.radians(0.5)
    trk = predicted.tracking
    lim = predicted.limits
    peak = max(float(np.max(np.abs(predicted.qdd[trk]) / lim.acceleration_rad_s2)),
               float(np.max(np.abs(predicted.jerk[trk[1:] & trk[:-1]]) / lim.jerk_rad_s3)))
    assert 0.95 <= peak <= 1.0


def test_home_outside_limits_raises(arm: ArmModel) -> None:
    cell = CellGeometry(home_q_rad=(0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0))
    with pytest.raises(InfeasiblePour, match=r"left_e1 = -1 rad is outside"):
        plan_pour(DEFAULT, cell, arm=arm)


def test_exports_and_digest(plan: PourPlan, tmp_path: Path) -> None:
    data = json.loads(plan.to_json(tmp_path / "p.json").read_text())
    assert data["digest"] == plan.digest()
    assert np.array_equal(np.array(data["q"]), plan.q)
    rows = (plan.to_csv(tmp_path / "p.csv")).read_text().splitlines()
    assert len(rows) == plan.t.shape[0] + 1
    assert rows[0].startswith("t_s,q_left_s0")
    other = dataclasses.replace(plan, q=plan.q + 1e-12)
    assert other.digest() != plan.digest()


def test_cli_plan_writes_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell = tmp_path / "cell.toml"
    cell.write_text(CellGeometry().to_toml())
    rc = main(["plan", "--t-f", "1.0", "--rate-f", "0.8", "--t-s", "1.0", "--t-r", "1.0",
               "--rate-r", "0.8", "--geometry", str(cell), "--out", str(tmp_path / "out")])
    assert rc == 0
    for name in ("plan.json", "plan.csv", "plan.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    out = capsys.readouterr().out
    assert "peak velocity / limit" in out
    assert "tracking error" in out


def test_cli_plan_reports_bad_params(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:  # a usage error, before anything is planned
        main(["plan", "--rate-f", "nan", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "argument --rate-f: 'nan' is not finite" in capsys.readouterr().err
    assert issubclass(InfeasiblePour, PlanningError)
