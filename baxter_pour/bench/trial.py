"""``baxter-pour bench trial``: the overhead of a trial through the Zenoh trial service
over the same simulated pour run directly with ``PourSim.run``, in the same process.

Direct: ``plan_pour`` + ``PourSim.run`` on an open sim (opening it is not counted).
Service: the round trip of a ``TrialRequest`` to an embedded simulated cell (reset of the
sim for the next pour, planning, checks, tare through CAN, streaming in sim time, settling,
both Zenoh hops). The two alternate, so that the machine's load hits both alike.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
import uuid
from typing import Any, cast

from tqdm import tqdm

__all__ = ["measure", "register"]

#: A pour of about 270 g in the default cell (forward 1.88 s at 0.97 rad/s).
DEFAULT_TILT = (1.88, 0.97, 0.34, 1.77, 0.98)


def measure(tilt: tuple[float, ...] = DEFAULT_TILT, repeats: int = 5) -> dict[str, Any]:
    from baxter_pour.campaign import embedded_sim_cell
    from sim.config import ScaleConfig, config_from_cell
    from sim.pour import PourSim
    from trajectories.cell import CellGeometry
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    cell = CellGeometry()
    cfg = dataclasses.replace(config_from_cell(cell), scale=ScaleConfig(interface=None))
    params = TiltParams.from_array(tilt)
    direct_s: list[float] = []
    service_s: list[float] = []
    grams: dict[str, list[float]] = {"direct": [], "service": []}
    with embedded_sim_cell("bench") as runner:
        for k in tqdm(range(repeats), desc="bench trial", unit="pair", leave=False):
            with PourSim(cfg, seed=k) as sim:
                t0 = time.perf_counter()
                plan = plan_pour(params, cell)
                outcome = sim.run(cast(Any, plan))
                direct_s.append(time.perf_counter() - t0)
            grams["direct"].append(outcome.cup_g)
            t0 = time.perf_counter()
            out = runner.run(uuid.uuid4().hex, tilt, 0.0, {"role": "bench"})
            service_s.append(time.perf_counter() - t0)
            if not out.ok or out.measured_g is None:
                raise RuntimeError(f"bench trial failed: {out.status.value}: {out.reason}")
            grams["service"].append(out.measured_g)
    d, s = statistics.median(direct_s), statistics.median(service_s)
    return {"tilt": list(tilt), "repeats": repeats, "direct_s": direct_s,
            "service_s": service_s, "direct_median_s": d, "service_median_s": s,
            "ratio": s / d, "grams": grams}


def run(args: argparse.Namespace) -> int:
    tilt = tuple(float(v) for v in args.tilt.split(","))
    r = measure(tilt, args.repeats)
    print(f"pour {r['tilt']} x {r['repeats']} (alternating):")
    print(f"  PourSim.run directly (plan + run):  median {r['direct_median_s'] * 1e3:7.1f} ms  "
          f"(cup {statistics.median(r['grams']['direct']):.1f} g)")
    print(f"  trial through the Zenoh service:    median {r['service_median_s'] * 1e3:7.1f} ms  "
          f"(measured {statistics.median(r['grams']['service']):.1f} g)")
    print(f"  ratio service / direct: {r['ratio']:.3f}  (overhead {100 * (r['ratio'] - 1):+.1f} %)")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "trial", help="trial overhead: the Zenoh trial service vs PourSim.run directly")
    p.add_argument("--tilt", default=",".join(str(v) for v in DEFAULT_TILT),
                   help="t_f_s,rate_f_rad_s,t_s_s,t_r_s,rate_r_rad_s (default a ~270 g pour)")
    p.add_argument("--repeats", type=int, default=5, help="pairs of pours (default 5)")
    p.set_defaults(func=run)
