"""``baxter-pour bench batch``: batch proposals for several cells at once (issue 16); what
it measures and writes is :data:`DESCRIPTION` (its ``--help``)."""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Callable
from typing import Any

from baxter_pour.bench import record
from baxter_pour.bench.learner import _int_list, _methods

log = logging.getLogger(__name__)

#: ``--help``'s description (plain text; the module's docstring is for the API docs).
DESCRIPTION = """\
Batch proposals on the paper's Fig. 1(b) protocol (5-D Schwefel, the initial sets and
targets of bench learner): for each method, initial-set size and batch size k (--batch),
every target is searched with k cells pouring at once: each round the learner proposes k
points (the local-model learner: k moves of k distinct local models; a GP baseline: k
sequential proposals with constant-liar fantasies), the k cells evaluate them, and the
search stops at the first round with a hit. Reports per target the mean rounds (the wall
time with k cells is proportional to it), the mean evaluations (pours spent), failures
within --max-rounds, and each against k = 1 (sequential proposals); and the wall time
measured for real with k worker threads standing in for the cells, each pour taking
--pour-s seconds, the proposals included. One process, no worker pool: the wall times
are the point.

Writes the record (--out: a .json file, or DIR/batch.json)."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "batch",
        help="issue 16: k cells at once — rounds, pours and wall time per target against k = 1",
        description=DESCRIPTION,
    )
    p.add_argument("--sizes", type=_int_list, default=[50, 200, 1000],
                   help="initial-set sizes (default 50,200,1000)")
    p.add_argument("--batch", type=_int_list, default=[1, 2, 4],
                   help="batch sizes k, cells pouring at once (default 1,2,4; include 1, "
                        "the sequential reference)")
    p.add_argument("--pour-s", type=float, default=0.02,
                   help="wall seconds one pour takes in the threaded cells (default 0.02)")
    p.add_argument("--targets", type=int, default=51, help="targets per initial set (default 51)")
    p.add_argument("--tol", type=float, default=0.005, help="success tolerance (default 0.005)")
    p.add_argument("--seeds", type=int, default=1, help="initial sets per size (default 1)")
    p.add_argument("--methods", type=_methods, default=["local"],
                   help="comma-separated methods of bench learner (default local)")
    p.add_argument("--max-rounds", type=int, default=50,
                   help="rounds per target (default 50)")
    p.add_argument("--liar", action="store_true",
                   help="constant-liar batches for the local-model learner too (k sequential "
                        "proposals, the earlier ones' outcomes unknown) instead of "
                        "propose_batch")
    p.add_argument("--function", default="schwefel",
                   choices=["schwefel", "rastrigin", "sum_of_sines", "pour"],
                   help="test function (default schwefel)")
    p.add_argument("--dim", type=int, default=5, help="dimension (default 5)")
    record.add_out_argument(p, "batch")
    p.set_defaults(func=run)


def _table(summary: dict[str, Any], echo: Callable[[str], None]) -> None:
    echo(f"{'method':<12} {'size':>5} {'k':>3} {'rounds':>7} {'evals':>7} {'fail':>5}"
         f" {'wall ms':>8} {'rounds/k1':>9} {'evals/k1':>8} {'wall/k1':>8} {'ms/round':>8}"
         f" {'one-shot':>9}")

    def ratio(x: float | None) -> str:
        return "–" if x is None else f"{x:.2f}"

    for r in summary["results"]:
        echo(f"{r['method']:<12} {r['size']:>5} {r['k']:>3} {r['mean_rounds']:>7.3f}"
             f" {r['mean_evaluations']:>7.3f} {r['failures']:>5} {r['mean_wall_s'] * 1e3:>8.1f}"
             f" {ratio(r['mean_rounds_vs_k1']):>9} {ratio(r['mean_evaluations_vs_k1']):>8}"
             f" {ratio(r['mean_wall_s_vs_k1']):>8} {r['proposal_ms_mean']:>8.2f}"
             f" {summary['one_shot_limit'][str(r['size'])]:>9.3f}")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from baxter_pour.cli import CommandError
    from baxter_pour.progress import progress
    from learner.batch import run_batch_cell, summarise_batch

    if args.targets < 1 or args.seeds < 1 or args.max_rounds < 0 or not args.tol > 0:
        raise CommandError(
            f"--targets and --seeds must be >= 1, --max-rounds >= 0 and --tol > 0 "
            f"(got {args.targets}, {args.seeds}, {args.max_rounds}, {args.tol})")
    if not (np.isfinite(args.pour_s) and args.pour_s >= 0):
        raise CommandError(f"--pour-s must be a finite number of seconds >= 0, got {args.pour_s}")
    too_big = [k for k in args.batch if k > min(args.sizes)]
    if too_big:
        raise CommandError(f"--batch {too_big} exceeds the smallest size {min(args.sizes)} "
                           "(one local model per point)")
    t0 = time.perf_counter()
    todo = [(m, s, seed, k) for m in args.methods for s in args.sizes
            for seed in range(args.seeds) for k in args.batch]
    results = []
    with progress(total=len(todo) * args.targets, desc="bench batch", unit="target") as bar:
        for method, size, seed, k in todo:
            liar = True if args.liar else None
            results.append(run_batch_cell(method, size, seed, k, n_targets=args.targets,
                                          tol=args.tol, max_rounds=args.max_rounds,
                                          pour_s=args.pour_s, function=args.function,
                                          dim=args.dim, liar=liar))
            bar.update(args.targets)
    summary: dict[str, Any] = summarise_batch(results)
    summary.update(tol=args.tol, targets=args.targets, seeds=args.seeds, dim=args.dim,
                   function=args.function, max_rounds=args.max_rounds, pour_s=args.pour_s,
                   batch=args.batch, liar=bool(args.liar))
    _table(summary, print)
    summary["wall_s"] = time.perf_counter() - t0
    path = record.write(args, summary)
    print(f"wrote {path} in {summary['wall_s']:.0f} s")
    return 0
