"""``baxter-pour bench sim``: how fast the simulated cell runs a default pour.

Prints the real-time factor (sim seconds per wall second) and milliseconds per physics
step of a default pour at 2 g resolution, and the same pour with the liquid off (the
arm, turntable and scale only) as the in-process baseline, with their ratio. The pour is
planned by the project's planner (:func:`trajectories.plan.plan_pour`, default cell and
the bench's ~10 s tilt parameters) in a simulated cell built from the same
:class:`~trajectories.cell.CellGeometry` (:meth:`sim.config.SimConfig.for_cell`). Each
figure is the median of ``--repeats`` pours; one process, one core (MuJoCo and numpy
are single-threaded here; the wall time is what one core delivers).
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from dataclasses import replace
from typing import Any

from baxter_pour.bench import add_pour_bench, record
from baxter_pour.bench import plan as plan_bench
from baxter_pour.options import Tilt5, tilt_from_args

log = logging.getLogger(__name__)


def _time_pour(config: Any, plan: Any) -> tuple[float, float, int, Any]:
    from sim.pour import PourSim

    with PourSim(config, seed=0) as sim:
        t0_sim = sim.state().t_s
        start = time.perf_counter()
        outcome = sim.run(plan)
        wall = time.perf_counter() - start
        sim_s = sim.state().t_s - t0_sim
    steps = round(sim_s / config.timestep_s)
    return wall, sim_s, steps, outcome


#: The bench's default pour: the same ~10 s tilt parameters as ``bench plan``.
DEFAULT_PARAMS: Tilt5 = plan_bench.DEFAULT_TILT


def run_bench(repeats: int = 3, params: Tilt5 = DEFAULT_PARAMS) -> dict[str, float]:
    """The figures :func:`main` prints, as a dict."""
    from sim.config import LiquidConfig, ScaleConfig, SimConfig
    from trajectories.cell import CellGeometry
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    cell = CellGeometry()
    config = replace(SimConfig.for_cell(cell),
                     scale=ScaleConfig(interface="virtual", can_channel="bench-sim",
                                       autostart=True))  # frames out, as in a cell
    baseline = replace(config, liquid=LiquidConfig(enabled=False))
    plan = plan_pour(TiltParams(*params), cell)
    _time_pour(config, plan)  # warm-up: outflow tables, imports
    liquid = [_time_pour(config, plan) for _ in range(repeats)]
    dry = [_time_pour(baseline, plan) for _ in range(repeats)]
    wall = statistics.median(r[0] for r in liquid)
    wall_dry = statistics.median(r[0] for r in dry)
    sim_s, steps, outcome = liquid[0][1], liquid[0][2], liquid[0][3]
    return {
        "sim_s": sim_s,
        "steps": float(steps),
        "wall_s": wall,
        "rtf": sim_s / wall,
        "ms_per_step": wall / steps * 1000.0,
        "rtf_dry": dry[0][1] / wall_dry,
        "ms_per_step_dry": wall_dry / dry[0][2] * 1000.0,
        "ratio": wall / wall_dry,
        "cup_g": outcome.cup_g,
        "spilled_g": outcome.spilled_g,
        "particle_g": config.liquid.particle_mass_g,
        "plan_s": plan.duration_s,
    }


def _main(args: argparse.Namespace) -> int:
    tilt = tilt_from_args(args)
    r: dict[str, Any] = {**run_bench(args.repeats, tilt), "repeats": args.repeats,
                         "params": list(tilt)}
    print(f"default pour planned by plan_pour ({r['plan_s']:.2f} s plan + settling): "
          f"{r['sim_s']:.2f} s sim, {r['steps']:.0f} steps of 2 ms, "
          f"{r['particle_g']:g} g particles; cup {r['cup_g']:.1f} g, spilled "
          f"{r['spilled_g']:.1f} g (median of {args.repeats})")
    print(f"with liquid:  real-time factor {r['rtf']:.1f}x, {r['ms_per_step']:.3f} ms/step")
    print(f"liquid off:   real-time factor {r['rtf_dry']:.1f}x, "
          f"{r['ms_per_step_dry']:.3f} ms/step (baseline)")
    print(f"ratio with/without liquid (wall time): {r['ratio']:.2f}")
    print(f"wrote {record.write(args, r)}")
    return 0


#: ``--help``'s description.
DESCRIPTION = (
    "Real-time factor and ms per 2 ms physics step of one pour (by default "
    "the ~10 s pour of bench plan), with the liquid and with it off (the "
    "baseline); medians of --repeats pours in one process.")


def register(subparsers: Any) -> None:
    add_pour_bench(
        subparsers, "sim", help="real-time factor and ms/step of a default simulated pour",
        description=DESCRIPTION, tilt=DEFAULT_PARAMS, repeats=(3, "pours per figure (median)"),
        func=_main)
