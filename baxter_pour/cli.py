"""The ``baxter-pour`` command line.

Each command lives in its own module exposing ``register(subparsers)``; this module only
collects them, parses, and turns the project's typed errors into one clear line and a
non-zero exit status (2 for bad input, 1 for a failure while running).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from baxter_pour import __version__

#: Modules that contribute top-level commands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "baxter_pour.bench",
    "baxter_pour.plan_cmd",
    "baxter_pour.sim_cli",
    "baxter_pour.status_cli",
    "baxter_pour.scale_cli",
    "baxter_pour.loop_cli",
)


class CommandError(Exception):
    """A command cannot proceed; the message says what to do about it."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="baxter-pour",
        description="Learn, plan, simulate and run pours with a Baxter robot.",
    )
    parser.add_argument("--version", action="version", version=f"baxter-pour {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _user_errors() -> tuple[type[BaseException], ...]:
    """Each package's exception root: their messages are meant for the user.

    Anything else is a bug and keeps its traceback.
    """
    from baxter_pour.campaign import CampaignError
    from baxter_pour.store import StoreError
    from baxter_pour.trial import TrialError
    from drivers import DriverError
    from drivers.link import LinkError
    from learner import LearnerError
    from sim.errors import SimError
    from trajectories.errors import PlanningError

    return (
        LearnerError,
        PlanningError,
        SimError,
        LinkError,
        DriverError,
        TrialError,
        StoreError,
        CampaignError,
        CommandError,
        FileNotFoundError,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        print(f"baxter-pour {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
