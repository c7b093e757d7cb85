"""``baxter-pour scale``: run the CAN scale as a node of a cell."""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
from typing import Any

from baxter_pour.errors import CommandError
from baxter_pour.options import (
    DEFAULT_SCALE_PORT,
    add_cell_argument,
    add_session_arguments,
    server_session_config,
)
from drivers.link.messages import ScaleState, WeightReading
from drivers.link.session import LinkSession
from drivers.scale.driver import ScaleConfig
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.node import ScaleNode
from drivers.scale.profile import ScaleProfile

log = logging.getLogger(__name__)

__all__ = ["register"]


def scale_config(args: argparse.Namespace) -> tuple[ScaleConfig, TransmitterConfig | None]:
    """The driver's config, and with ``--emulate`` the emulated transmitter's, from which
    the driver's bus, channel, profile and period then derive (one channel for both)."""
    profile = ScaleProfile(node_id=args.node_id, counts_per_gram=args.counts_per_gram,
                           byteorder=args.byteorder)
    if args.emulate is None:
        return ScaleConfig(interface=args.interface, channel=args.channel,
                           bitrate=args.bitrate, profile=profile, period_s=args.period), None
    if args.interface != "virtual":
        raise CommandError(f"--emulate needs --interface virtual (got --interface "
                           f"{args.interface})")
    channel = {} if args.channel is None else {"can_channel": args.channel}
    transmitter = TransmitterConfig.exact(profile, rate_hz=1.0 / args.period, **channel)
    return transmitter.driver_config(bitrate=args.bitrate), transmitter


def run_scale(args: argparse.Namespace) -> int:
    config, transmitter = scale_config(args)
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
        if transmitter is not None:
            # Boots pre-operational; the driver's NMT start (on opening) starts it.
            dev = stack.enter_context(EmulatedTransmitter(transmitter, real_time=True))
            dev.set_load(args.emulate)
            log.info("scale %s: emulated transmitter on virtual channel %s, %g g", args.cell,
                     transmitter.can_channel, args.emulate)
        session = stack.enter_context(LinkSession(
            server_session_config(args, DEFAULT_SCALE_PORT), cell=args.cell, node="scale"))
        node = stack.enter_context(ScaleNode(config, session, args.cell, on_reading=report))
        with contextlib.suppress(KeyboardInterrupt):
            stop.wait(args.duration)
        print(f"scale: published {node.published} readings")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "scale", help="run the CAN scale driver as a node of a cell",
        description="Reads the CANopen weighing transmitter over python-can and publishes "
                    "its readings on pour/<cell>/scale/weight; prints one line per change "
                    "of the scale's state. With --interface virtual --emulate GRAMS it also "
                    "runs an emulated transmitter on the same virtual channel (no hardware).")
    p.add_argument("--interface", default=None,
                   help="python-can interface (socketcan, virtual, ...; default: python-can's "
                        "config/env)")
    p.add_argument("--channel", default=None,
                   help="python-can channel (can0, ...; with --emulate: the emulator's "
                        "virtual channel by default)")
    p.add_argument("--bitrate", type=int, default=None, metavar="BIT_S",
                   help="CAN bitrate, bit/s (SocketCAN: set with ip link instead)")
    p.add_argument("--node-id", type=int, default=1, help="CANopen node id")
    p.add_argument("--counts-per-gram", type=float, default=100.0,
                   help="transmitter counts per g")
    p.add_argument("--byteorder", choices=("little", "big"), default="little",
                   help="byte order of the weight in the PDO")
    p.add_argument("--period", type=float, default=0.02, metavar="S",
                   help="transmitter frame period, s (stale after 3)")
    p.add_argument("--emulate", type=float, default=None, metavar="GRAMS",
                   help="with --interface virtual: also run an emulated scale with this "
                        "load, g")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds to run (default: until Ctrl-C)")
    add_cell_argument(p)
    add_session_arguments(p, listen_help=f"Zenoh listen endpoint, loopback only (default "
                                         f"tcp/127.0.0.1:{DEFAULT_SCALE_PORT})")
    p.set_defaults(func=run_scale)
