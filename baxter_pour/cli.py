"""The ``baxter-pour`` command line.

Each command lives in its own module exposing ``register(subparsers)``; this module only
collects them, parses, configures logging (``--log-level``, see :mod:`baxter_pour.logs`),
and turns the project's typed errors into one clear line and their exit status
(:class:`~baxter_pour.errors.ExitCode`: 0 ok, 1 a trial or campaign failed, 2 usage error,
3 cell unreachable; each error carries its own as ``exit_code``). A usage error (argparse:
a bad or unknown option) is reported by the command it belongs to, with that command's
usage, and exits 2. Shared option groups and the one help formatter:
:mod:`baxter_pour.options`.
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
from baxter_pour.options import Parser

log = logging.getLogger(__name__)

__all__ = ["COMMAND_MODULES", "EXIT_CODES_HELP", "EXIT_CODE_MEANINGS", "CommandError",
           "build_parser", "main", "parse", "selected_parser"]

#: Modules that contribute top-level commands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "baxter_pour.bench",
    "baxter_pour.commands.plan",
    "baxter_pour.commands.sim",
    "baxter_pour.commands.status",
    "baxter_pour.commands.scale",
    "baxter_pour.commands.turntable",
    "baxter_pour.commands.learn",
    "baxter_pour.commands.trial",
    "baxter_pour.commands.cell",
    "baxter_pour.commands.cells",
    "baxter_pour.commands.router",
    "baxter_pour.commands.home",
    "baxter_pour.commands.trials",
    "baxter_pour.commands.doctor",
)


#: What each exit status means, for the top-level ``--help`` and the README's table
#: (``baxter-pour bench report`` renders it there).
EXIT_CODE_MEANINGS: dict[ExitCode, str] = {
    ExitCode.OK: "the command did what was asked",
    ExitCode.FAILED: "a trial or campaign ran and failed (aborted pour, target not reached)",
    ExitCode.USAGE: "usage error: a bad option, value, file or configuration; nothing moved",
    ExitCode.UNREACHABLE: "the cell (or another node the command needs) did not answer in time",
}
assert set(EXIT_CODE_MEANINGS) == set(ExitCode)
#: The top-level ``--help``'s epilog.
EXIT_CODES_HELP = "exit codes:\n" + "\n".join(
    f"  {int(code)}  {text}" for code, text in EXIT_CODE_MEANINGS.items())


def build_parser() -> argparse.ArgumentParser:
    """The ``baxter-pour`` parser: every (sub)parser a :class:`~baxter_pour.options.Parser`
    (one help formatter, defaults shown)."""
    parser = Parser(
        prog="baxter-pour",
        description="Learn, plan, simulate and run pours with a Baxter robot.",
        epilog=EXIT_CODES_HELP,
    )
    parser.add_argument("--version", action="version", version=f"baxter-pour {__version__}")
    parser.add_argument("--log-level", default="WARNING", type=str.upper, choices=LOG_LEVELS,
                        help="log records at this level and above to stderr; Zenoh's own "
                             "log follows RUST_LOG if set")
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


def selected_parser(parser: argparse.ArgumentParser,
                    args: argparse.Namespace) -> argparse.ArgumentParser:
    """The innermost (sub)parser ``args`` selected (``bench plan``'s for ``bench plan ...``)."""
    while True:
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)),
                   None)
        name = None if sub is None else getattr(args, sub.dest, None)
        if sub is None or name is None or name not in sub.choices:
            return parser
        parser = sub.choices[name]


def parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """``parser.parse_args(argv)``, but an unknown option is reported by the subcommand it
    was given to, with that subcommand's usage (argparse reports it at the top level)."""
    args, extra = parser.parse_known_args(argv)
    if extra:
        selected_parser(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status (:class:`ExitCode`). A usage error raises
    ``SystemExit(2)`` as argparse does (``--help`` and ``--version``: ``SystemExit(0)``)."""
    parser = build_parser()
    args = parse(parser, argv)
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
