"""What the commands that pour share: the cell they talk to (over Zenoh, or a simulated
cell embedded in the process) and who it is (:func:`admit`: its identity on stderr, a
real robot only with ``--real``), the timeouts, the store and the library options."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from collections.abc import Iterator

import msgspec

from baxter_pour import options
from baxter_pour.campaign import (
    LibraryConfig,
    LinkRunner,
    check_cell_matches_library,
    embedded_sim_cell,
    wait_for_cell,
)
from baxter_pour.campaign.pool import CellPool
from baxter_pour.cell.directory import parse_cells
from baxter_pour.cell.recordings import recording_config, recordings_beside
from baxter_pour.cell.simulated import load_sim_recording
from baxter_pour.errors import CommandError, ExitCode
from baxter_pour.recording.writer import RecordingConfig
from baxter_pour.store import PARAM_COLUMNS, TrialStore
from baxter_pour.view import ViewConfig, add_view_argument, view_config_from_args
from drivers.link.messages import CellInfo
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_SIM_CELL", "DEFAULT_STORE", "EXIT_CODES", "add_library_args",
           "add_real_argument", "add_runner_args", "add_timeouts", "admit",
           "cell_pool", "client_session", "embedded_recording", "library_config", "link_runner",
           "live_view", "runner"]

#: The exit codes of a command that pours, for its ``--help`` epilog.
EXIT_CODES = (f"exit codes: {ExitCode.OK:d} ok, {ExitCode.FAILED:d} the pour or campaign "
              f"failed, {ExitCode.USAGE:d} bad arguments or a cell refused (real without "
              f"--real, another geometry), {ExitCode.UNREACHABLE:d} no cell answered within "
              "--connect-timeout")


DEFAULT_STORE = "out/trials.db"
#: ``cell --sim``'s cell name unless given ``--cell``.
DEFAULT_SIM_CELL = "sim"


def client_session(args: argparse.Namespace, cell: str, node: str) -> LinkSession:
    return LinkSession(options.client_session_config(args), cell=cell, node=node)


def admit(info: CellInfo, args: argparse.Namespace) -> CellInfo:
    """Say who answered (one line on stderr) and refuse a real robot cell unless the
    command was given ``--real`` (:class:`CommandError`, exit 2)."""
    print(info.summary(), file=sys.stderr, flush=True)
    if not info.simulated and not getattr(args, "real", False):
        log.warning("cell %s is a real robot: refused without --real", info.name)
        raise CommandError(f"cell {info.name} is a real robot cell (pid {info.pid} on "
                           f"{info.host}): pass --real to pour on it")
    return info


@contextlib.contextmanager
def link_runner(args: argparse.Namespace, cell: str, node: str) -> Iterator[LinkRunner]:
    """A runner on cell ``cell`` over Zenoh, once it answered (``--connect-timeout``)
    and was admitted (:func:`admit`)."""
    with client_session(args, cell, node) as session:
        runner = LinkRunner(session, cell, timeout_s=args.trial_timeout)
        admit(wait_for_cell(runner, timeout_s=args.connect_timeout), args)
        yield runner


#: The cell name of a pool's client session (its token ``pour/pool/alive/<node>``; no
#: controller: never a cell of a pattern).
POOL_SESSION_CELL = "pool"


@contextlib.contextmanager
def cell_pool(args: argparse.Namespace, node: str,
              store: TrialStore | None = None) -> Iterator[CellPool]:
    """The live, idle cells matching ``--cells`` over Zenoh (through ``--router`` or
    ``--connect``), each admitted as :func:`link_runner` admits its cell (its identity on
    stderr, a real robot only with ``--real``) and, with ``store``, checked against its
    library there (:func:`~baxter_pour.campaign.check_cell_matches_library`); a cell
    refused is warned of and not used. Waits for the first cell, saying why, as long as
    it takes (no ``--connect-timeout``: a campaign waits for its cells)."""
    pattern = parse_cells(args.cells)
    if args.cell:
        raise CommandError(f"--cells {args.cells} and --cell {args.cell}: give one (--cells "
                           "pours on every matching cell, --cell on one)")
    if getattr(args, "sim_config", None) is not None:
        raise CommandError(f"--sim-config {args.sim_config} configures the embedded sim "
                           f"cell; the cells of --cells {args.cells} have their own")
    if getattr(args, "view", None) is not None:
        raise CommandError(f"--view shows one cell; with --cells {args.cells}, pour with "
                           "--cell NAME --view to watch one cell")

    def admitted(info: CellInfo) -> None:
        admit(info, args)
        if store is not None:
            check_cell_matches_library(info, store)

    with client_session(args, POOL_SESSION_CELL, node) as session, \
            CellPool(session, pattern, admit=admitted,
                     trial_timeout_s=args.trial_timeout) as pool:
        yield pool


@contextlib.contextmanager
def runner(args: argparse.Namespace, node: str,
           store: TrialStore | None = None) -> Iterator[LinkRunner | CellPool]:
    """The cells matching ``--cells`` (:func:`cell_pool`), the cell named by ``--cell``
    over Zenoh, or an embedded simulated cell (configured by ``--sim-config``, which a
    running cell refuses: it has its own); with ``--view``, its live view
    (:func:`live_view`; ``store``: its library pours are shown from the start) while the
    command runs."""
    if getattr(args, "cells", None):
        with cell_pool(args, node, store) as pool:
            yield pool
        return
    view = view_config_from_args(args)
    if args.cell:
        if getattr(args, "sim_config", None) is not None:
            raise CommandError(f"--sim-config {args.sim_config} configures the embedded "
                               f"sim cell; cell {args.cell} has its own (baxter-pour cell "
                               "--sim --sim-config FILE)")
        with link_runner(args, args.cell, node) as runner, live_view(runner, view, store):
            yield runner
    else:
        sim_config = options.sim_config_from_args(args)
        # --view: the embedded cell publishes its arm's and turntable's states as a
        # `cell --sim` does (without --view it publishes none: nothing changes).
        rate = None
        if view is not None:
            from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ
            rate = SIM_STREAM_RATE_HZ
        with embedded_sim_cell("sim", seed=args.seed, sim_config=sim_config,
                               recording=embedded_recording(args),
                               stream_rate_hz=rate) as runner:
            admit(runner.info, args)
            with live_view(runner, view, store):
                yield runner


@contextlib.contextmanager
def live_view(runner: LinkRunner, config: ViewConfig | None,
              store: TrialStore | None = None) -> Iterator[None]:
    """The live view of the runner's cell (None: off, nothing imported or started), told
    of every pour the runner completes (the learner's library, from the measured library
    pours of this cell in ``store``); prints the URL."""
    if config is None:
        yield
        return
    from baxter_pour.view.live import LiveView, geometry_of  # imports foxglove

    geometry = geometry_of(dict(msgspec.to_builtins(runner.info)))
    with LiveView(runner.session, runner.cell, config, geometry=geometry) as view:
        if store is not None:
            for row in store.trials(role="library", status="measured"):
                if row["cell"] == runner.cell:
                    view.add_pour(row["trial_id"], [row[c] for c in PARAM_COLUMNS],
                                  row["measured_g"], row["status"],
                                  int(row["trial_finished_ns"] or 0))
        print(f"live view of cell {runner.cell}: {view.url} (Foxglove: Open connection → "
              "Foxglove WebSocket)", flush=True)
        runner.on_outcome = view.pour_done
        try:
            yield
        finally:
            runner.on_outcome = None


def embedded_recording(args: argparse.Namespace) -> RecordingConfig | None:
    """How the embedded sim cell records its trials: beside the store
    (``<store>.recordings/<trial_id>.mcap``) unless ``--no-record``, or the
    ``--sim-config`` file's ``[recording]`` says otherwise (off, a size cap, a directory)."""
    if getattr(args, "no_record", False):
        return None
    path = getattr(args, "sim_config", None)
    section = load_sim_recording(path) if path is not None else None
    return recording_config(section, default_directory=recordings_beside(args.store))


def add_real_argument(p: argparse.ArgumentParser) -> None:
    """``--real``: without it a command refuses to pour on a real robot cell."""
    p.add_argument("--real", action="store_true",
                   help="allow pouring on a real robot cell (refused without it: exit 2)")


def add_timeouts(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trial-timeout", type=float, default=300.0, metavar="S",
                   help="seconds to wait for one trial's result (default 300)")
    add_connect_timeout(p)


def add_connect_timeout(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the cell to appear and answer (default 10; "
                        "exit 3 if it does not)")


def add_runner_args(p: argparse.ArgumentParser) -> None:
    """Where a command pours (``--cell``, session, timeouts, ``--real``, store); its
    ``--help`` ends with the exit codes (:data:`EXIT_CODES`) unless it has an epilog."""
    if p.epilog is None:
        p.epilog = EXIT_CODES
    options.add_cell_argument(
        p, required=False,
        help="a running cell (baxter-pour cell ...) to pour with over Zenoh; default: a "
             "simulated cell embedded in this process")
    p.add_argument("--cells", metavar="PATTERN", default=None,
                   help="pour on every live, idle cell matching PATTERN (sim1,sim2 or "
                        "'sim*') through --router/--connect; several cells pour independent "
                        "work at once (instead of --cell)")
    options.add_client_session_arguments(p)
    add_timeouts(p)
    add_real_argument(p)
    p.add_argument("--seed", type=int, default=0, help="embedded sim cell's seed (default 0)")
    options.add_sim_config_argument(p, what="embedded sim cell: ")
    p.add_argument("--store", default=DEFAULT_STORE,
                   help=f"SQLite trial store (default {DEFAULT_STORE}); campaigns resume "
                        "from it")
    p.add_argument("--campaign-name", default=None,
                   help="name of the campaign in the store (resume by reusing it)")
    p.add_argument("--no-record", action="store_true",
                   help="embedded sim cell: record no MCAP files (default: each trial into "
                        "<store>.recordings/<trial_id>.mcap, its path in the trial's row; a "
                        "--cell records where its own config says)")
    add_view_argument(p)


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
                   help="library pours above this many grams are dropped when the cell "
                        f"cannot weigh the bottle (default {defaults.everything_g:g})")
    p.add_argument("--emptied-g", type=float, default=defaults.emptied_g,
                   help="library pours that left less than this many grams in the bottle "
                        f"(weighed by the arm) are dropped (default {defaults.emptied_g:g})")


def library_config(args: argparse.Namespace) -> LibraryConfig:
    return LibraryConfig(pours=args.library_pours, keep=args.library_keep,
                         max_pours=max(LibraryConfig().max_pours, args.library_pours),
                         nothing_g=args.nothing_g, everything_g=args.everything_g,
                         emptied_g=args.emptied_g, seed=args.library_seed)


