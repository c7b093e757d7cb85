"""The README's snippet, with the default cell on both sides, pours into the cup; a plan
made for another cell is refused, naming both cells' digests."""

from __future__ import annotations

import dataclasses

import pytest

from sim import PourSim, SimConfig
from sim.errors import GeometryMismatch, SimError
from trajectories.cell import CellGeometry
from trajectories.plan import plan_pour
from trajectories.tilt import TiltParams

_PARAMS = TiltParams(1.5, 0.6, 2.0, 1.5, 0.6)


def test_the_readme_snippet_pours_into_the_cup() -> None:
    plan = plan_pour(_PARAMS)
    with PourSim(SimConfig(), seed=0) as sim:
        outcome = sim.run(plan)
    assert outcome.cup_g > 50.0
    assert outcome.spilled_g < 0.25 * outcome.cup_true_g


def test_the_sim_default_is_the_planner_default_cell() -> None:
    cfg = SimConfig()
    cell = CellGeometry()
    assert cfg.geometry == cell
    assert cfg.cell.turntable_centre_m == cell.turntable_centre_in_world_m
    assert cfg.cell.cup_inner_radius_m == cell.cup_opening_radius_m
    assert cfg.bottle.body_radius_m == cell.bottle.radius_m
    assert cfg.initial_q_rad == cell.home_q_rad
    assert cfg.fill_g == cell.bottle.fill_mass_kg * 1000.0
    assert SimConfig.for_cell(cell) == cfg
    other = dataclasses.replace(cell, turntable_speed_rad_s=-0.2)
    moved = SimConfig.for_cell(other, cfg)
    assert moved.cell.angular_speed_rad_s == -0.2
    assert moved.geometry_digest == other.digest() != cfg.geometry_digest


def test_the_geometry_digest_is_stable_and_covers_every_field() -> None:
    a, b = CellGeometry(), CellGeometry()
    assert a.digest() == b.digest()
    assert len(a.digest()) == 64
    assert dataclasses.replace(a, cup_rim_height_m=0.11).digest() != a.digest()
    bottle = dataclasses.replace(a.bottle, fill_mass_kg=0.3)
    assert dataclasses.replace(a, bottle=bottle).digest() != a.digest()


def test_a_plan_for_another_cell_is_refused_naming_both_digests() -> None:
    other = dataclasses.replace(CellGeometry(), turntable_phase_rad=0.4)
    plan = plan_pour(_PARAMS, other)
    assert plan.geometry_digest == other.digest()
    cfg = SimConfig()
    with PourSim(cfg, seed=0) as sim:
        t0 = sim.state().t_s
        with pytest.raises(GeometryMismatch) as info:
            sim.run(plan)
        assert sim.state().t_s == t0  # refused before anything moved
    assert isinstance(info.value, SimError)
    assert other.digest() in str(info.value)
    assert cfg.geometry_digest in str(info.value)
