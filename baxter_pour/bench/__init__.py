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
from typing import Any

log = logging.getLogger(__name__)

BENCH_MODULES: tuple[str, ...] = (
    "baxter_pour.bench.learner",
    "baxter_pour.bench.plan",
    "baxter_pour.bench.sim",
    "baxter_pour.bench.link",
    "baxter_pour.bench.trial",
    "baxter_pour.bench.report",
)


def register(subparsers: Any) -> None:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "bench", help="run a benchmark: print its figures and write them as a JSON record"
    )
    sub = parser.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).register(sub)
