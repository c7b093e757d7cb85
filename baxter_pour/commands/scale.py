"""``baxter-pour scale``: run the CAN scale as a node of a cell."""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
from typing import Any

from baxter_pour.options import (
    DEFAULT_SCALE_PORT,
    add_cell_argument,
    add_session_arguments,
    server_session_config,
)
from drivers.errors import ScaleError
from drivers.link.messages import ScaleState, WeightReading
from drivers.link.session import LinkSession
from drivers.scale.driver import ScaleConfig
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.node import ScaleNode
from drivers.scale.profile import ScaleProfile

log = logging.getLogger(__name__)

__all__ = ["register"]


def run_scale(args: argparse.Namespace) -> int:
    profile = ScaleProfile(node_id=args.node_id, counts_per_gram=args.counts_per_gram,
                           byteorder=args.byteorder)
    config = ScaleConfig(interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                         profile=profile, period_s=args.period)
    if args.emulate is not None and args.interface != "virtual":
        raise ScaleError("--emulate needs --interface virtual")
    stop = threading.Event()
    last_state: list[str] = []

    def report(r: WeightReading) -> None:
        if not last_state or last_state[0] != r.state:
            # The node's running output: one line per change of state; a fault is also
            # logged with its reason.
            print(f"scale: {r.state} {r.grams:.2f} g {r.detail}".rstrip(), flush=True)
            if r.state not in (ScaleState.OK, ScaleState.UNSTABLE):
                log.warning("scale %s: %s %s", args.cell, r.state, r.detail)
            last_state[:] = [r.state]

    with contextlib.ExitStack() as stack:
        if args.emulate is not None:
            dev = stack.enter_context(EmulatedTransmitter(TransmitterConfig.exact(
                profile, can_channel=args.channel or "baxter-pour-scale",
                rate_hz=1.0 / args.period), real_time=True))
            dev.set_load(args.emulate)
        session = stack.enter_context(LinkSession(
            server_session_config(args, DEFAULT_SCALE_PORT), cell=args.cell, node="scale"))
        node = stack.enter_context(ScaleNode(config, session, args.cell, on_reading=report))
        with contextlib.suppress(KeyboardInterrupt):
            stop.wait(args.duration)
        print(f"scale: published {node.published} readings")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("scale", help="run the CAN scale driver as a node of a cell")
    p.add_argument("--interface", default=None,
                   help="python-can interface (socketcan, virtual, ...; default: python-can's "
                        "config/env)")
    p.add_argument("--channel", default=None, help="python-can channel (can0, ...)")
    p.add_argument("--bitrate", type=int, default=None)
    p.add_argument("--node-id", type=int, default=1, help="CANopen node id (default 1)")
    p.add_argument("--counts-per-gram", type=float, default=100.0)
    p.add_argument("--byteorder", choices=("little", "big"), default="little")
    p.add_argument("--period", type=float, default=0.02,
                   help="transmitter frame period, s (stale after 3; default 0.02)")
    p.add_argument("--emulate", type=float, default=None, metavar="GRAMS",
                   help="with --interface virtual: also run an emulated scale with this load")
    p.add_argument("--duration", type=float, default=None, help="seconds to run (default: ever)")
    add_cell_argument(p)
    add_session_arguments(p, listen_help=f"Zenoh listen endpoint, loopback only (default "
                                         f"tcp/127.0.0.1:{DEFAULT_SCALE_PORT})")
    p.set_defaults(func=run_scale)
