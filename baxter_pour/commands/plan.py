"""``baxter-pour plan``: plan one pour from five tilt parameters; write JSON, CSV, a plot."""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from baxter_pour.options import (
    add_geometry_argument,
    add_tilt_arguments,
    geometry_from_args,
    tilt_from_args,
)

if TYPE_CHECKING:
    from trajectories.plan import PourPlan

log = logging.getLogger(__name__)

#: ``plan``'s default tilt (s, rad/s, s, s, rad/s).
PLAN_DEFAULT_TILT = (1.0, 0.8, 1.0, 1.0, 0.8)


def register(subparsers: Any) -> None:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "plan", help="plan a pour: tilt parameters → Baxter joint trajectory (JSON, CSV, PNG)"
    )
    add_tilt_arguments(parser, defaults=PLAN_DEFAULT_TILT)
    add_geometry_argument(parser)
    parser.add_argument("--rate-hz", type=float, default=100.0, help="sample rate, Hz")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    params = TiltParams(*tilt_from_args(args))
    cell = geometry_from_args(args)
    plan = plan_pour(params, cell, rate_hz=args.rate_hz)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    plan.to_json(out / "plan.json")
    plan.to_csv(out / "plan.csv")
    plot_plan(plan, out / "plan.png")
    print(f"pour planned: {plan.duration_s:.2f} s, {plan.t.shape[0]} samples at "
          f"{plan.rate_hz:g} Hz, digest {plan.digest()[:16]}")
    for name, (a, b) in plan.phases_s.items():
        print(f"  {name:<13} {a:6.2f} … {b:6.2f} s")
    print("  peak velocity / limit: " + ", ".join(
        f"{n.removeprefix('left_')} {f:.0%}" for n, f in plan.peak_velocity_fraction().items()))
    print(f"  tracking error while pouring: spout {plan.max_spout_error_m * 1e3:.2g} mm, "
          f"tilt {math.degrees(plan.max_tilt_error_rad):.2g}°")
    for dev in plan.deviations:
        log.info("plan deviates from the requested tilt: %s", dev)
        print(f"  deviation: {dev}")
    print(f"wrote {out / 'plan.json'}, {out / 'plan.csv'}, {out / 'plan.png'}")
    return 0


def plot_plan(plan: PourPlan, path: Path) -> None:
    """Joint angles and velocities against their limits, tilt, spout-to-cup distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    lim = plan.limits
    fig, axes = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    span = lim.upper_rad - lim.lower_rad
    for j, name in enumerate(plan.joint_names):
        axes[0].plot(plan.t, (plan.q[:, j] - lim.lower_rad[j]) / span[j], label=name)
        axes[1].plot(plan.t, plan.qd[:, j] / lim.velocity_rad_s[j], label=name)
    axes[0].set_ylabel("position, fraction of range")
    axes[0].axhline(0, color="k", lw=0.8)
    axes[0].axhline(1, color="k", lw=0.8)
    axes[0].legend(ncol=4, fontsize=8)
    axes[1].set_ylabel("velocity / limit")
    axes[1].axhline(-1, color="k", lw=0.8)
    axes[1].axhline(1, color="k", lw=0.8)
    axes[2].plot(plan.t, np.degrees(plan.tilt), label="tilt (FK)")
    axes[2].plot(plan.t, np.degrees(plan.tilt_desired), "--", label="tilt (desired)")
    axes[2].set_ylabel("bottle tilt, °")
    axes[2].legend(fontsize=8)
    dist = np.linalg.norm(plan.spout_in_world - plan.cup_in_world, axis=1)
    axes[3].plot(plan.t, dist * 1e3)
    axes[3].set_ylabel("spout to cup centre, mm")
    axes[3].set_xlabel("t, s")
    for ax in axes:
        for name, (a, _b) in plan.phases_s.items():
            ax.axvline(a, color="0.8", lw=0.6)
            if ax is axes[0]:
                ax.text(a, 1.02, name, fontsize=7, rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
