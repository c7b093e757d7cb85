"""``baxter-pour cell``: serve a cell's trial service (the simulated cell or the robot)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import sys
from pathlib import Path
from typing import Any

from baxter_pour import options
from baxter_pour.cell.recordings import (
    DEFAULT_DIRECTORY,
    RecordingSection,
    recording_config,
    recordings_beside,
)
from baxter_pour.cell.service import MAX_REQUEST_BYTES, MAX_WAITING
from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ, load_sim_recording
from baxter_pour.commands import common, serve_until_stopped
from baxter_pour.errors import CommandError, ExitCode
from baxter_pour.store import TrialStore
from baxter_pour.view import add_view_argument, view_config_from_args
from drivers.link.session import LinkSession, SessionConfig

log = logging.getLogger(__name__)

__all__ = ["register"]


def _open_session(config: SessionConfig, cell: str) -> LinkSession:
    options.check_listen_free(config)
    return LinkSession(config, cell=cell, node="controller")


def run_cell(args: argparse.Namespace) -> int:
    from baxter_pour.cell import Cell, CellController, RobotCell, RobotCellConfig, SimCell

    if args.max_request_bytes < 1:
        raise CommandError(f"--max-request-bytes {args.max_request_bytes}: must be at least 1")
    if args.max_waiting < 0:
        raise CommandError(f"--max-waiting {args.max_waiting}: must be at least 0")
    with contextlib.ExitStack() as stack:
        cell: Cell
        section: RecordingSection | None
        if args.robot:
            if args.config is None:
                raise CommandError("cell --robot needs --config FILE (the robot cell's TOML; "
                                   "see baxter_pour/examples/robot-cell.toml)")
            if args.geometry is not None:
                raise CommandError("cell --robot takes its geometry from its --config file")
            if args.sim_config is not None:
                raise CommandError(f"--sim-config {args.sim_config} is a simulated cell's: "
                                   "use it with --sim")
            rc = RobotCellConfig.from_toml(args.config)
            section = rc.recording
            if args.cell is not None and args.cell != rc.name:
                raise CommandError(f"--cell {args.cell!r} is not the name in {args.config} "
                                   f"({rc.name!r})")
            scfg = options.route(dataclasses.replace(
                rc.session_config(), listen=tuple(args.listen or rc.listen),
                connect=tuple(args.connect or rc.connect),
                zenoh_config=args.zenoh_config or rc.zenoh_config), args)
            session = stack.enter_context(_open_session(scfg, rc.name))
            # The operator confirms each step between pours with Enter here (when this runs
            # in a terminal) or with `baxter-pour confirm` over Zenoh.
            terminal = sys.stdin if sys.stdin is not None and sys.stdin.isatty() else None
            cell = stack.enter_context(RobotCell(rc, session, terminal=terminal))
        else:
            if args.config is not None:
                raise CommandError("--config FILE is the robot cell's: use it with --robot")
            name = args.cell or common.DEFAULT_SIM_CELL
            sim_config = options.sim_config_from_args(args)  # checked before serving
            section = load_sim_recording(args.sim_config) if args.sim_config else None
            session = stack.enter_context(_open_session(
                options.server_session_config(args, options.DEFAULT_CELL_PORT), name))
            geometry = options.geometry_from_args(args) if args.geometry else None
            cell = stack.enter_context(SimCell(name, geometry, seed=args.seed,
                                               session=session,
                                               sim_config=sim_config,
                                               stream_rate_hz=args.stream_rate_hz))
        store = stack.enter_context(TrialStore(args.store)) if args.store else None
        recording = None if args.no_record else recording_config(
            section, default_directory=(recordings_beside(args.store) if args.store
                                        else DEFAULT_DIRECTORY))
        controller = stack.enter_context(CellController(
            cell, session, store, max_request_bytes=args.max_request_bytes,
            max_waiting=args.max_waiting, recording=recording))
        kind = "simulated" if cell.simulated else "robot"
        where = (", ".join(session.config.listen) if session.config.mode != "client"
                 else "router " + ", ".join(session.config.connect))
        print(f"cell {cell.name} ({kind}) serving pour/{cell.name}/trial on {where}",
              flush=True)
        print(f"cell {cell.name}: " + (f"recording each trial into "
                                       f"{controller.recordings_dir}/<trial_id>.mcap"
                                       if controller.recordings_dir is not None
                                       else "recording nothing"), flush=True)
        view_config = view_config_from_args(args)
        if view_config is not None:  # only then is foxglove imported
            from baxter_pour.view.live import LiveView

            view = stack.enter_context(LiveView(session, cell.name, view_config,
                                                geometry=cell.geometry))
            print(f"live view of cell {cell.name}: {view.url} (Foxglove: Open connection "
                  "→ Foxglove WebSocket)", flush=True)
        serve_until_stopped(args.duration)
        print(f"cell {cell.name}: served {controller.served} trial(s)", flush=True)
        if controller.error_count:
            log.error("cell %s: %d request(s) ended in an error (each logged above)",
                      cell.name, controller.error_count)
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "cell", help="serve a cell's trial service (simulated or the robot)",
        description="Serve pour/<cell>/trial. --sim: the MuJoCo cell in this process "
                    f"(listening on tcp/127.0.0.1:{options.DEFAULT_CELL_PORT} by default, "
                    "where the clients look for a local cell). --robot --config FILE: "
                    "Baxter via zenoh-bridge-ros1 and the CAN scale, configured by a TOML "
                    "file (see baxter_pour.cell.RobotCellConfig). It answers pour/<cell>/info "
                    "with who it is, and publishes the arm, scale and turntable streams.",
        epilog=f"exit codes: {ExitCode.OK:d} served until stopped, {ExitCode.USAGE:d} bad "
               "arguments or configuration (e.g. its port in use)")
    kind = p.add_mutually_exclusive_group(required=True)
    kind.add_argument("--sim", action="store_true", help="serve a simulated cell")
    kind.add_argument("--robot", action="store_true",
                      help="serve the robot cell of --config FILE")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="--robot: the robot cell's config (TOML, e.g. "
                        "baxter_pour/examples/robot-cell.toml)")
    options.add_cell_argument(p, required=False,
                              help=f"--sim: cell name (default {common.DEFAULT_SIM_CELL}); "
                                   "--robot: the config's name (checked if given)")
    options.add_geometry_argument(p)
    options.add_sim_config_argument(p, what="--sim: ")
    p.add_argument("--seed", type=int, default=0, help="--sim: the sim's seed (default 0)")
    p.add_argument("--stream-rate-hz", type=float, default=SIM_STREAM_RATE_HZ, metavar="HZ",
                   help="--sim: publish the arm's and turntable's states at this rate, Hz "
                        "of sim time, between trials and during them (default "
                        f"{SIM_STREAM_RATE_HZ:g})")
    p.add_argument("--store", default=None, help="record every served trial in this store")
    p.add_argument("--no-record", action="store_true",
                   help="record no MCAP files (default: each trial into <dir>/<trial_id>.mcap, "
                        "<dir> being the config's [recording] directory, else "
                        "<store>.recordings beside --store, else ./recordings)")
    p.add_argument("--max-request-bytes", type=int, default=MAX_REQUEST_BYTES, metavar="N",
                   help="refuse a trial request larger than this, bytes, before decoding it "
                        f"(default {MAX_REQUEST_BYTES})")
    p.add_argument("--max-waiting", type=int, default=MAX_WAITING, metavar="N",
                   help="trials that may wait behind the running one; more are answered "
                        f"busy at once (default {MAX_WAITING})")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to serve (default: until Ctrl-C / SIGTERM)")
    add_view_argument(p)
    options.add_session_arguments(
        p, listen_help=f"Zenoh listen endpoint (default tcp/127.0.0.1:"
                       f"{options.DEFAULT_CELL_PORT}; --robot: the config's)")
    p.set_defaults(func=run_cell)
