"""The command line's option groups, each defined once and shared by every command that
takes it (``baxter-pour trial``, ``plan``, ``sim render``, ``learn``, ``campaign``,
``cell``, ``status``, ``scale`` and the ``bench`` commands).

- tilt: :func:`add_tilt_arguments` / :func:`tilt_from_args` (``--t-f --rate-f --t-s
  --t-r --rate-r``, units and ranges from :data:`~trajectories.tilt.TILT_PARAM_BOUNDS`);
- session: :func:`add_session_arguments` (``--listen``, ``--connect``) with
  :func:`client_session_config` (a client: a free loopback port of its own, connecting to
  a local cell on :data:`DEFAULT_CELL_PORT` unless told otherwise) and
  :func:`server_session_config` (a node others connect to, listening on its port);
- the cell: :func:`add_cell_argument` (``--cell NAME``: always a cell *name*; files are
  ``--geometry FILE`` (:func:`add_geometry_argument`) and ``--config FILE``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from drivers.link.session import SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry
from trajectories.tilt import TILT_PARAM_BOUNDS, TILT_PARAM_NAMES

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_CELL_PORT",
    "DEFAULT_SCALE_PORT",
    "TILT_OPTIONS",
    "Tilt5",
    "add_cell_argument",
    "add_client_session_arguments",
    "add_geometry_argument",
    "add_session_arguments",
    "add_tilt_arguments",
    "client_session_config",
    "geometry_from_args",
    "server_session_config",
    "tilt_from_args",
]

#: The loopback port a cell's controller listens on by default (``baxter-pour cell``), and
#: where the clients (``trial``, ``learn --cell``, ``campaign --cell``, ``status``) look
#: for it unless given ``--connect``.
DEFAULT_CELL_PORT = 7460
#: The loopback port ``baxter-pour scale`` listens on by default.
DEFAULT_SCALE_PORT = 7448

#: The five tilt parameters' options: (option, args attribute, what it is, unit), in
#: :data:`TILT_PARAM_NAMES` order.
TILT_OPTIONS: tuple[tuple[str, str, str, str], ...] = (
    ("--t-f", "t_f", "forward tilt time", "s"),
    ("--rate-f", "rate_f", "forward tilt rate", "rad/s"),
    ("--t-s", "t_s", "steady pouring time", "s"),
    ("--t-r", "t_r", "reverse tilt time", "s"),
    ("--rate-r", "rate_r", "reverse tilt rate", "rad/s"),
)
assert len(TILT_OPTIONS) == len(TILT_PARAM_NAMES)

#: Five tilt parameters in :data:`TILT_PARAM_NAMES` order (s, rad/s, s, s, rad/s).
Tilt5 = tuple[float, float, float, float, float]


def add_tilt_arguments(parser: argparse.ArgumentParser, *,
                       defaults: Tilt5 | None = None) -> None:
    """``--t-f --rate-f --t-s --t-r --rate-r``: required without ``defaults``."""
    group = parser.add_argument_group("tilt parameters (the learner's five numbers)")
    for k, (flag, dest, what, unit) in enumerate(TILT_OPTIONS):
        lo, hi = (float(v) for v in TILT_PARAM_BOUNDS[k])
        text = f"{what}, {unit} [{lo:g}, {hi:g}]"
        if defaults is None:
            group.add_argument(flag, dest=dest, type=float, required=True, help=text)
        else:
            group.add_argument(flag, dest=dest, type=float, default=defaults[k],
                               help=f"{text} (default {defaults[k]:g})")


def tilt_from_args(args: argparse.Namespace) -> Tilt5:
    """The five numbers of :func:`add_tilt_arguments`, as given (not validated: the
    planner or the cell refuses values outside their ranges, naming them)."""
    t_f, rate_f, t_s, t_r, rate_r = (float(getattr(args, dest)) for _, dest, _, _ in
                                     TILT_OPTIONS)
    return t_f, rate_f, t_s, t_r, rate_r


def add_cell_argument(parser: argparse.ArgumentParser, *, required: bool = True,
                      default: str | None = None, help: str | None = None) -> None:
    """``--cell NAME``: the cell's name, as in its keys ``pour/<cell>/...``."""
    parser.add_argument("--cell", metavar="NAME", required=required, default=default,
                        help=help or "cell name (pour/<cell>/...)")


def add_geometry_argument(parser: argparse.ArgumentParser) -> None:
    """``--geometry FILE``: a cell geometry TOML (:class:`~trajectories.cell.CellGeometry`)."""
    parser.add_argument("--geometry", type=Path, default=None, metavar="FILE",
                        help="cell geometry TOML (trajectories.cell.CellGeometry; default: "
                             "the default cell)")


def geometry_from_args(args: argparse.Namespace) -> CellGeometry:
    """The geometry of ``--geometry FILE``, or the default cell."""
    path: Path | None = args.geometry
    return CellGeometry.from_toml(path) if path is not None else CellGeometry()


def add_session_arguments(parser: argparse.ArgumentParser, *, listen_help: str,
                          connect_help: str | None = None) -> None:
    """``--listen ENDPOINT`` and ``--connect ENDPOINT`` (both repeatable)."""
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help=listen_help)
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help=connect_help or "Zenoh endpoint of a peer to connect to, e.g. "
                        f"tcp/127.0.0.1:{DEFAULT_CELL_PORT} (repeatable)")


#: Help of ``--listen`` for a client (:func:`client_session_config`).
CLIENT_LISTEN_HELP = "this client's Zenoh listen endpoint (default: a free loopback port)"
#: Help of ``--connect`` for a client.
CLIENT_CONNECT_HELP = (f"Zenoh endpoint of the cell (default: a local cell, "
                       f"tcp/127.0.0.1:{DEFAULT_CELL_PORT}; repeatable)")


def add_client_session_arguments(parser: argparse.ArgumentParser) -> None:
    """The session options of a client of a cell (see :func:`client_session_config`)."""
    add_session_arguments(parser, listen_help=CLIENT_LISTEN_HELP,
                          connect_help=CLIENT_CONNECT_HELP)


def client_session_config(args: argparse.Namespace) -> SessionConfig:
    """A client's session: ``--listen`` or a free loopback port; ``--connect`` or the
    local cell on :data:`DEFAULT_CELL_PORT` (read when called)."""
    listen = tuple(args.listen or [loopback_endpoint(free_port())])
    connect = tuple(args.connect or [loopback_endpoint(DEFAULT_CELL_PORT)])
    return SessionConfig(listen=listen, connect=connect)


def server_session_config(args: argparse.Namespace, listen_port: int) -> SessionConfig:
    """A serving node's session: ``--listen`` or loopback ``listen_port``; ``--connect``
    or no peers (the clients connect to it)."""
    return SessionConfig(listen=tuple(args.listen or [loopback_endpoint(listen_port)]),
                         connect=tuple(args.connect or ()))
