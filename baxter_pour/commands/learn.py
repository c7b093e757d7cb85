"""``baxter-pour learn`` (the main job: a library, then the learner, until a pour lands
within tolerance of the target) and ``baxter-pour campaign`` (the paper's Fig. 2 / Fig. 3)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from baxter_pour.campaign import (
    DEFAULT_METHODS,
    METHODS,
    RULES,
    SUMMARY_COLUMNS,
    LibraryConfig,
    best_gpr_lines,
    check_cell_matches_library,
    check_library_size,
    ensure_library,
    fig2_targets,
    format_table,
    parse_methods,
    parse_seeds,
    parse_tols,
    run_fig2,
    run_fig3,
    run_search,
    warn_if_unreachable,
    write_report,
)
from baxter_pour.campaign.search import sweep_methods
from baxter_pour.commands import common
from baxter_pour.inputs import at_least, positive_grams
from baxter_pour.progress import note
from baxter_pour.store import TrialStore
from trajectories.tilt import TILT_PARAM_NAMES

log = logging.getLogger(__name__)

__all__ = ["register"]


def checked_library_config(args: argparse.Namespace) -> LibraryConfig:
    """The library options, checked before anything pours (exit 2 naming the value)."""
    check_library_size(args.library_pours, args.library_keep)
    return common.library_config(args)


def run_learn(args: argparse.Namespace) -> int:
    target_g = positive_grams("--target", args.target)
    tol_g = positive_grams("--tol", args.tol)
    at_least("--max-pours", args.max_pours, 1)
    library = checked_library_config(args)
    campaign = args.campaign_name or f"learn-{args.method}"
    with TrialStore(args.store) as store, common.runner(args, "learn", store) as runner:
        check_cell_matches_library(runner.info, store)
        if store.recovered:
            log.warning("store: %d interrupted trial(s) from a killed run marked "
                        "interrupted (not used)", len(store.recovered))
        lib = ensure_library(store, runner, library, campaign=campaign)
        warn_if_unreachable(target_g, lib.y)
        search = f"{args.method}/tol={tol_g:g}/target={target_g:.1f}"
        note(f"learning target {target_g:g} g ± {tol_g:g} g with {args.method} "
             f"(cell {runner.cell}, store {args.store})")
        s = run_search(store, runner, lib.X, lib.y, target_g=target_g, tol_g=tol_g,
                       method=args.method, campaign=campaign, search=search,
                       max_pours=args.max_pours, ids0=lib.trial_ids, bar=True)
    row = {"target_g": s.target_g, "tol_g": s.tol_g, "method": s.method,
           "library": s.library_size, "pours": s.pours, "hit": s.success,
           "best_g": s.best_g, "error_g": (s.best_g - s.target_g) if s.best_g is not None
           else None}
    print()
    print(format_table([row], list(row)))
    print(s.summary())
    if s.best_params is not None:
        print("best parameters: " + ", ".join(
            f"{n} = {v:.4f}" for n, v in zip(TILT_PARAM_NAMES, s.best_params, strict=True)))
    return 0 if s.success else 1


#: The fig3 bins' columns.
FIG3_COLUMNS = ("method", "tol_g", "library_from", "library_to", "targets", "hits",
                "mean_pours")


def run_campaign(args: argparse.Namespace) -> int:
    methods = parse_methods(args.methods)
    if args.sweep is not None:
        methods = sweep_methods(args.sweep, methods)
    targets = fig2_targets(args.targets, args.low, args.high)
    at_least("--max-pours", args.max_pours, 1)
    if args.protocol == "fig2":
        tols = parse_tols(args.tols)
    else:
        tol_g = positive_grams("--tol", args.tol)
        at_least("--repeats", args.repeats, 1)
    library = checked_library_config(args)
    seeds = parse_seeds(args.seeds, first=library.seed)
    campaign = args.campaign_name or f"{args.protocol}"
    out = Path(args.out)
    with TrialStore(args.store) as store, common.runner(args, "campaign", store) as runner:
        check_cell_matches_library(runner.info, store)
        if args.protocol == "fig2":
            report = run_fig2(store, runner, library, campaign=campaign,
                              methods=methods, tols_g=tols, targets_g=targets,
                              max_pours=args.max_pours, seeds=seeds, rule=args.rule)
        else:
            report = run_fig3(store, runner, library, campaign=campaign,
                              methods=methods, tol_g=tol_g, targets_g=targets,
                              repeats=args.repeats, max_pours=args.max_pours, seeds=seeds,
                              rule=args.rule)
    report["store"] = args.store
    paths = write_report(report, out)
    print()
    print(f"{args.protocol}: libraries of {report['library_kept']}+ pours (seeds "
          f"{', '.join(map(str, report['seeds']))}; the smallest drawn "
          f"{report['library_drawn']}), {len(targets)} targets "
          f"{targets[0]:.0f}-{targets[-1]:.0f} g, rule {args.rule} "
          "(mean pours with a 95 % Student-t interval over targets x seeds)")
    overall = report["summary"] if args.protocol == "fig2" else report["overall"]
    if args.protocol == "fig3":
        print(format_table(report["summary"], FIG3_COLUMNS))
    print(format_table(overall, SUMMARY_COLUMNS))
    for line in best_gpr_lines(overall):
        print(line)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "learn", help="learn the pour of a target mass (the main job)",
        description="Pour until the scale reads within --tol grams of --target: the cell's "
                    "random library (poured only where the store lacks it: any method reuses "
                    "it), then the learner. Without --cell a simulated cell runs in this "
                    "process behind a loopback Zenoh session.")
    p.add_argument("--target", type=float, required=True, help="target mass, grams")
    p.add_argument("--tol", type=float, default=20.0, help="success tolerance, grams "
                                                         "(default 20)")
    p.add_argument("--method", choices=METHODS, default="local",
                   help="local models (the paper's; local-noise: with the noise options, "
                        "sigma estimated from the pours) or a GP baseline: gpr (the paper's "
                        "greedy one), gpr-line (GP.jl's single-parameter moves), gpr-mean "
                        "(the GP mean to the target)")
    p.add_argument("--max-pours", type=int, default=20,
                   help="give up after this many learner pours (default 20)")
    common.add_runner_args(p)
    common.add_library_args(p, pours=40, keep=None)
    p.set_defaults(func=run_learn)

    p = subparsers.add_parser(
        "campaign", help="reproduce the paper's Baxter experiments (Fig. 2 / Fig. 3)",
        description="fig2: 12 targets over 100-400 g at tolerances 10/20/30 g, each from the "
                    "same initial library. fig3: the targets in turn at 20 g, every earlier "
                    "pour kept. --rule library (the paper's) counts a library pour within "
                    "tolerance as 0 pours; --rule new-pour only a new pour, and reports both "
                    "rules. --seeds: several libraries and noise streams, the same for every "
                    "method. Reports per rule, tolerance and method the mean pours with a "
                    "95 % Student-t interval over targets x seeds, the first-pour hit rate, "
                    "the one-shot limit and the ratio to the best GP baseline. Writes a JSON "
                    "report and a PNG plot to --out.")
    p.add_argument("--protocol", choices=("fig2", "fig3"), required=True)
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated, of {', '.join(METHODS)} (default "
                        f"{','.join(DEFAULT_METHODS)}: the report compares against the best GP "
                        "baseline)")
    p.add_argument("--sweep", default=None, metavar="KEY=V1,V2[;KEY2=W1,W2]",
                   help="variants of the local methods of --methods: one per combination "
                        "of the values, named e.g. local[step_error=0.1], each an option of "
                        "the local learner (a LocalModelLearner keyword or ModelOptions "
                        "field) set to that value; compared as more methods")
    p.add_argument("--rule", choices=RULES, default="library",
                   help="what reaches a target: library (the paper's: a library pour "
                        "within tolerance counts as 0 pours; the default) or new-pour "
                        "(only a new pour does; reports both rules)")
    p.add_argument("--seeds", default="1",
                   help="N seeds from --library-seed, or a list (0,3,7): each a library "
                        "seed and a noise stream, the same for every method (default 1)")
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
