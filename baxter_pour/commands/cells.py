"""``baxter-pour cells``: the cells served where this client's session reaches (through
a router with ``--router``, or the peers of ``--connect``), one line each: name, kind
(simulated or REAL), geometry digest (8 hex characters), software version, state (idle,
busy, preparing, closing), host and pid; ``--json``: their info records.

A cell is listed while its controller's liveliness token is alive and its info record
answers (:func:`~baxter_pour.cell.directory.find_cells`); ``--cells PATTERN`` keeps those
matching (``sim1,sim2``, ``'sim*'``). Exit codes: 0 a cell was found, 2 a bad pattern or
option, 3 none matched within ``--timeout``.
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

import msgspec

from baxter_pour.cell.directory import ANY_CELL, find_cells, parse_cells
from baxter_pour.errors import CellUnreachable, ExitCode
from baxter_pour.options import add_client_session_arguments, client_session_config
from drivers.link.messages import CellInfo
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["COLUMNS", "cell_row", "format_cells", "register"]

#: The table's columns, in order.
COLUMNS: tuple[str, ...] = ("name", "kind", "geometry", "version", "state", "host", "pid")
#: The node name of this command's session (its liveliness token: pour/cells/alive/list).
_SESSION_CELL, _SESSION_NODE = "cells", "list"


def cell_row(info: CellInfo) -> dict[str, Any]:
    """One table row of ``info`` (:data:`COLUMNS`)."""
    return {"name": info.name, "kind": "simulated" if info.simulated else "REAL",
            "geometry": info.geometry_digest[:8], "version": info.version,
            "state": info.state, "host": info.host, "pid": info.pid}


def format_cells(rows: list[dict[str, Any]]) -> str:
    """``rows`` (:func:`cell_row`) as a text table under a header line: text columns
    left-aligned, the pid right-aligned."""
    body = [[str(r[c]) for c in COLUMNS] for r in rows]
    widths = [max(len(c), *(len(b[k]) for b in body)) for k, c in enumerate(COLUMNS)]

    def line(values: list[str]) -> str:
        return "  ".join(v.rjust(w) if c == "pid" else v.ljust(w)
                         for v, w, c in zip(values, widths, COLUMNS, strict=True)).rstrip()

    return "\n".join([line(list(COLUMNS)), line(["-" * w for w in widths]),
                      *(line(b) for b in body)])


def run_cells(args: argparse.Namespace) -> int:
    pattern = parse_cells(args.cells)
    config = client_session_config(args)
    with LinkSession(config, cell=_SESSION_CELL, node=_SESSION_NODE) as session:
        found = find_cells(session, pattern, timeout_s=args.timeout)
    if not found:
        endpoints = ", ".join(config.connect) or "no --connect endpoint"
        which = "no cell" if pattern.is_any else f"no cell matching {pattern.text!r}"
        log.info("%s at %s within %.1f s", which, endpoints, args.timeout)
        start = ("baxter-pour cell --sim --cell sim1"
                 + (f" --router {config.connect[0]}" if config.mode == "client"
                    and config.connect else ""))
        raise CellUnreachable(
            f"{which} at {endpoints} within {args.timeout:g} s (start one with "
            f"`{start}`, or wait longer with --timeout S)")
    if args.json:
        print(json.dumps([msgspec.to_builtins(info) for info in found], indent=2))
    else:
        print(format_cells([cell_row(info) for info in found]))
    return int(ExitCode.OK)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} is not a positive, finite number of "
                                         "seconds")
    return value


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "cells", help="list the cells served through the router or the peers reached",
        description="Finds the cells whose controller is alive where this client's "
                    "session reaches (through --router, or the peers of --connect) and "
                    "asks each who it is (pour/<cell>/info): name, kind (simulated or "
                    "REAL), geometry digest, software version, state (idle, busy, "
                    "preparing, closing), host and pid.",
        epilog=f"exit codes: {ExitCode.OK:d} a cell was found, {ExitCode.USAGE:d} bad "
               f"arguments (e.g. a bad --cells pattern), {ExitCode.UNREACHABLE:d} no "
               "matching cell answered within --timeout")
    parser.add_argument("--cells", default=ANY_CELL, metavar="PATTERN",
                        help="which cells: names and globs, comma-separated, key-expression "
                             "style (sim1,sim2 or 'sim*'; * inside a name is any characters)")
    parser.add_argument("--json", action="store_true",
                        help="print the cells' info records as a JSON list")
    parser.add_argument("--timeout", type=_positive_seconds, default=1.0, metavar="S",
                        help="at most this many seconds for the cells' tokens, then for "
                             "each info record")
    add_client_session_arguments(parser)
    parser.set_defaults(func=run_cells)
