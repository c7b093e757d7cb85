"""``baxter-pour router``: a Zenoh router in this process (Zenoh's own router mode).

Cells, nodes and clients given ``--router ENDPOINT`` connect to it in client mode and
reach each other through it; routers given each other with ``--connect`` join several
sites into one mesh. The standalone ``zenohd -c FILE`` with the same JSON5 config works
the same (see docs/topologies.md).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from baxter_pour import options
from baxter_pour.commands import serve_until_stopped
from baxter_pour.errors import CommandError, ExitCode
from drivers.link.session import open_router

log = logging.getLogger(__name__)

__all__ = ["register", "run_router"]


def run_router(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise CommandError(f"--duration {args.duration}: must be a positive number of seconds")
    config = options.router_session_config(args)
    options.check_listen_free(config, what="another router?")
    with open_router(config):
        print(f"router listening on {', '.join(config.listen)}", flush=True)
        if config.connect:
            log.info("router: connecting to the router(s) %s", ", ".join(config.connect))
        serve_until_stopped(args.duration)
        log.info("router: stopping")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "router", help="run a Zenoh router (cells and clients connect with --router)",
        description="Run a Zenoh router in this process (Zenoh's router mode; zenohd -c "
                    "FILE with the same config works the same). Cells, nodes and clients "
                    f"reach each other through it with --router {options.ROUTER_EXAMPLE}. "
                    "--connect joins another site's router. Loopback only unless the "
                    "--zenoh-config file authenticates (usrpwd dictionary_file: the lab "
                    "profile; its access_control rules apply here). Prints 'router "
                    "listening on ENDPOINTS' once it listens, then runs until Ctrl-C / "
                    "SIGTERM / --duration. See docs/topologies.md.",
        epilog=f"exit codes: {ExitCode.OK:d} ran until stopped, {ExitCode.USAGE:d} bad "
               "arguments or configuration (e.g. its port in use)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   type=options.endpoint,
                   help=f"Zenoh listen endpoint (default {options.ROUTER_EXAMPLE}; "
                        "repeatable)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   type=options.endpoint,
                   help="another router to connect to (several sites; repeatable)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="a Zenoh configuration file (JSON5, as zenohd -c reads it): usrpwd "
                        "dictionary_file, access_control, TLS; --listen/--connect and "
                        "multicast scouting off are applied on top and a contradicting "
                        "setting (another mode) is refused")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds to run (default: until Ctrl-C / SIGTERM)")
    p.set_defaults(func=run_router)
