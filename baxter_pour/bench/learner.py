"""``baxter-pour bench learner``: the synthetic benchmark of the paper's Fig. 1(b); what it
measures and writes is :data:`DESCRIPTION` (its ``--help``)."""

from __future__ import annotations

import argparse
import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from baxter_pour.bench import record

log = logging.getLogger(__name__)

#: ``--help``'s description (plain text; the module's docstring is for the API docs).
DESCRIPTION = """\
The synthetic benchmark of the paper's Fig. 1(b). For each method and initial-set size:
mean iterations to reach each of --targets targets on 5-D Schwefel (0 when an initial
sample already hits), failures within --max-iter, and the median / p95 milliseconds per
proposal; the one-shot limit (the fraction of targets no initial sample hits: no method
can average fewer iterations). Then the proposal cost of the local-model learner with
incremental updates against a full rebuild at every proposal, and against the GPR
baseline, all in the same process.

Writes the record (--out: a .json file, or DIR/learner.json) and the plot beside it
(learner.png)."""


#: Issue 16's sizes and methods: the curve from 50 to 1000 samples, against the best GP.
DEFAULT_SIZES = (50, 100, 200, 400, 1000)
DEFAULT_METHODS = ("local", "local-paper", "gpr", "gpr-line", "gpr-mean", "gpr-trust")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        msg = f"expected comma-separated integers, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from exc
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def _methods(text: str) -> list[str]:
    from learner.benchmark import METHODS

    names = [v.strip() for v in text.split(",") if v.strip()]
    unknown = [n for n in names if n not in METHODS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown method(s) {unknown or names}; choose from {', '.join(METHODS)}"
        )
    return names


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "learner",
        help="paper Fig. 1(b): iterations to reach targets on 5-D Schwefel",
        description=DESCRIPTION,
    )
    p.add_argument("--sizes", type=_int_list, default=list(DEFAULT_SIZES),
                   help=f"initial-set sizes (default {','.join(map(str, DEFAULT_SIZES))})")
    p.add_argument("--targets", type=int, default=51, help="targets per initial set (default 51)")
    p.add_argument("--tol", type=float, default=0.005, help="success tolerance (default 0.005)")
    p.add_argument("--seeds", type=int, default=3, help="initial sets per size (default 3)")
    from learner.benchmark import METHODS

    p.add_argument("--methods", type=_methods, default=list(DEFAULT_METHODS),
                   help=f"comma-separated: {', '.join(METHODS)} "
                        f"(default {','.join(DEFAULT_METHODS)}: the local learner, the paper's "
                        "literal method and every GP baseline, issue 16's comparison)")
    p.add_argument("--max-iter", type=int, default=50, help="evaluations per target (default 50)")
    p.add_argument("--function", default="schwefel",
                   choices=["schwefel", "rastrigin", "sum_of_sines", "pour"],
                   help="test function (pour: a smooth 5-D stand-in for the pour map, in "
                        "bottles of 450 g)")
    p.add_argument("--noise-std", type=float, default=0.0,
                   help="measurement noise: Gaussian, this standard deviation in score "
                        "units, on every evaluation (default 0: noise-free)")
    p.add_argument("--rule", choices=["paper", "new-pour"], default="paper",
                   help="paper: an initial sample within --tol counts 0 evaluations; "
                        "new-pour: only a new evaluation counts (default paper)")
    p.add_argument("--dim", type=int, default=5, help="dimension (default 5)")
    p.add_argument("--speed-sizes", type=_int_list, default=[100, 1000],
                   help="sizes for the proposal-cost comparison (default 100,1000)")
    p.add_argument("--speed-targets", type=int, default=10,
                   help="targets per size in the proposal-cost comparison (default 10)")
    p.add_argument("--no-speed", action="store_true", help="skip the proposal-cost comparison")
    p.add_argument("--slope", default=None,
                   choices=["plane", "kernel", "quadratic", "pooled", "additive"],
                   help="slope estimator of the local learners (ModelOptions.slope; "
                        "local-paper keeps the paper's plane; default: each method's own)")
    p.add_argument("--diagnose", action="store_true",
                   help="also diagnose the first move of every target the initial set "
                        "misses, per local method, size and seed: the median relative slope "
                        "error against the true derivative, the sign agreement, the "
                        "saturated and first-hit rates and the oracle hit rates (the same "
                        "base and axis with the true slope; any base and axis); written to "
                        "the record as slope_diagnosis (noise-free)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes (default: up to 2)")
    record.add_out_argument(p, "learner")
    p.set_defaults(func=run)


def _run_cells(cells: list[Any], jobs: int, desc: str) -> list[Any]:
    from baxter_pour.progress import progress
    from learner.benchmark import run_cell

    results = []
    # Heaviest first (GPR, large sets) so the pool drains evenly.
    order = sorted(cells, key=lambda c: (c.method.startswith("gpr"), c.size), reverse=True)
    with progress(total=sum(c.n_targets for c in cells), desc=desc, unit="target") as bar:
        if jobs <= 1:
            for c in order:
                results.append(run_cell(c))
                bar.update(c.n_targets)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futs = {pool.submit(run_cell, c): c for c in order}
                for fut in as_completed(futs):
                    results.append(fut.result())
                    bar.update(futs[fut].n_targets)
    return results


def _speed(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Proposal cost of incremental local vs full rebuild vs GPR, one process, same data.

    Each method's learner serves ``--speed-targets`` targets (those no initial sample hits,
    evenly spread) from the size's seed-0 initial set, as in the benchmark. For the
    incremental learner the first proposal of the first search builds the initial set's
    models from scratch (``local_cold``, reported apart and left out of ``local``); every
    later search's first proposal reuses them as they are (``local_first``) and every later
    proposal extends the previous one's models by the one sample the search appended
    (``local_extend``); ``local`` is the median over both, the cost a campaign pays per
    proposal once its library's models exist. ``local-full`` rebuilds at every proposal."""
    from learner.benchmark import Cell, initial_set, run_cell, targets_for

    rows = []
    for size in args.speed_sizes:
        row: dict[str, Any] = {"size": size}
        for method in ("local", "local-full", "gpr"):
            if method == "gpr" and size > 400:
                continue  # seconds per proposal: a few targets would take many minutes
            n_t = args.speed_targets if method == "local" else max(2, args.speed_targets // 5)
            cell = Cell(method, size, 0, args.targets, args.tol, args.max_iter,
                        args.function, args.dim)
            # Targets no initial sample hits (the others need no proposal), evenly spread.
            _, y0 = initial_set(size, 0, args.dim, args.function)
            t = targets_for(y0, args.targets, args.function)
            misses = [k for k, tk in enumerate(t) if np.min(np.abs(y0 - tk)) > args.tol]
            picked = misses[:: max(1, len(misses) // n_t)][:n_t]
            res = run_cell(cell, targets=picked)
            ps = np.asarray(res.proposal_s)
            if method == "local" and ps.size:
                row.update(_incremental_split(ps, res.iterations))
                ps = ps[1:]
            row[method] = float(np.median(ps) * 1e3) if ps.size else float("nan")
        rows.append(row)
    return rows


def _incremental_split(ps: np.ndarray, iterations: list[int]) -> dict[str, float]:
    """The incremental learner's proposal times (s) split by what each call did, in ms: the
    cold build (the very first call), the searches' first calls after it (the initial
    set's models reused) and their later calls (extended by one sample); medians."""
    first, later = [], []
    start = 0
    for it in iterations:  # a search makes one proposal per evaluation
        first.extend(ps[start : start + min(it, 1)].tolist())
        later.extend(ps[start + 1 : start + it].tolist())
        start += it

    def med(v: list[float]) -> float:
        return float(np.median(v) * 1e3) if v else float("nan")

    return {"local_cold": float(ps[0] * 1e3), "local_first": med(first[1:]),
            "local_extend": med(later), "local_proposals": int(ps.size - 1)}


def _diagnose(todo: list[Any]) -> list[dict[str, Any]]:
    """The slope diagnosis of every local cell (one row per method, size and seed), and a
    table of it on stdout."""
    from learner.benchmark import diagnose_cell, make_learner
    from learner.local import LocalModelLearner

    rows = [diagnose_cell(c) for c in todo if isinstance(make_learner(c), LocalModelLearner)]
    print("first moves (slope diagnosis; rel err: median |c_est - c_true| / |c_true|):")
    print(f"  {'method':<12} {'slope':<9} {'size':>5} {'seed':>4} {'moves':>5} {'rel err':>7} "
          f"{'sign':>5} {'sat':>5} {'hit':>5} {'oracle':>6} {'best':>5}")
    for r in rows:
        print(f"  {r['method']:<12} {r['slope']:<9} {r['size']:>5} {r['seed']:>4} "
              f"{r['moves']:>5} {r['median_rel_error']:>7.3f} {r['sign_agreement']:>5.2f} "
              f"{r['saturated_rate']:>5.2f} {r['first_hit_rate']:>5.2f} "
              f"{r['oracle_hit_rate']:>6.2f} {r['best_oracle_hit_rate']:>5.2f}")
    return rows


def _plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    methods = sorted({r["method"] for r in summary["results"]})
    for method in methods:
        rows = sorted((r for r in summary["results"] if r["method"] == method),
                      key=lambda r: r["size"])
        ax.plot([r["size"] for r in rows], [r["mean_iterations"] for r in rows],
                "s:" if method.startswith("gpr") else "o-", label=method)
    sizes = sorted(int(s) for s in summary["one_shot_limit"])
    ax.plot(sizes, [summary["one_shot_limit"][str(s)] for s in sizes], "k--",
            label="one-shot limit")
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(sizes)
    ax.set_xticklabels([str(s) for s in sizes])
    ax.set_xlabel("initial random samples")
    ax.set_ylabel("mean iterations to reach a target")
    noise = f", noise σ {summary['noise_std']:g}" if summary.get("noise_std") else ""
    ax.set_title(f"{summary['function'].replace('_', ' ').capitalize()} {summary['dim']}-D, "
                 f"tolerance {summary['tol']:g}{noise}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _table(summary: dict[str, Any], echo: Callable[[str], None]) -> None:
    echo(f"{'method':<12} {'size':>5} {'mean it':>8} {'fail':>5} {'ms med':>8} {'ms p95':>8}"
         f" {'one-shot':>9}")
    for r in sorted(summary["results"], key=lambda r: (r["method"], r["size"])):
        echo(f"{r['method']:<12} {r['size']:>5} {r['mean_iterations']:>8.3f} {r['failures']:>5}"
             f" {r['proposal_ms_median']:>8.2f} {r['proposal_ms_p95']:>8.2f}"
             f" {summary['one_shot_limit'][str(r['size'])]:>9.3f}")
    best = summary.get("best_gpr", {})
    for size in sorted({r["size"] for r in summary["results"]}):
        b = best.get(str(size))
        ratios = [f"{r['method']} / best GP {r['vs_best_gpr']:.2f}"
                  + ("" if r.get("vs_one_shot_limit") is None
                     else f", / one-shot {r['vs_one_shot_limit']:.2f}")
                  for r in sorted(summary["results"], key=lambda r: r["method"])
                  if r["size"] == size and r.get("vs_best_gpr") is not None]
        if b:
            echo(f"size {size}: best GP {b['method']} ({b['mean_iterations']:.3f})"
                 + ("; " + "; ".join(ratios) if ratios else ""))


def run(args: argparse.Namespace) -> int:
    from baxter_pour.cli import CommandError
    from learner.benchmark import cells, summarise

    if args.targets < 1 or args.seeds < 1 or args.max_iter < 0 or not args.tol > 0:
        raise CommandError(
            f"--targets and --seeds must be >= 1, --max-iter >= 0 and --tol > 0 "
            f"(got {args.targets}, {args.seeds}, {args.max_iter}, {args.tol})"
        )
    if not (np.isfinite(args.noise_std) and args.noise_std >= 0):
        raise CommandError(f"--noise-std must be a finite number >= 0, got {args.noise_std}")
    t0 = time.perf_counter()
    todo = list(cells(args.methods, args.sizes, args.seeds, args.targets, args.tol,
                      args.max_iter, args.function, args.dim, args.noise_std, args.rule,
                      args.slope))
    results = _run_cells(todo, args.jobs, "bench learner")
    summary: dict[str, Any] = summarise(results)
    summary.update(tol=args.tol, targets=args.targets, seeds=args.seeds, dim=args.dim,
                   function=args.function, max_iter=args.max_iter,
                   noise_std=args.noise_std, rule=args.rule)
    summary["slope"] = args.slope
    _table(summary, print)
    if args.diagnose:
        summary["slope_diagnosis"] = _diagnose(todo)
    if not args.no_speed:
        speed = _speed(args)
        summary["proposal_cost_ms_median"] = speed
        print("proposal cost, median ms (same process, seed 0):")
        for row in speed:
            line = f"  size {row['size']:>5}: local {row['local']:.2f} (first of a search " \
                   f"{row['local_first']:.2f}, extended {row['local_extend']:.2f}; cold " \
                   f"build {row['local_cold']:.0f}), full rebuild " \
                   f"{row['local-full']:.2f} ({row['local-full'] / row['local']:.1f}x)"
            if "gpr" in row:
                line += f", gpr {row['gpr']:.0f} ({row['gpr'] / row['local']:.0f}x)"
            print(line)
    summary["wall_s"] = time.perf_counter() - t0
    path = record.write(args, summary)
    _plot(summary, path.with_suffix(".png"))
    print(f"wrote {path} and {path.with_suffix('.png')} in {summary['wall_s']:.0f} s")
    return 0
