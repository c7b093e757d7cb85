"""Cell geometry (TOML, validation) and the tilt profile."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trajectories.cell import CellGeometry
from trajectories.errors import CellConfigError, InvalidTiltParams
from trajectories.tilt import TILT_PARAM_BOUNDS, TILT_PARAM_NAMES, TiltParams, tilt_profile


def test_cell_toml_round_trip(tmp_path: Path) -> None:
    cell = CellGeometry(cup_circle_radius_m=0.1, turntable_speed_rad_s=-0.2)
    path = tmp_path / "cell.toml"
    path.write_text(cell.to_toml())
    assert CellGeometry.from_toml(path) == cell


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("cup_circle_radius_m = -0.1", "cup_circle_radius_m must be > 0, got -0.1"),
        ("turntable_speed_rad_s = nan", "turntable_speed_rad_s must be finite, got nan"),
        ("cup_radius = 0.1", "unknown field(s) ['cup_radius']"),
        ("home_q_rad = [0.0, 1.0]", "home_q_rad must be a list of 7 numbers"),
        ("spout_back_offset_m = 0.05", "spout_back_offset_m must be in [0, cup_opening"),
        ("[bottle]\nneck_length_m = 0.5", "bottle.neck_length_m (0.5) must be < height_m"),
        ("[bottle]\nfill = 1", "bottle: unknown field(s) ['fill']"),
        ("cup_circle_radius_m = ", "not valid TOML"),
    ],
)
def test_cell_errors_name_field_and_value(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "cell.toml"
    path.write_text(text + "\n")
    with pytest.raises(CellConfigError) as exc:
        CellGeometry.from_toml(path)
    assert needle in str(exc.value)
    assert str(path) in str(exc.value)


def test_desired_spout_follows_the_turntable() -> None:
    cell = CellGeometry()
    t = np.linspace(0.0, 10.0, 101)
    cup = cell.cup_in_world(t)
    centre = np.array(cell.turntable_centre_in_world_m)
    r = np.linalg.norm(cup[:, :2] - centre[:2], axis=1)
    np.testing.assert_allclose(r, cell.cup_circle_radius_m)
    ang = np.unwrap(np.arctan2(cup[:, 1] - centre[1], cup[:, 0] - centre[0]))
    np.testing.assert_allclose(np.diff(ang), cell.turntable_speed_rad_s * np.diff(t))
    spout = cell.desired_spout_in_world(t)
    np.testing.assert_allclose(spout - cup, np.broadcast_to(
        cell.spout_offset_from_cup_in_world(), cup.shape), atol=1e-12)
    # velocity is the derivative of position
    h = 1e-6
    np.testing.assert_allclose(cell.cup_velocity_in_world(t),
                               (cell.cup_in_world(t + h) - cell.cup_in_world(t - h)) / (2 * h),
                               atol=1e-8)


def test_bottle_rotation_tilts_axis_towards_pour_direction() -> None:
    cell = CellGeometry()
    th = np.linspace(-0.5, 2.5, 13)
    R = cell.bottle_rotation_in_world(th)
    d = cell.pour_direction_in_world
    np.testing.assert_allclose(R[:, :, 2] @ d, np.sin(th), atol=1e-12)
    np.testing.assert_allclose(R[:, 2, 2], np.cos(th), atol=1e-12)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ((-1.0, 0.5, 1.0, 1.0, 0.5), "t_f_s must not be negative, got -1.0"),
        ((1.0, math.nan, 1.0, 1.0, 0.5), "rate_f_rad_s must be finite, got nan"),
        ((1.0, 0.5, 1.0, 1.0, 5.0), "rate_r_rad_s = 5.0 is outside its range"),
        ((1.0, 0.5, 9.0, 1.0, 0.5), "t_s_s = 9.0 is outside its range"),
    ],
)
def test_invalid_tilt_params_raise(values: tuple[float, ...], needle: str) -> None:
    with pytest.raises(InvalidTiltParams, match=None) as exc:
        TiltParams(*values)
    assert needle in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_tilt_params_array_round_trip() -> None:
    x = TILT_PARAM_BOUNDS.mean(axis=1)
    assert np.array_equal(TiltParams.from_array(x).to_array(), x)
    assert TILT_PARAM_BOUNDS.shape == (5, 2)
    assert len(TILT_PARAM_NAMES) == 5
    with pytest.raises(InvalidTiltParams):
        TiltParams.from_array(x[:4])


def _profile(p: TiltParams, accel: float = 5.0, jerk: float = 50.0):  # type: ignore[no-untyped-def]
    return tilt_profile(p, start_tilt_rad=0.5, max_tilt_rad=2.5, min_tilt_rad=0.0,
                        track_before_s=0.3, track_after_s=0.3, tilt_accel_rad_s2=accel,
                        tilt_jerk_rad_s3=jerk)


unit = st.floats(0.0, 1.0)


@settings(max_examples=40, deadline=None)
@given(u=st.tuples(unit, unit, unit, unit, unit))
def test_tilt_profile_rates_and_durations_match_the_params(u: tuple[float, ...]) -> None:
    lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
    p = TiltParams.from_array(lo + np.array(u) * (hi - lo))
    prof = _profile(p)
    pt = prof.phase_times_s
    assert pt["tilt_start"] == pytest.approx(0.3)
    assert pt["reverse_start"] == pytest.approx(0.3 + p.t_f_s + p.t_s_s)
    # mid-forward: the rate is the learner's; after the forward corner, the angle is exact
    rate = prof.evaluate(np.array([0.3 + p.t_f_s / 2]))[1]
    assert rate[0] == pytest.approx(p.rate_f_rad_s, abs=1e-9)
    peak = min(0.5 + p.rate_f_rad_s * p.t_f_s, 2.5)
    assert prof.peak_tilt_rad == pytest.approx(peak)
    th_steady = prof.evaluate(np.array([(pt["forward_end"] + pt["reverse_start"]) / 2]))[0]
    assert th_steady[0] == pytest.approx(peak, abs=1e-9)
    end = max(peak - p.rate_r_rad_s * p.t_r_s, 0.0)
    assert prof.evaluate(np.array([prof.duration_s]))[0][0] == pytest.approx(end, abs=1e-9)
    if end > 0.0:  # not clamped: reverse ends where the learner said
        assert pt["reverse_end"] == pytest.approx(pt["reverse_start"] + p.t_r_s)
        assert not prof.deviations
    else:
        assert any("min_tilt_rad" in d for d in prof.deviations)
    tau = np.linspace(0, prof.duration_s, 2001)
    _, rate_all, acc_all, jerk_all = prof.evaluate(tau)
    assert np.max(np.abs(acc_all)) <= 5.0 + 1e-9
    assert np.max(np.abs(jerk_all)) <= 50.0 + 1e-9
    assert np.max(rate_all) <= p.rate_f_rad_s + 1e-9
    assert np.min(rate_all) >= -p.rate_r_rad_s - 1e-9


def test_tilt_profile_reports_lengthened_segments_under_low_limits() -> None:
    p = TiltParams(0.3, 1.0, 0.3, 0.3, 1.0)
    prof = _profile(p, accel=1.0, jerk=5.0)
    assert any("forward tilt lengthened" in d for d in prof.deviations)
    # the peak angle is kept even though the segment is longer
    assert prof.peak_tilt_rad == pytest.approx(0.8)
    th = prof.evaluate(np.array([prof.phase_times_s["reverse_start"] - 1e-3]))[0]
    assert th[0] <= 0.8 + 1e-9
