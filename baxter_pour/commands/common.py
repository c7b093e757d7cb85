"""What the commands that pour share: the cell they talk to (over Zenoh, or a simulated
cell embedded in the process), the timeouts, the store and the library options."""

from __future__ import annotations

import argparse
import contextlib
import logging
from collections.abc import Iterator

from baxter_pour import options
from baxter_pour.campaign import (
    LibraryConfig,
    LinkRunner,
    embedded_sim_cell,
    wait_for_cell,
)
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_SIM_CELL", "DEFAULT_STORE", "add_library_args", "add_runner_args",
           "add_timeouts", "client_session", "library_config", "runner"]


DEFAULT_STORE = "out/trials.db"
#: ``cell --sim``'s cell name unless given ``--cell``.
DEFAULT_SIM_CELL = "sim"


def client_session(args: argparse.Namespace, cell: str, node: str) -> LinkSession:
    return LinkSession(options.client_session_config(args), cell=cell, node=node)


@contextlib.contextmanager
def runner(args: argparse.Namespace, node: str) -> Iterator[LinkRunner]:
    """The cell named by ``--cell`` over Zenoh, or an embedded simulated cell."""
    if args.cell:
        with client_session(args, args.cell, node) as session:
            runner = LinkRunner(session, args.cell, timeout_s=args.trial_timeout)
            wait_for_cell(runner, timeout_s=args.connect_timeout)
            yield runner
    else:
        with embedded_sim_cell("sim", seed=args.seed) as runner:
            yield runner


def add_timeouts(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trial-timeout", type=float, default=300.0, metavar="S",
                   help="seconds to wait for one trial's result (default 300)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the cell to answer (default 10)")


def add_runner_args(p: argparse.ArgumentParser) -> None:
    options.add_cell_argument(
        p, required=False,
        help="a running cell (baxter-pour cell ...) to pour with over Zenoh; default: a "
             "simulated cell embedded in this process")
    options.add_client_session_arguments(p)
    add_timeouts(p)
    p.add_argument("--seed", type=int, default=0, help="embedded sim cell's seed (default 0)")
    p.add_argument("--store", default=DEFAULT_STORE,
                   help=f"SQLite trial store (default {DEFAULT_STORE}); campaigns resume "
                        "from it")
    p.add_argument("--campaign-name", default=None,
                   help="name of the campaign in the store (resume by reusing it)")


def add_library_args(p: argparse.ArgumentParser, *, pours: int, keep: int | None) -> None:
    defaults = LibraryConfig()
    p.add_argument("--library-pours", type=int, default=pours,
                   help=f"random pours of the initial library (default {pours})")
    p.add_argument("--library-keep", type=int, default=keep,
                   help="instead: draw random pours until this many are kept"
                        + (f" (default {keep})" if keep else ""))
    p.add_argument("--library-seed", type=int, default=defaults.seed,
                   help="library draws' seed")
    p.add_argument("--nothing-g", type=float, default=defaults.nothing_g,
                   help="library pours below this many grams are dropped (default "
                        f"{defaults.nothing_g:g})")
    p.add_argument("--everything-g", type=float, default=defaults.everything_g,
                   help="library pours above this many grams are dropped (default "
                        f"{defaults.everything_g:g})")


def library_config(args: argparse.Namespace) -> LibraryConfig:
    return LibraryConfig(pours=args.library_pours, keep=args.library_keep,
                         max_pours=max(LibraryConfig().max_pours, args.library_pours),
                         nothing_g=args.nothing_g, everything_g=args.everything_g,
                         seed=args.library_seed)


