"""``baxter-pour bench ...``: benchmarks that print medians and ratios and write them,
with the run's provenance, as a JSON record (:mod:`baxter_pour.bench.record`);
``bench report`` renders the documented tables from those records.

Each benchmark module exposes ``register(subparsers)`` and is listed in
:data:`BENCH_MODULES`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

BENCH_MODULES: tuple[str, ...] = (
    "baxter_pour.bench.learner",
    "baxter_pour.bench.batch",
    "baxter_pour.bench.plan",
    "baxter_pour.bench.sim",
    "baxter_pour.bench.link",
    "baxter_pour.bench.trial",
    "baxter_pour.bench.scale",
    "baxter_pour.bench.campaign",
    "baxter_pour.bench.report",
)


def register(subparsers: Any) -> None:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "bench", help="run a benchmark: print its figures and write them as a JSON record"
    )
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).register(sub)


def add_pour_bench(subparsers: Any, name: str, *, help: str, description: str,
                   tilt: tuple[float, float, float, float, float], repeats: tuple[int, str],
                   func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """The parser of a bench that pours: the shared tilt options with the bench's own
    default pour ``tilt``, ``--repeats`` (default and help), ``--out``
    (:func:`~baxter_pour.bench.record.add_out_argument`) and ``func``; the bench adds its
    own options to the parser returned."""
    from baxter_pour.bench import record
    from baxter_pour.options import add_tilt_arguments

    parser: argparse.ArgumentParser = subparsers.add_parser(name, help=help,
                                                            description=description)
    parser.add_argument("--repeats", type=int, default=repeats[0], help=repeats[1])
    add_tilt_arguments(parser, defaults=tilt)
    record.add_out_argument(parser, name)
    parser.set_defaults(func=func)
    return parser
