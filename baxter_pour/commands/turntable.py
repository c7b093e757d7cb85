"""``baxter-pour turntable``: run the turntable as a node of a cell."""

from __future__ import annotations

import argparse
import contextlib
import logging
import threading
import time
from pathlib import Path
from typing import Any

from baxter_pour.errors import CommandError
from baxter_pour.options import (
    DEFAULT_TURNTABLE_PORT,
    add_cell_argument,
    add_session_arguments,
    server_session_config,
)
from drivers.link.session import LinkSession
from drivers.turntable.emulator import DriveModel, EmulatedDrive
from drivers.turntable.node import SOURCES, TurntableConfig, TurntableNode

log = logging.getLogger(__name__)

__all__ = ["register", "turntable_config"]

#: The emulated drive's virtual channel unless --channel names one.
EMULATED_CHANNEL = "baxter-pour-turntable"
#: How often the command looks at the node's state for its one line per change, s.
_REPORT_PERIOD_S = 0.1
#: Command-line options → TurntableConfig fields (None: not given, the TOML's stands).
_OPTION_FIELDS = {"source": "source", "interface": "interface", "channel": "channel",
                  "bitrate": "bitrate", "node_id": "node_id", "eds": "eds",
                  "zero_offset_rad": "zero_offset_rad", "heartbeat_ms": "heartbeat_ms",
                  "speed_rad_s": "speed_rad_s", "index_can_id": "index_can_id",
                  "rate_hz": "publish_rate_hz"}


def turntable_config(args: argparse.Namespace) -> tuple[str, TurntableConfig]:
    """The cell's name and the node's config: the robot TOML's ``[turntable]`` section
    (``--config``), each option given on the command line over it."""
    section: dict[str, Any] = {}
    cell = args.cell
    if args.config is not None:
        from baxter_pour.cell.robot import RobotCellConfig

        rc = RobotCellConfig.from_toml(args.config)
        section = dict(rc.turntable)
        cell = cell or rc.name
    if cell is None:
        raise CommandError("--cell NAME is needed (or --config with the cell's name)")
    for option, name in _OPTION_FIELDS.items():
        value = getattr(args, option)
        if value is not None:
            section[name] = str(value) if isinstance(value, Path) else value
    if args.emulate is not None:
        if section.get("interface") != "virtual":
            raise CommandError(f"--emulate needs --interface virtual (got --interface "
                               f"{section.get('interface')})")
        if section.get("source", "cia402") != "cia402":
            raise CommandError("--emulate runs an emulated CiA 402 drive: --source cia402")
        section.setdefault("channel", EMULATED_CHANNEL)
    where = f"{args.config} [turntable]" if args.config is not None else "turntable options"
    return cell, TurntableConfig.from_dict(section, where)


def run_turntable(args: argparse.Namespace) -> int:
    cell, config = turntable_config(args)
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        if args.emulate is not None:
            model = DriveModel(channel=str(config.channel), node_id=config.node_id,
                               eds=config.drive_settings().eds, speed_rad_s=args.emulate)
            stack.enter_context(EmulatedDrive(model))
            log.info("turntable %s: emulated drive on virtual channel %s, %g rad/s", cell,
                     model.channel, args.emulate)
        session = stack.enter_context(LinkSession(
            server_session_config(args, DEFAULT_TURNTABLE_PORT), cell=cell, node="turntable"))
        node = stack.enter_context(TurntableNode(config, session, cell))
        print(f"turntable: {cell} from {config.where}", flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        shown: str | None = None
        with contextlib.suppress(KeyboardInterrupt):
            while deadline is None or time.monotonic() < deadline:
                reason = node.stale_reason
                if reason != shown and (reason or node.published):
                    # The node's running output: one line per change of state.
                    print(f"turntable: stale: {reason}" if reason else
                          "turntable: publishing", flush=True)
                    shown = reason
                left = _REPORT_PERIOD_S if deadline is None else min(
                    _REPORT_PERIOD_S, max(0.0, deadline - time.monotonic()))
                stop.wait(left)
        print(f"turntable: published {node.published} states", flush=True)
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "turntable", help="run the turntable (a CANopen CiA 402 drive) as a node of a cell",
        description="Reads the turntable's angle from a CANopen CiA 402 drive over python-can "
                    "(its position actual value, TPDO1, as its EDS describes it) or from an "
                    "index pulse and a constant speed, and publishes pour/<cell>/turntable/"
                    "state; prints one line per change of its state. With --interface "
                    "virtual --emulate [RAD_S] it also runs the emulated drive on the same "
                    "virtual channel (no hardware).")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="a robot cell's TOML: its name and [turntable] section (the options "
                        "below override it)")
    p.add_argument("--source", choices=SOURCES, default=None,
                   help="cia402 (a drive's position, default) or index (index pulse + speed)")
    p.add_argument("--eds", type=Path, default=None, metavar="FILE",
                   help="the drive's EDS file (default: the emulated drive's)")
    p.add_argument("--node-id", type=int, default=None, help="the drive's CANopen node id "
                                                             "(default 5)")
    p.add_argument("--interface", default=None,
                   help="python-can interface (socketcan, virtual, ...; default: python-can's "
                        "config/env)")
    p.add_argument("--channel", default=None,
                   help=f"python-can channel (can0, ...; with --emulate: {EMULATED_CHANNEL} "
                        "by default)")
    p.add_argument("--bitrate", type=int, default=None, metavar="BIT_S",
                   help="CAN bitrate, bit/s (SocketCAN: set with ip link instead)")
    p.add_argument("--zero-offset-rad", type=float, default=None, metavar="RAD",
                   help="the cup's angle in the cell geometry at the drive's position 0")
    p.add_argument("--heartbeat-ms", type=int, default=None, metavar="MS",
                   help="write this heartbeat producer time (0x1017) at connect")
    p.add_argument("--speed-rad-s", type=float, default=None, metavar="RAD_S",
                   help="--source index: the table's constant speed")
    p.add_argument("--index-can-id", type=lambda s: int(s, 0), default=None, metavar="ID",
                   help="--source index: the CAN id of the index pulse frame")
    p.add_argument("--rate-hz", type=float, default=None, metavar="HZ",
                   help="state publish rate (default 50)")
    p.add_argument("--emulate", type=float, nargs="?", const=0.3, default=None,
                   metavar="RAD_S",
                   help="with --interface virtual: also run an emulated drive turning at "
                        "this speed (default 0.3 rad/s)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds to run (default: until Ctrl-C)")
    add_cell_argument(p, required=False)
    add_session_arguments(p, listen_help=f"Zenoh listen endpoint, loopback only (default "
                                         f"tcp/127.0.0.1:{DEFAULT_TURNTABLE_PORT})")
    p.set_defaults(func=run_turntable)
