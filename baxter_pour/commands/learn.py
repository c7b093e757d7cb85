"""``baxter-pour learn`` (the main job: a library, then the learner, until a pour lands
within tolerance of the target) and ``baxter-pour campaign`` (the paper's Fig. 2 / Fig. 3)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from baxter_pour.campaign import (
    ensure_library,
    fig2_targets,
    format_table,
    run_fig2,
    run_fig3,
    run_search,
    write_report,
)
from baxter_pour.commands import common
from baxter_pour.errors import CampaignError
from baxter_pour.progress import note
from baxter_pour.store import TrialStore
from trajectories.tilt import TILT_PARAM_NAMES

log = logging.getLogger(__name__)

__all__ = ["register"]


def run_learn(args: argparse.Namespace) -> int:
    if not args.tol > 0:
        raise CampaignError(f"--tol must be > 0 g, got {args.tol}")
    campaign = args.campaign_name or f"learn-{args.method}"
    with TrialStore(args.store) as store, common.runner(args, "learn") as runner:
        if store.recovered:
            log.warning("store: %d interrupted trial(s) from a killed run marked "
                        "interrupted (not used)", len(store.recovered))
        lib = ensure_library(store, runner, common.library_config(args), campaign=campaign)
        search = f"{args.method}/tol={args.tol:g}/target={args.target:.1f}"
        note(f"learning target {args.target:g} g ± {args.tol:g} g with {args.method} "
             f"(cell {runner.cell}, store {args.store})")
        s = run_search(store, runner, lib.X, lib.y, target_g=args.target, tol_g=args.tol,
                       method=args.method, campaign=campaign, search=search,
                       max_pours=args.max_pours)
    row = {"target_g": s.target_g, "tol_g": s.tol_g, "method": s.method,
           "library": s.library_size, "pours": s.pours, "hit": s.success,
           "best_g": s.best_g if s.best_g is not None else float("nan"),
           "error_g": (s.best_g - s.target_g) if s.best_g is not None else float("nan")}
    print()
    print(format_table([row], list(row)))
    if s.best_params is not None:
        print("best parameters: " + ", ".join(
            f"{n} = {v:.4f}" for n, v in zip(TILT_PARAM_NAMES, s.best_params, strict=True)))
    if not s.success:
        print(f"no pour within tolerance: {s.reason}")
        return 1
    return 0


def run_campaign(args: argparse.Namespace) -> int:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in ("local", "gpr"):
            raise CampaignError(f"--methods: unknown method {m!r}; use local and/or gpr")
    targets = fig2_targets(args.targets, args.low, args.high)
    campaign = args.campaign_name or f"{args.protocol}"
    out = Path(args.out)
    with TrialStore(args.store) as store, common.runner(args, "campaign") as runner:
        if args.protocol == "fig2":
            tols = [float(t) for t in args.tols.split(",")]
            report = run_fig2(store, runner, common.library_config(args), campaign=campaign,
                              methods=methods, tols_g=tols, targets_g=targets,
                              max_pours=args.max_pours)
        else:
            report = run_fig3(store, runner, common.library_config(args), campaign=campaign,
                              methods=methods, tol_g=args.tol, targets_g=targets,
                              repeats=args.repeats, max_pours=args.max_pours)
    report["store"] = args.store
    rows = report["summary"]
    if args.protocol == "fig2":
        by = {(r["method"], r["tol_g"]): r for r in rows}
        for r in rows:
            g = by.get(("gpr", r["tol_g"]))
            r["vs_gpr"] = (r["mean_pours"] / g["mean_pours"]
                           if g and g["mean_pours"] > 0 and r["method"] != "gpr" else float("nan"))
        cols = ["method", "tol_g", "targets", "hits", "mean_pours", "max_pours", "vs_gpr"]
    else:
        cols = ["method", "tol_g", "library_from", "library_to", "targets", "hits",
                "mean_pours"]
    paths = write_report(report, out)
    print()
    print(f"{args.protocol}: library of {report['library_kept']} pours "
          f"({report['library_drawn']} drawn), {len(targets)} targets "
          f"{targets[0]:.0f}-{targets[-1]:.0f} g")
    print(format_table(rows, cols))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "learn", help="learn the pour of a target mass (the main job)",
        description="Pour until the scale reads within --tol grams of --target: an initial "
                    "random library if the store has none, then the learner. Without --cell "
                    "a simulated cell runs in this process behind a loopback Zenoh session.")
    p.add_argument("--target", type=float, required=True, help="target mass, grams")
    p.add_argument("--tol", type=float, default=20.0, help="success tolerance, grams "
                                                         "(default 20)")
    p.add_argument("--method", choices=("local", "gpr"), default="local",
                   help="local models (the paper's) or the greedy GPR baseline")
    p.add_argument("--max-pours", type=int, default=20,
                   help="give up after this many learner pours (default 20)")
    common.add_runner_args(p)
    common.add_library_args(p, pours=40, keep=None)
    p.set_defaults(func=run_learn)

    p = subparsers.add_parser(
        "campaign", help="reproduce the paper's Baxter experiments (Fig. 2 / Fig. 3)",
        description="fig2: 12 targets over 100-400 g at tolerances 10/20/30 g, each from the "
                    "same initial library. fig3: the targets in turn at 20 g, every earlier "
                    "pour kept. Writes a JSON report and a PNG plot to --out.")
    p.add_argument("--protocol", choices=("fig2", "fig3"), required=True)
    p.add_argument("--methods", default="local,gpr",
                   help="comma-separated: local, gpr (default local,gpr)")
    p.add_argument("--tols", default="10,20,30", help="fig2 tolerances, grams (default 10,20,30)")
    p.add_argument("--tol", type=float, default=20.0, help="fig3 tolerance, grams (default 20)")
    p.add_argument("--targets", type=int, default=12, help="number of targets (default 12)")
    p.add_argument("--low", type=float, default=100.0, help="lowest target, grams (default 100)")
    p.add_argument("--high", type=float, default=400.0, help="highest target, grams "
                                                            "(default 400)")
    p.add_argument("--repeats", type=int, default=2, help="fig3 repeats (default 2)")
    p.add_argument("--max-pours", type=int, default=20,
                   help="per target, give up after this many pours (default 20)")
    p.add_argument("--out", default="out/campaign", help="report directory (default "
                                                         "out/campaign)")
    common.add_runner_args(p)
    common.add_library_args(p, pours=40, keep=37)
    p.set_defaults(func=run_campaign)
