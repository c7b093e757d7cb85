"""The ``baxter-pour`` command line.

Each command lives in its own module exposing ``register(subparsers)``; this module only
collects them, parses, configures logging (``--log-level``, see :mod:`baxter_pour.logs`),
and turns the project's typed errors into one clear line and a non-zero exit status (2 for
bad input, 1 for a failure while running). Shared option groups: :mod:`baxter_pour.options`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from baxter_pour import __version__
from baxter_pour.errors import BaxterPourError, CommandError, ExitCode
from baxter_pour.logs import LOG_LEVELS, configure_logging

log = logging.getLogger(__name__)

__all__ = ["COMMAND_MODULES", "CommandError", "build_parser", "main"]

#: Modules that contribute top-level commands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "baxter_pour.bench",
    "baxter_pour.commands.plan",
    "baxter_pour.commands.sim",
    "baxter_pour.commands.status",
    "baxter_pour.commands.scale",
    "baxter_pour.commands.learn",
    "baxter_pour.commands.trial",
    "baxter_pour.commands.cell",
    "baxter_pour.commands.trials",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="baxter-pour",
        description="Learn, plan, simulate and run pours with a Baxter robot.",
    )
    parser.add_argument("--version", action="version", version=f"baxter-pour {__version__}")
    parser.add_argument("--log-level", default="WARNING", type=str.upper, choices=LOG_LEVELS,
                        help="log records at this level and above to stderr (default "
                             "WARNING); Zenoh's own log follows RUST_LOG if set")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _user_errors() -> tuple[type[BaseException], ...]:
    """Each package's exception root: their messages are meant for the user.

    Anything else is a bug and keeps its traceback.
    """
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
        BaxterPourError,
        FileNotFoundError,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        log.info("baxter-pour %s: interrupted (Ctrl-C)", args.command)
        print("interrupted", file=sys.stderr)
        return 130
    except _user_errors() as exc:
        log.debug("baxter-pour %s failed", args.command, exc_info=True)
        print(f"baxter-pour {args.command}: error: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", ExitCode.USAGE))
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
