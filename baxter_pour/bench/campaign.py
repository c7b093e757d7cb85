"""``baxter-pour bench campaign``: the pour benchmark that measures the learner, the
campaign protocol (Fig. 2's: every target at every tolerance from the same library) on
embedded simulated cells, one seed (a library and a noise stream) per process; what it
measures and writes is :data:`DESCRIPTION` (its ``--help``)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from baxter_pour.bench import record

log = logging.getLogger(__name__)

__all__ = ["DESCRIPTION", "QUICK", "register", "run", "run_seed"]

#: ``--help``'s description (plain text; the module's docstring is for the API docs).
DESCRIPTION = """\
The pour benchmark that measures the learner: the campaign protocol (every target at
every tolerance, each from the same initial library) on simulated cells embedded in
worker processes (--jobs), one per seed: each seed is a library seed and a noise stream,
and every method pours on the same libraries and the same noise (each pour's noise seed
comes from its place in the protocol, never from the method). The cells are the
simulated cell as configured by default (noise on; --sim-config FILE for another). Run
under --rule new-pour (a target is reached only by a new pour within tolerance), which
also tells the paper's rule (library: a library pour within tolerance counts as 0 pours).

Reported per rule, tolerance and method: mean pours per target with its 95 % Student-t
interval over targets x seeds (a search that did not hit counts --max-pours), the
first-pour hit rate, hits within --max-pours, the most pours, the one-shot limit (the
fewest mean pours any method can take: 1 under new-pour, the fraction of targets the
library misses under library) and the ratio to the best GP baseline.

Writes the record (--out: a .json file, or DIR/campaign.json) and the plot beside it
(campaign.png: mean pours per target, per method). --store-dir keeps each seed's trial
store (seed-N.db) so that a rerun replays it; by default they go to a temporary
directory."""

#: What ``--quick`` sets (for the docs' test: a minute or so).
QUICK: dict[str, Any] = {"seeds": "1", "targets": 3, "tols": "10", "library_pours": 8,
                         "library_keep": 8, "max_pours": 4}
#: What ``--cells`` sets where an option was left at its default (a campaign poured for
#: real on cell processes, once per count: some 5 minutes at 1 cell on 2 cores).
CELLS_DEFAULTS: dict[str, Any] = {"seeds": "2", "methods": "local", "library_pours": 20}


def register(subparsers: Any) -> None:
    from baxter_pour.campaign import DEFAULT_METHODS, METHODS, RULES, LibraryConfig
    from baxter_pour.options import add_sim_config_argument

    lib = LibraryConfig()
    p = subparsers.add_parser(
        "campaign", help="pour benchmark: mean pours per target of every method on the "
                         "simulated cell, several seeds, both counting rules",
        description=DESCRIPTION)
    p.add_argument("--seeds", default="5",
                   help="N seeds (0..N-1) or a list (0,3,7): each a library seed and a "
                        "noise stream (default 5)")
    p.add_argument("--targets", type=int, default=12, help="targets (default 12)")
    p.add_argument("--low", type=float, default=100.0, help="lowest target, grams "
                                                            "(default 100)")
    p.add_argument("--high", type=float, default=400.0, help="highest target, grams "
                                                             "(default 400)")
    p.add_argument("--tols", default="10,5", help="tolerances, grams (default 10,5)")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated, of {', '.join(METHODS)} (default "
                        f"{','.join(DEFAULT_METHODS)})")
    p.add_argument("--rule", choices=RULES, default="new-pour",
                   help="the counting rule it runs under (default new-pour, which reports "
                        "both rules)")
    p.add_argument("--max-pours", type=int, default=20,
                   help="per target, give up after this many pours (default 20)")
    p.add_argument("--library-pours", type=int, default=lib.pours,
                   help=f"random pours of each library (default {lib.pours})")
    p.add_argument("--library-keep", type=int, default=None,
                   help="instead: draw until this many are kept")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes, one seed each at a time (default: up to 2)")
    add_sim_config_argument(p, what="each seed's cell: ")
    p.add_argument("--store-dir", type=Path, default=None,
                   help="keep each seed's trial store here (seed-N.db; a rerun replays "
                        "it); default: a temporary directory")
    p.add_argument("--quick", action="store_true",
                   help="1 seed, 3 targets, tolerance 10 g, a library of 8 kept pours, at "
                        "most 4 pours per target")
    p.add_argument("--cells", default=None, metavar="N1,N2",
                   help="instead: the same seeded campaign on a fleet of N `cell --sim` "
                        "processes behind a `baxter-pour router`, for each N listed (e.g. "
                        "1,2), poured by this process as the campaign's client: wall time, "
                        "speed-up, dispatch overhead per trial, reports compared; options "
                        "left at their defaults become " + " ".join(
                            f"--{k.replace('_', '-')} {v}" for k, v in CELLS_DEFAULTS.items())
                        + " (the record: campaign-cells.json)")
    record.add_out_argument(p, "campaign")
    p.set_defaults(func=run)


def _options(args: argparse.Namespace) -> argparse.Namespace:
    """The options the run uses: ``args`` with :data:`QUICK` over them under ``--quick``
    (a copy: the record's command stays the one typed)."""
    return argparse.Namespace(**{**vars(args), **(QUICK if args.quick else {})})


def run_seed(spec: dict[str, Any]) -> dict[str, Any]:
    """One seed's campaign on its own embedded simulated cell and trial store (run in a
    worker process; ``spec``: plain values, see :func:`run`): the fig2 report."""
    from baxter_pour.campaign import LibraryConfig, embedded_sim_cell, run_fig2
    from baxter_pour.options import sim_config_from_args
    from baxter_pour.store import TrialStore

    seed = int(spec["seed"])
    library = LibraryConfig(**{**spec["library"], "seed": seed})
    sim_config = sim_config_from_args(argparse.Namespace(
        sim_config=None if spec["sim_config"] is None else Path(spec["sim_config"])))
    with TrialStore(spec["store"]) as store, \
            embedded_sim_cell(f"bench{seed}", seed=seed, sim_config=sim_config) as runner:
        report = run_fig2(store, runner, library, campaign="bench-campaign",
                          methods=spec["methods"], tols_g=spec["tols_g"],
                          targets_g=spec["targets_g"], max_pours=spec["max_pours"],
                          seeds=[seed], rule=spec["rule"])
        report["cell"] = runner.describe()  # what the cell was: its sim, noise, seeds
    return report


def _reports(specs: list[dict[str, Any]], jobs: int, per_seed: int) -> Iterator[dict[str, Any]]:
    from baxter_pour.progress import progress

    with progress(total=per_seed * len(specs), desc="bench campaign",
                  unit="target") as bar:
        if jobs <= 1 or len(specs) == 1:
            for spec in specs:
                yield run_seed(spec)
                bar.update(per_seed)
            return
        # Spawned, not forked: each worker opens its own Zenoh sessions and sim.
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futs = [pool.submit(run_seed, spec) for spec in specs]
            for fut in as_completed(futs):
                yield fut.result()
                bar.update(per_seed)


def figures_of(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """The record's figures from the seeds' reports: the summary over all of them."""
    from baxter_pour.campaign import summary_table

    reports = sorted(reports, key=lambda r: r["seeds"][0])
    searches = [s for r in reports for s in r["searches"]]
    first = reports[0]
    return {"protocol": "fig2", "rule": first["rule"], "rules": first["rules"],
            "seeds": [r["seeds"][0] for r in reports], "targets_g": first["targets_g"],
            "tols_g": first["tols_g"], "methods": first["methods"],
            "max_pours": first["max_pours"], "library": first["library"],
            "libraries": [lib for r in reports for lib in r["libraries"]],
            "cell": first["cell"], "summary": summary_table(searches),
            "searches": searches}


def _plot(figures: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(rule, tol) for rule in figures["rules"] for tol in figures["tols_g"]]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.0),
                             squeeze=False)
    targets = figures["targets_g"]
    rows = {(r["rule"], r["tol_g"], r["method"]): r for r in figures["summary"]}
    for ax, (rule, tol) in zip(axes[0], panels, strict=True):
        for k, method in enumerate(figures["methods"]):
            means = []
            for t in targets:
                counted = [c[0] for s in figures["searches"]
                           if s["method"] == method and s["tol_g"] == tol
                           and abs(s["target_g"] - t) < 1e-6
                           and (c := _counted(s, rule)) is not None]
                means.append(float(np.mean(counted)) if counted else np.nan)
            row = rows.get((rule, tol, method))
            label = method + (f" (mean {row['mean_pours']:.2f})" if row else "")
            ax.plot(targets, means, "o-", color=f"C{k}", label=label)
        limits = [r["one_shot_limit"] for r in figures["summary"]
                  if r["rule"] == rule and r["tol_g"] == tol]
        if limits:
            ax.axhline(limits[0], color="k", ls="--", lw=1,
                       label=f"one-shot limit {limits[0]:.2f}")
        ax.set_xlabel("target (g)")
        ax.set_ylabel(f"pours to reach target (mean of {len(figures['seeds'])} seeds)")
        ax.set_title(f"rule {rule}, tolerance {tol:g} g")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _counted(s: dict[str, Any], rule: str) -> tuple[int, bool] | None:
    from baxter_pour.campaign import counted_under

    return counted_under(rule, str(s["rule"]), int(s["pours"]), bool(s["success"]),
                         bool(s["library_hit"]))


def _table(figures: dict[str, Any], echo: Callable[[str], None]) -> None:
    from baxter_pour.campaign import SUMMARY_COLUMNS, best_gpr_lines, format_table

    echo(format_table(figures["summary"], SUMMARY_COLUMNS))
    for line in best_gpr_lines(figures["summary"]):
        echo(line)


def run(args: argparse.Namespace) -> int:
    if args.cells is not None:
        from baxter_pour.bench import campaign_cells

        return campaign_cells.run(args)
    from baxter_pour.campaign import (
        LibraryConfig,
        fig2_targets,
        parse_methods,
        parse_seeds,
        parse_tols,
    )
    from baxter_pour.inputs import at_least

    o = _options(args)
    seeds = parse_seeds(o.seeds)
    methods = parse_methods(o.methods)
    tols = parse_tols(o.tols)
    targets = fig2_targets(o.targets, o.low, o.high)
    at_least("--max-pours", o.max_pours, 1)
    at_least("--jobs", o.jobs, 1)
    library = LibraryConfig(pours=o.library_pours, keep=o.library_keep,
                            max_pours=max(LibraryConfig().max_pours, o.library_pours))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        stores = Path(o.store_dir) if o.store_dir is not None else Path(tmp)
        stores.mkdir(parents=True, exist_ok=True)
        specs = [{"seed": s, "store": str(stores / f"seed-{s}.db"),
                  "library": dataclasses.asdict(library), "methods": methods,
                  "tols_g": tols, "targets_g": targets, "max_pours": o.max_pours,
                  "rule": o.rule,
                  "sim_config": None if o.sim_config is None else str(o.sim_config)}
                 for s in seeds]
        per_seed = len(methods) * len(tols) * len(targets)
        reports = list(_reports(specs, o.jobs, per_seed))
    figures = figures_of(reports)
    figures["wall_s"] = time.perf_counter() - t0
    _table(figures, print)
    path = record.write(args, figures)
    _plot(figures, path.with_suffix(".png"))
    print(f"wrote {path} and {path.with_suffix('.png')} in {figures['wall_s']:.0f} s")
    return 0
