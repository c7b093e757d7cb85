"""``baxter-pour bench plan``: time to plan a default pour, IK and timing separately.

Two policies run interleaved in the same process (so that load from other jobs on the
machine hits both alike): the planner as shipped, which predicts the feasible tilt-corner
limits from the knot solutions before the per-sample IK, and the baseline that plans with
the full corner limits and replans with gentler corners after a violation
(``predict_corners=False``). A second, slower baseline is a full damped-least-squares
solve (:func:`trajectories.ik.solve_ik`) at every output sample, warm-started from the
previous one.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("plan", help="median/p95 time to plan a default pour")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--params", type=float, nargs=5,
                        default=[2.0, 0.9, 3.0, 2.0, 0.9],
                        metavar=("T_F", "RATE_F", "T_S", "T_R", "RATE_R"),
                        help="tilt parameters (default: a pour of about 10 s)")
    parser.set_defaults(func=run)


def _ms(x: list[float], pct: float) -> float:
    return float(np.percentile(x, pct) * 1e3)


def run(args: argparse.Namespace) -> int:
    from trajectories.cell import CellGeometry
    from trajectories.ik import solve_ik
    from trajectories.plan import plan_pour
    from trajectories.robot import load_arm
    from trajectories.tilt import TiltParams

    cell = CellGeometry()
    arm = load_arm(cell.bottle)
    params = TiltParams(*args.params)
    figures: dict[bool, dict[str, list[float]]] = {
        p: {"ik": [], "timing": [], "total": []} for p in (True, False)
    }
    plans = {}
    for predict in (True, False):  # warm-up
        plans[predict] = plan_pour(params, cell, arm=arm, rate_hz=args.rate_hz,
                                   predict_corners=predict)
    for _ in range(args.repeats):
        for predict in (True, False):
            t0 = time.perf_counter()
            plan = plan_pour(params, cell, arm=arm, rate_hz=args.rate_hz,
                             predict_corners=predict)
            f = figures[predict]
            f["total"].append(time.perf_counter() - t0)
            f["ik"].append(plan.timings_s["ik_s"])
            f["timing"].append(plan.timings_s["timing_s"])
    plan = plans[True]
    # Second baseline: a full solve at every tracking sample, warm-started.
    idx = np.flatnonzero(plan.tracking)
    R_des = cell.bottle_rotation_in_world(plan.tilt_desired[idx])
    p_des = plan.spout_desired_in_world[idx]
    full = []
    for _ in range(max(3, args.repeats // 10)):
        t0 = time.perf_counter()
        q = plan.q[idx[0]]
        for i in range(len(idx)):
            q = solve_ik(arm, R_des[i], p_des[i], q).q
        full.append(time.perf_counter() - t0)

    print(f"plan: {plan.duration_s:.2f} s pour, {plan.t.shape[0]} samples at "
          f"{args.rate_hz:g} Hz ({int(plan.tracking.sum())} tracking), {args.repeats} runs "
          f"per policy, interleaved")
    for predict, label in ((True, "predicted corners"), (False, "baseline: replan")):
        p = plans[predict]
        print(f" {label} (corner scale {p.timings_s['corner_scale']:.3f}, "
              f"{p.timings_s['replans']:.0f} replans)")
        for key in ("ik", "timing", "total"):
            x = figures[predict][key]
            print(f"  {key:7s} median {_ms(x, 50):7.2f} ms   p95 {_ms(x, 95):7.2f} ms")
    ratio = _ms(figures[False]["total"], 50) / _ms(figures[True]["total"], 50)
    ratio_ik = _ms(figures[False]["ik"], 50) / _ms(figures[True]["ik"], 50)
    print(f"  ratio baseline/predicted: total {ratio:.2f}x, IK {ratio_ik:.2f}x")
    print(f"  full solve per sample (IK only) median {_ms(full, 50):7.2f} ms: "
          f"{_ms(full, 50) / _ms(figures[True]['ik'], 50):.1f}x the planner's IK")
    print(f"  accuracy (pour phase): spout {plan.max_spout_error_m * 1e3:.2g} mm, "
          f"tilt {np.degrees(plan.max_tilt_error_rad):.2g}°; limits checked on every sample")
    for d in plan.deviations:
        print(f"  deviation: {d}")
    return 0
