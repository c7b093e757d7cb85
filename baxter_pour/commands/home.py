"""``baxter-pour home``: move a running cell's arm home; ``baxter-pour confirm``: answer a
cell's operator step (cup emptied, bottle refilled) from anywhere on the link."""

from __future__ import annotations

import argparse
import getpass
import logging
import socket
from typing import Any

from baxter_pour import options
from baxter_pour.cell.client import confirm_operator, request_home, wait_for_info
from baxter_pour.commands import common
from baxter_pour.errors import ExitCode
from drivers.link import SessionError

log = logging.getLogger(__name__)

__all__ = ["register"]

#: Exit codes of these two commands, for their ``--help``.
_EXIT_CODES = (f"exit codes: {ExitCode.OK:d} done, {ExitCode.FAILED:d} the cell could not "
               f"(it says why), {ExitCode.UNREACHABLE:d} no cell answered within "
               "--connect-timeout")


def run_home(args: argparse.Namespace) -> int:
    with common.client_session(args, args.cell, "home") as session:
        common.admit(wait_for_info(session, args.cell, args.connect_timeout), args)
        try:
            reply = request_home(session, args.cell, timeout_s=args.timeout)
        except SessionError as exc:
            log.error("cell %s: move home failed: %s", args.cell, exc)
            print(f"cell {args.cell}: move home failed: {exc}")
            return int(ExitCode.FAILED)
    print(f"cell {args.cell}: {reply.detail}" if reply.ok
          else f"cell {args.cell}: move home failed: {reply.detail}")
    if not reply.ok:
        log.error("cell %s: move home failed: %s", args.cell, reply.detail)
    return int(ExitCode.OK if reply.ok else ExitCode.FAILED)


def run_confirm(args: argparse.Namespace) -> int:
    operator = args.operator or f"{getpass.getuser()}@{socket.gethostname()}"
    with common.client_session(args, args.cell, "operator") as session:
        wait_for_info(session, args.cell, args.connect_timeout)
        try:
            st = confirm_operator(session, args.cell, operator=operator[:64],
                                  step_id=args.step or "")
        except SessionError as exc:
            log.warning("cell %s: confirmation refused: %s", args.cell, exc)
            print(f"cell {args.cell}: not confirmed: {exc}")
            return int(ExitCode.FAILED)
    print(f"cell {args.cell}: confirmed step {st.step_id} ({st.reason}) as {st.confirmed_by}")
    return int(ExitCode.OK)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "home", help="move a running cell's arm home",
        description="Ask a running cell (baxter-pour cell ...) to move its arm home: a "
                    "jerk-limited move through the cell's watchdog, after any trial it "
                    "is running. A real robot cell needs --real.",
        epilog=_EXIT_CODES)
    options.add_cell_argument(p)
    common.add_connect_timeout(p)
    p.add_argument("--timeout", type=float, default=120.0, metavar="S",
                   help="seconds to wait for the arm to get home")
    common.add_real_argument(p)
    options.add_client_session_arguments(p)
    p.set_defaults(func=run_home)

    p = subparsers.add_parser(
        "confirm", help="confirm a cell's operator step (cup emptied, bottle refilled)",
        description="Between pours a robot cell waits for its operator to empty the cup "
                    "and refill the bottle (its log says so). Answer it from here, over "
                    "Zenoh, when that is done.",
        epilog=_EXIT_CODES)
    options.add_cell_argument(p)
    common.add_connect_timeout(p)
    p.add_argument("--step", default=None,
                   help="the step id to confirm (default: whichever the cell waits for)")
    p.add_argument("--operator", default=None,
                   help="who confirms, for the cell's log (default user@host)")
    options.add_client_session_arguments(p)
    p.set_defaults(func=run_confirm)
