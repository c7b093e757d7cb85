"""``baxter-pour scale``: run the CANopen scale as a node of a cell."""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
from pathlib import Path
from typing import Any

from baxter_pour.errors import CommandError
from baxter_pour.options import (
    DEFAULT_SCALE_PORT,
    add_cell_argument,
    add_session_arguments,
    server_session_config,
)
from drivers.errors import ScaleConfigError
from drivers.link.messages import ScaleState, WeightReading
from drivers.link.session import LinkSession
from drivers.scale.driver import ScaleConfig
from drivers.scale.eds import PC6D_EDS, TRANSMITTER_EDS, check_eds
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.node import ScaleNode
from drivers.scale.profile import ScaleProfile

log = logging.getLogger(__name__)

__all__ = ["register", "scale_config"]

#: The PC6D's out-of-the-box frame period (0x1006 = 50 000 us; DESIGN.md "The CAN scale").
DEFAULT_PERIOD_S = 0.05
#: CANopen node ids (CiA 301: 1..127).
NODE_ID_RANGE = (1, 127)


def node_id(text: str) -> int:
    """The ``type=`` of ``--node-id``: an integer (decimal or 0x..) in 1..127."""
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--node-id {text!r}: not an integer") from None
    lo, hi = NODE_ID_RANGE
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"--node-id {value}: a CANopen node id is {lo}..{hi}")
    return value


def period_s(text: str) -> float:
    """The ``type=`` of ``--period``: seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--period {text!r}: not a number") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"--period {value}: must be > 0 s")
    return value


def scale_config(args: argparse.Namespace) -> tuple[ScaleConfig, TransmitterConfig | None]:
    """The driver's config, and with ``--emulate`` the emulated transmitter's, from which
    the driver's bus, channel, node and period then derive (one channel for both)."""
    eds = Path(args.eds) if args.eds is not None else TRANSMITTER_EDS
    if args.emulate is None:
        try:
            check_eds(eds)
        except ScaleConfigError as exc:
            raise CommandError(f"--eds {eds}: {exc}") from exc
        return ScaleConfig(
            interface=args.interface, channel=args.channel, bitrate=args.bitrate,
            profile=ScaleProfile(node_id=args.node_id), period_s=args.period, eds=eds), None
    if args.interface != "virtual":
        raise CommandError(f"--emulate needs --interface virtual (got --interface "
                           f"{args.interface})")
    channel = {} if args.channel is None else {"can_channel": args.channel}
    try:
        transmitter = TransmitterConfig.exact(node_id=args.node_id, eds=eds,
                                              rate_hz=1.0 / args.period, **channel)
    except ScaleConfigError as exc:
        raise CommandError(f"--emulate with --eds {eds} --period {args.period:g}: "
                           f"{exc}") from exc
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
            # Boots pre-operational; the driver's configuration and NMT start (on opening)
            # start it. Real time: its loop answers the driver's SDO requests.
            dev = stack.enter_context(EmulatedTransmitter(transmitter, real_time=True))
            dev.set_load(args.emulate)
            log.info("scale %s: emulated transmitter node %d (%s) on virtual channel %s, "
                     "%g g", args.cell, transmitter.node_id, Path(transmitter.eds).name,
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
        "scale", help="run the CANopen scale driver as a node of a cell",
        description="Reads the CANopen weighing transmitter over python-can (described by "
                    "its EDS file) and publishes its readings on pour/<cell>/scale/weight; "
                    "prints one line per change of the scale's state. With --interface "
                    "virtual --emulate GRAMS it also runs the emulated transmitter on the "
                    "same virtual channel (no hardware).")
    p.add_argument("--interface", default=None,
                   help="python-can interface (socketcan, virtual, ...; default: python-can's "
                        "config/env)")
    p.add_argument("--channel", default=None,
                   help="python-can channel (can0, ...; with --emulate: the emulator's "
                        "virtual channel by default)")
    p.add_argument("--bitrate", type=int, default=None, metavar="BIT_S",
                   help="CAN bitrate, bit/s, for interfaces that take one (SocketCAN: set "
                        "it with ip link instead)")
    p.add_argument("--node-id", type=node_id, default=1,
                   help="the transmitter's CANopen node id, 1..127 (default 1)")
    p.add_argument("--eds", type=Path, default=None, metavar="FILE",
                   help=f"the transmitter's EDS/DCF file (default: the emulated "
                        f"transmitter's {TRANSMITTER_EDS.name}; a Flintec PC6D: "
                        f"{PC6D_EDS.name} in {PC6D_EDS.parent})")
    p.add_argument("--period", type=period_s, default=DEFAULT_PERIOD_S, metavar="S",
                   help=f"transmitter frame period, s (stale after 3; default "
                        f"{DEFAULT_PERIOD_S:g}, a PC6D's 20 Hz)")
    p.add_argument("--emulate", type=float, default=None, metavar="GRAMS",
                   help="with --interface virtual: also run an emulated scale with this "
                        "load, g")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds to run (default: until Ctrl-C)")
    add_cell_argument(p)
    add_session_arguments(p, listen_help=f"Zenoh listen endpoint, loopback only (default "
                                         f"tcp/127.0.0.1:{DEFAULT_SCALE_PORT})")
    p.set_defaults(func=run_scale)
