"""``baxter-pour bench learner``: the synthetic benchmark of the paper's Fig. 1(b)."""

from __future__ import annotations

from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "learner", help="paper Fig. 1(b): iterations to reach targets on Schwefel"
    )
    parser.set_defaults(func=lambda args: print("not yet"))
