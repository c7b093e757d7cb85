"""Commands of the closed loop: ``cell``, ``trial``, ``learn``, ``campaign``, ``trials``.

Clients (``trial``, ``learn --cell``, ``campaign --cell``, like ``status``) find a local
cell on :data:`~baxter_pour.options.DEFAULT_CELL_PORT` unless given ``--connect``;
``cell --sim`` listens there by default.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import signal
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from baxter_pour import options
from baxter_pour.campaign import (
    LibraryConfig,
    LinkRunner,
    embedded_sim_cell,
    ensure_library,
    fig2_targets,
    format_table,
    recorded_trial,
    run_fig2,
    run_fig3,
    run_search,
    wait_for_cell,
    write_report,
)
from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ
from baxter_pour.errors import CampaignError, CommandError
from baxter_pour.progress import note
from baxter_pour.store import TRIAL_COLUMNS, TrialStore
from drivers.link.session import LinkSession
from trajectories.tilt import TILT_PARAM_NAMES

log = logging.getLogger(__name__)

__all__ = ["register"]

DEFAULT_STORE = "out/trials.db"
#: ``cell --sim``'s cell name unless given ``--cell``.
DEFAULT_SIM_CELL = "sim"


def _client_session(args: argparse.Namespace, cell: str, node: str) -> LinkSession:
    return LinkSession(options.client_session_config(args), cell=cell, node=node)


@contextlib.contextmanager
def _runner(args: argparse.Namespace, node: str) -> Iterator[LinkRunner]:
    """The cell named by ``--cell`` over Zenoh, or an embedded simulated cell."""
    if args.cell:
        with _client_session(args, args.cell, node) as session:
            runner = LinkRunner(session, args.cell, timeout_s=args.trial_timeout)
            wait_for_cell(runner, timeout_s=args.connect_timeout)
            yield runner
    else:
        with embedded_sim_cell("sim", seed=args.seed) as runner:
            yield runner


def _add_timeouts(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trial-timeout", type=float, default=300.0, metavar="S",
                   help="seconds to wait for one trial's result (default 300)")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the cell to answer (default 10)")


def _add_runner_args(p: argparse.ArgumentParser) -> None:
    options.add_cell_argument(
        p, required=False,
        help="a running cell (baxter-pour cell ...) to pour with over Zenoh; default: a "
             "simulated cell embedded in this process")
    options.add_client_session_arguments(p)
    _add_timeouts(p)
    p.add_argument("--seed", type=int, default=0, help="embedded sim cell's seed (default 0)")
    p.add_argument("--store", default=DEFAULT_STORE,
                   help=f"SQLite trial store (default {DEFAULT_STORE}); campaigns resume "
                        "from it")
    p.add_argument("--campaign-name", default=None,
                   help="name of the campaign in the store (resume by reusing it)")


def _add_library_args(p: argparse.ArgumentParser, *, pours: int, keep: int | None) -> None:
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


def _library(args: argparse.Namespace) -> LibraryConfig:
    return LibraryConfig(pours=args.library_pours, keep=args.library_keep,
                         max_pours=max(LibraryConfig().max_pours, args.library_pours),
                         nothing_g=args.nothing_g, everything_g=args.everything_g,
                         seed=args.library_seed)


# --------------------------------------------------------------------------- learn


def run_learn(args: argparse.Namespace) -> int:
    if not args.tol > 0:
        raise CampaignError(f"--tol must be > 0 g, got {args.tol}")
    campaign = args.campaign_name or f"learn-{args.method}"
    with TrialStore(args.store) as store, _runner(args, "learn") as runner:
        if store.recovered:
            log.warning("store: %d interrupted trial(s) from a killed run marked "
                        "interrupted (not used)", len(store.recovered))
        lib = ensure_library(store, runner, _library(args), campaign=campaign)
        search = f"{args.method}/tol={args.tol:g}/target={args.target:.1f}"
        note(f"learning target {args.target:g} g ± {args.tol:g} g with {args.method} "
             f"(cell {runner.cell}, store {args.store})")
        s = run_search(store, runner, lib.X, lib.y, target_g=args.target, tol_g=args.tol,
                       method=args.method, campaign=campaign, search=search,
                       max_pours=args.max_pours)
    row = {"target_g": s.target_g, "tol_g": s.tol_g, "method": s.method,
           "library": s.library_size, "pours": s.pours, "hit": s.success,
           "best_g": s.best_g if s.best_g is not None else float("nan"),
           "error_g": (s.best_g - s.target_g) if s.best_g is not None else float("nan")}
    print()
    print(format_table([row], list(row)))
    if s.best_params is not None:
        print("best parameters: " + ", ".join(
            f"{n} = {v:.4f}" for n, v in zip(TILT_PARAM_NAMES, s.best_params, strict=True)))
    if not s.success:
        print(f"no pour within tolerance: {s.reason}")
        return 1
    return 0


# --------------------------------------------------------------------------- campaign


def run_campaign(args: argparse.Namespace) -> int:
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in ("local", "gpr"):
            raise CampaignError(f"--methods: unknown method {m!r}; use local and/or gpr")
    targets = fig2_targets(args.targets, args.low, args.high)
    campaign = args.campaign_name or f"{args.protocol}"
    out = Path(args.out)
    with TrialStore(args.store) as store, _runner(args, "campaign") as runner:
        if args.protocol == "fig2":
            tols = [float(t) for t in args.tols.split(",")]
            report = run_fig2(store, runner, _library(args), campaign=campaign,
                              methods=methods, tols_g=tols, targets_g=targets,
                              max_pours=args.max_pours)
        else:
            report = run_fig3(store, runner, _library(args), campaign=campaign,
                              methods=methods, tol_g=args.tol, targets_g=targets,
                              repeats=args.repeats, max_pours=args.max_pours)
    report["store"] = args.store
    rows = report["summary"]
    if args.protocol == "fig2":
        by = {(r["method"], r["tol_g"]): r for r in rows}
        for r in rows:
            g = by.get(("gpr", r["tol_g"]))
            r["vs_gpr"] = (r["mean_pours"] / g["mean_pours"]
                           if g and g["mean_pours"] > 0 and r["method"] != "gpr" else float("nan"))
        cols = ["method", "tol_g", "targets", "hits", "mean_pours", "max_pours", "vs_gpr"]
    else:
        cols = ["method", "tol_g", "library_from", "library_to", "targets", "hits",
                "mean_pours"]
    paths = write_report(report, out)
    print()
    print(f"{args.protocol}: library of {report['library_kept']} pours "
          f"({report['library_drawn']} drawn), {len(targets)} targets "
          f"{targets[0]:.0f}-{targets[-1]:.0f} g")
    print(format_table(rows, cols))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


# --------------------------------------------------------------------------- trial


def run_trial_cmd(args: argparse.Namespace) -> int:
    params = list(options.tilt_from_args(args))
    with contextlib.ExitStack() as stack:
        store = stack.enter_context(TrialStore(args.store)) if args.store else None
        session = stack.enter_context(_client_session(args, args.cell, "teleop"))
        runner = LinkRunner(session, args.cell, timeout_s=args.trial_timeout)
        wait_for_cell(runner, timeout_s=args.connect_timeout)
        if store is not None:
            out = recorded_trial(store, runner, params, role="teleop", campaign="teleop",
                                 search=None, target_g=args.target, tol_g=None)
        else:
            out = runner.run(uuid.uuid4().hex, params, args.target or 0.0, {"role": "teleop"})
    if args.json:
        print(json.dumps({
            "status": out.status.value, "measured_g": out.measured_g, "reason": out.reason,
            "params": dict(zip(TILT_PARAM_NAMES, params, strict=True)),
            "scale_state": out.scale_state, "tracking_error_rad": (
                out.tracking_error_rad if out.tracking_error_rad == out.tracking_error_rad
                else None),
            "plan_digest": out.plan_digest, "timings_s": out.timings_s,
            "simulated": out.simulated,
        }))
    elif out.ok:
        print(f"measured {out.measured_g:.1f} g (scale {out.scale_state}, tracking error "
              f"{out.tracking_error_rad:.4f} rad, {out.timings_s.get('total', 0):.2f} s)")
    else:
        print(f"trial {out.status.value}: {out.reason}")
    return 0 if out.ok else 1


# --------------------------------------------------------------------------- cell


def run_cell(args: argparse.Namespace) -> int:
    from baxter_pour.cell import Cell, CellController, RobotCell, RobotCellConfig, SimCell

    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        cell: Cell
        if args.robot:
            if args.config is None:
                raise CommandError("cell --robot needs --config FILE (the robot cell's TOML; "
                                   "see baxter_pour/examples/robot-cell.toml)")
            if args.geometry is not None:
                raise CommandError("cell --robot takes its geometry from its --config file")
            rc = RobotCellConfig.from_toml(args.config)
            if args.cell is not None and args.cell != rc.name:
                raise CommandError(f"--cell {args.cell!r} is not the name in {args.config} "
                                   f"({rc.name!r})")
            scfg = dataclasses.replace(rc.session_config(),
                                       listen=tuple(args.listen or rc.listen),
                                       connect=tuple(args.connect or rc.connect))
            session = stack.enter_context(LinkSession(scfg, cell=rc.name, node="controller"))
            cell = stack.enter_context(RobotCell(rc, session))
        else:
            if args.config is not None:
                raise CommandError("--config FILE is the robot cell's: use it with --robot")
            name = args.cell or DEFAULT_SIM_CELL
            session = stack.enter_context(LinkSession(
                options.server_session_config(args, options.DEFAULT_CELL_PORT), cell=name,
                node="controller"))
            geometry = options.geometry_from_args(args) if args.geometry else None
            cell = stack.enter_context(SimCell(name, geometry, seed=args.seed,
                                               session=session,
                                               stream_rate_hz=args.stream_rate_hz))
        store = stack.enter_context(TrialStore(args.store)) if args.store else None
        controller = stack.enter_context(CellController(cell, session, store))
        kind = "simulated" if cell.simulated else "robot"
        print(f"cell {cell.name} ({kind}) serving pour/{cell.name}/trial on "
              f"{', '.join(session.config.listen)}", flush=True)
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        try:
            with contextlib.suppress(KeyboardInterrupt):
                stop.wait(args.duration)
        finally:
            signal.signal(signal.SIGTERM, previous)
        print(f"cell {cell.name}: served {controller.served} trial(s)", flush=True)
        if controller.errors:
            log.error("cell %s: %d request(s) ended in an error (each logged above)",
                      cell.name, len(controller.errors))
    return 0


# --------------------------------------------------------------------------- trials


def run_trials(args: argparse.Namespace) -> int:
    if not Path(args.store).exists():
        raise FileNotFoundError(f"no trial store at {args.store}; run a campaign first or "
                                "pass --store PATH")
    with TrialStore(args.store) as store:
        if args.action == "export":
            if not args.out:
                raise CampaignError("trials export needs --out FILE.csv or FILE.json")
            out = Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            if out.suffix == ".json":
                store.export_json(out)
            elif out.suffix == ".csv":
                store.export_csv(out)
            else:
                raise CampaignError(f"--out {out}: use a .csv or .json file name")
            print(f"wrote {store.count()} trials to {out}")
            return 0
        rows = store.trials(campaign=args.campaign, status=args.status)
        shown = [{
            "id": r["id"], "campaign": r["campaign"] or "", "role": r["role"],
            "search": r["search"] or "", "status": r["status"],
            "grams": r["measured_g"] if r["measured_g"] is not None else float("nan"),
            "params": " ".join(f"{v:.3f}" for v in r.params),
            "sim": "yes" if r["simulated"] else "no",
            "reason": (r["reason"] or "")[:60],
        } for r in rows[-args.last:]]
        print(format_table(shown, ["id", "campaign", "role", "search", "status", "grams",
                                   "params", "sim", "reason"]))
        print(f"{len(rows)} trial(s); columns of an export: {len(TRIAL_COLUMNS)}")
    return 0


# --------------------------------------------------------------------------- register


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "learn", help="learn the pour of a target mass (the main job)",
        description="Pour until the scale reads within --tol grams of --target: an initial "
                    "random library if the store has none, then the learner. Without --cell "
                    "a simulated cell runs in this process behind a loopback Zenoh session.")
    p.add_argument("--target", type=float, required=True, help="target mass, grams")
    p.add_argument("--tol", type=float, default=20.0, help="success tolerance, grams "
                                                         "(default 20)")
    p.add_argument("--method", choices=("local", "gpr"), default="local",
                   help="local models (the paper's) or the greedy GPR baseline")
    p.add_argument("--max-pours", type=int, default=20,
                   help="give up after this many learner pours (default 20)")
    _add_runner_args(p)
    _add_library_args(p, pours=40, keep=None)
    p.set_defaults(func=run_learn)

    p = subparsers.add_parser(
        "campaign", help="reproduce the paper's Baxter experiments (Fig. 2 / Fig. 3)",
        description="fig2: 12 targets over 100-400 g at tolerances 10/20/30 g, each from the "
                    "same initial library. fig3: the targets in turn at 20 g, every earlier "
                    "pour kept. Writes a JSON report and a PNG plot to --out.")
    p.add_argument("--protocol", choices=("fig2", "fig3"), required=True)
    p.add_argument("--methods", default="local,gpr",
                   help="comma-separated: local, gpr (default local,gpr)")
    p.add_argument("--tols", default="10,20,30", help="fig2 tolerances, grams (default 10,20,30)")
    p.add_argument("--tol", type=float, default=20.0, help="fig3 tolerance, grams (default 20)")
    p.add_argument("--targets", type=int, default=12, help="number of targets (default 12)")
    p.add_argument("--low", type=float, default=100.0, help="lowest target, grams (default 100)")
    p.add_argument("--high", type=float, default=400.0, help="highest target, grams "
                                                            "(default 400)")
    p.add_argument("--repeats", type=int, default=2, help="fig3 repeats (default 2)")
    p.add_argument("--max-pours", type=int, default=20,
                   help="per target, give up after this many pours (default 20)")
    p.add_argument("--out", default="out/campaign", help="report directory (default "
                                                         "out/campaign)")
    _add_runner_args(p)
    _add_library_args(p, pours=40, keep=37)
    p.set_defaults(func=run_campaign)

    p = subparsers.add_parser(
        "trial", help="teleoperate one pour over Zenoh and print the result",
        description="Send the five tilt parameters to a running cell's trial service.")
    options.add_cell_argument(p)
    options.add_tilt_arguments(p)
    p.add_argument("--target", type=float, default=None, help="target mass, grams (recorded)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON line")
    p.add_argument("--store", default=None, help="also record the trial in this trial store")
    _add_timeouts(p)
    options.add_client_session_arguments(p)
    p.set_defaults(func=run_trial_cmd)

    p = subparsers.add_parser(
        "cell", help="serve a cell's trial service (simulated or the robot)",
        description="Serve pour/<cell>/trial. --sim: the MuJoCo cell in this process "
                    f"(listening on tcp/127.0.0.1:{options.DEFAULT_CELL_PORT} by default, "
                    "where the clients look for a local cell). --robot --config FILE: "
                    "Baxter via zenoh-bridge-ros1 and the CAN scale, configured by a TOML "
                    "file (see baxter_pour.cell.RobotCellConfig).")
    kind = p.add_mutually_exclusive_group(required=True)
    kind.add_argument("--sim", action="store_true", help="serve a simulated cell")
    kind.add_argument("--robot", action="store_true",
                      help="serve the robot cell of --config FILE")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="--robot: the robot cell's config (TOML, e.g. "
                        "baxter_pour/examples/robot-cell.toml)")
    options.add_cell_argument(p, required=False,
                              help=f"--sim: cell name (default {DEFAULT_SIM_CELL}); --robot: "
                                   "the config's name (checked if given)")
    options.add_geometry_argument(p)
    p.add_argument("--seed", type=int, default=0, help="--sim: the sim's seed (default 0)")
    p.add_argument("--stream-rate-hz", type=float, default=SIM_STREAM_RATE_HZ, metavar="HZ",
                   help="--sim: between trials, publish the arm's and turntable's states at "
                        f"this rate, Hz (default {SIM_STREAM_RATE_HZ:g})")
    p.add_argument("--store", default=None, help="record every served trial in this store")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to serve (default: until Ctrl-C / SIGTERM)")
    options.add_session_arguments(
        p, listen_help=f"Zenoh listen endpoint (default tcp/127.0.0.1:"
                       f"{options.DEFAULT_CELL_PORT}; --robot: the config's)")
    p.set_defaults(func=run_cell)

    p = subparsers.add_parser("trials", help="list or export the trial store")
    p.add_argument("action", choices=("list", "export"), nargs="?", default="list")
    p.add_argument("--store", default=DEFAULT_STORE, help=f"trial store (default {DEFAULT_STORE})")
    p.add_argument("--campaign", default=None, help="only this campaign")
    p.add_argument("--status", default=None,
                   choices=("started", "measured", "failed", "interrupted"))
    p.add_argument("--last", type=int, default=50, help="list the last N (default 50)")
    p.add_argument("--out", default=None, help="export: FILE.csv or FILE.json")
    p.set_defaults(func=run_trials)
