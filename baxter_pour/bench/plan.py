"""``baxter-pour bench plan``: time to plan a default pour, IK and timing separately.

The ratio compares the IK of the tracking phase (exact warm-started knots, interpolation,
one batched polish at every sample) against a baseline run in the same process: a full
damped-least-squares solve (:func:`trajectories.ik.solve_ik`) at every output sample,
warm-started from the previous sample.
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


def run(args: argparse.Namespace) -> int:
    from trajectories.cell import CellGeometry
    from trajectories.ik import solve_ik
    from trajectories.plan import plan_pour
    from trajectories.robot import load_arm
    from trajectories.tilt import TiltParams

    cell = CellGeometry()
    arm = load_arm(cell.bottle)
    params = TiltParams(*args.params)
    plan = plan_pour(params, cell, arm=arm, rate_hz=args.rate_hz)  # warm-up
    ik, timing, total = [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        plan = plan_pour(params, cell, arm=arm, rate_hz=args.rate_hz)
        total.append(time.perf_counter() - t0)
        ik.append(plan.timings_s["ik_s"])
        timing.append(plan.timings_s["timing_s"])
    # Baseline: a full solve at every tracking sample, warm-started from the previous one.
    idx = np.flatnonzero(plan.tracking)
    R_des = cell.bottle_rotation_in_world(plan.tilt_desired[idx])
    p_des = plan.spout_desired_in_world[idx]
    base = []
    for _ in range(max(3, args.repeats // 10)):
        t0 = time.perf_counter()
        q = plan.q[idx[0]]
        for i in range(len(idx)):
            q = solve_ik(arm, R_des[i], p_des[i], q).q
        base.append(time.perf_counter() - t0)

    def ms(x: list[float], pct: float) -> float:
        return float(np.percentile(x, pct) * 1e3)

    print(f"plan: {plan.duration_s:.2f} s pour, {plan.t.shape[0]} samples at "
          f"{args.rate_hz:g} Hz ({int(plan.tracking.sum())} tracking), {args.repeats} runs")
    print(f"  IK      median {ms(ik, 50):7.2f} ms   p95 {ms(ik, 95):7.2f} ms")
    print(f"  timing  median {ms(timing, 50):7.2f} ms   p95 {ms(timing, 95):7.2f} ms")
    print(f"  total   median {ms(total, 50):7.2f} ms   p95 {ms(total, 95):7.2f} ms")
    print(f"  baseline IK (full solve per sample) median {ms(base, 50):7.2f} ms: "
          f"fast path {ms(base, 50) / ms(ik, 50):.1f}x faster")
    print(f"  accuracy: spout {plan.max_spout_error_m * 1e3:.2g} mm, "
          f"tilt {np.degrees(plan.max_tilt_error_rad):.2g}°")
    return 0
