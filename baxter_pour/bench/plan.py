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
import logging
import time
from typing import Any

import numpy as np

from baxter_pour.bench import add_pour_bench, record
from baxter_pour.options import Tilt5, tilt_from_args

log = logging.getLogger(__name__)


#: The bench's pour: about 10 s (s, rad/s, s, s, rad/s).
DEFAULT_TILT: Tilt5 = (2.0, 0.9, 3.0, 2.0, 0.9)


#: ``--help``'s description.
DESCRIPTION = (
    "Times plan_pour on one pour (by default the ~10 s pour of the tilt "
    "defaults below): IK and timing separately, the planner as shipped "
    "against the replanning baseline, interleaved in one process.")


def register(subparsers: Any) -> None:
    parser = add_pour_bench(
        subparsers, "plan", help="median/p95 time to plan a default pour",
        description=DESCRIPTION, tilt=DEFAULT_TILT, repeats=(50, "plans per policy"), func=run)
    parser.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ",
                        help="trajectory sample rate, Hz")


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
    tilt = tilt_from_args(args)
    params = TiltParams(*tilt)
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

    policies: dict[str, Any] = {}
    for predict, name in ((True, "predicted"), (False, "replan")):
        p = plans[predict]
        policies[name] = {
            "corner_scale": p.timings_s["corner_scale"],
            "replans": int(p.timings_s["replans"]),
            **{f"{key}_ms_{stat}": _ms(figures[predict][key], pct)
               for key in ("ik", "timing", "total") for stat, pct in (("median", 50),
                                                                       ("p95", 95))},
        }
    full_ms = _ms(full, 50)
    result = {
        "params": list(tilt), "rate_hz": args.rate_hz, "repeats": args.repeats,
        "plan_duration_s": plan.duration_s, "samples": int(plan.t.shape[0]),
        "tracking_samples": int(plan.tracking.sum()),
        "policies": policies,
        "ratio_total": policies["replan"]["total_ms_median"]
        / policies["predicted"]["total_ms_median"],
        "ratio_ik": policies["replan"]["ik_ms_median"] / policies["predicted"]["ik_ms_median"],
        "full_solve_ik_ms_median": full_ms,
        "full_solve_repeats": len(full),
        "full_solve_ratio": full_ms / policies["predicted"]["ik_ms_median"],
        "max_spout_error_mm": plan.max_spout_error_m * 1e3,
        "max_tilt_error_deg": float(np.degrees(plan.max_tilt_error_rad)),
        "deviations": [str(d) for d in plan.deviations],
    }
    _print(result)
    print(f"wrote {record.write(args, result)}")
    return 0


def _print(r: dict[str, Any]) -> None:
    print(f"plan: {r['plan_duration_s']:.2f} s pour, {r['samples']} samples at "
          f"{r['rate_hz']:g} Hz ({r['tracking_samples']} tracking), {r['repeats']} runs "
          f"per policy, interleaved")
    for name, label in (("predicted", "predicted corners"), ("replan", "baseline: replan")):
        p = r["policies"][name]
        print(f" {label} (corner scale {p['corner_scale']:.3f}, {p['replans']} replans)")
        for key in ("ik", "timing", "total"):
            print(f"  {key:7s} median {p[key + '_ms_median']:7.2f} ms   "
                  f"p95 {p[key + '_ms_p95']:7.2f} ms")
    print(f"  ratio baseline/predicted: total {r['ratio_total']:.2f}x, IK {r['ratio_ik']:.2f}x")
    print(f"  full solve per sample (IK only) median {r['full_solve_ik_ms_median']:7.2f} ms: "
          f"{r['full_solve_ratio']:.1f}x the planner's IK")
    print(f"  accuracy (pour phase): spout {r['max_spout_error_mm']:.2g} mm, "
          f"tilt {r['max_tilt_error_deg']:.2g}°; limits checked on every sample")
    for d in r["deviations"]:
        print(f"  deviation: {d}")
