"""``baxter-pour status``: who serves a cell, its live nodes and the age of its streams.

Like every client it finds a local cell on the default port
(:data:`~baxter_pour.options.DEFAULT_CELL_PORT`) unless given ``--connect``. It waits (at
most ``--timeout``) for a node of the cell to be alive, asks the controller who it is
(``pour/<cell>/info``), then waits for the left arm's state, the scale's weight and the
turntable's state. Exit codes: 0 the streams a cell serves are live, 1 a node is alive but
streams are missing (each named), 3 no node of the cell answered at the endpoint.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from typing import Any, Generic, TypeVar

import zenoh

from baxter_pour.cell.client import CONTROLLER_NODE, unreachable, wait_for_info
from baxter_pour.errors import BaxterPourError, ExitCode
from baxter_pour.options import (
    add_cell_argument,
    add_client_session_arguments,
    client_session_config,
)
from drivers.link import LinkError, MessageError, keys
from drivers.link.messages import JointState, TurntableState, WeightReading, decode
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["register"]

_M = TypeVar("_M", JointState, WeightReading, TurntableState)


class _Last(Generic[_M]):
    def __init__(self, what: str, key: str) -> None:
        self.what = what
        self.key = key
        self.lock = threading.Lock()
        self.sample: _M | None = None
        self.arrived = 0.0
        self.event = threading.Event()
        self.errors = 0

    def put(self, value: _M) -> None:
        with self.lock:
            self.sample = value
            self.arrived = time.monotonic()
        self.event.set()


def _age(last: _Last[Any], now_ns: int) -> str:
    s = last.sample
    if s is None:
        return "none seen" + (f" ({last.errors} undecodable)" if last.errors else "")
    age_ms = (now_ns - s.stamp_ns) / 1e6
    received_ms = 1e3 * (time.monotonic() - last.arrived)
    return f"{age_ms:.1f} ms old (stamp), received {received_ms:.1f} ms ago"


#: The limb a cell pours with: status waits for its state; other limbs are reported if
#: their states happen to arrive meanwhile (no node serves the right arm today).
WAITED_LIMB = "left"
#: Once any stream of the cell has answered, how long the others get before they count as
#: not served (s): 4 periods of the slowest stream (a 20 Hz scale).
STREAM_GRACE_S = 0.2


def _wait_streams(streams: list[_Last[Any]], deadline: float) -> None:
    """Until every stream has a sample, or ``STREAM_GRACE_S`` after the first one arrived
    (a node serving only some streams, e.g. a lone scale), or ``deadline``."""
    first: float | None = None
    while True:
        now = time.monotonic()
        pending = [st for st in streams if not st.event.is_set()]
        arrived = [st.arrived for st in streams if st.event.is_set()]
        if arrived and first is None:
            first = min(arrived)
        end = deadline if first is None else min(deadline, first + STREAM_GRACE_S)
        if not pending or now >= end:
            return
        # Wake on the next arrival of any stream (or the end): poll each pending event.
        pending[0].event.wait(min(end - now, 0.01))


def run_status(args: argparse.Namespace) -> int:
    cell = keys.validate_name(args.cell, "cell")
    cfg = client_session_config(args)
    arm: dict[str, _Last[JointState]] = {
        limb: _Last(f"arm {limb} state", keys.arm_state(cell, limb)) for limb in keys.LIMBS}
    scale: _Last[WeightReading] = _Last("scale weight", keys.scale_weight(cell))
    turntable: _Last[TurntableState] = _Last("turntable state", keys.turntable_state(cell))
    waited: list[_Last[Any]] = [arm[WAITED_LIMB], scale, turntable]

    def sub(target: _Last[_M], cls: type[_M]) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                target.put(decode(sample.payload.to_bytes(), cls))
            except MessageError as exc:
                target.errors += 1
                if target.errors == 1:  # once per stream: they arrive at up to 100 Hz
                    log.warning("status: undecodable %s on %s: %s", cls.__name__,
                                sample.key_expr, exc)
        return on_sample

    t0 = time.monotonic()
    deadline = t0 + args.timeout
    with LinkSession(cfg, cell=cell, node=f"status-{os.getpid()}") as s:
        for last in arm.values():
            s.subscribe(last.key, sub(last, JointState))
        s.subscribe(scale.key, sub(scale, WeightReading))
        s.subscribe(turntable.key, sub(turntable, TurntableState))
        alive: dict[str, bool] = {}
        someone = threading.Event()

        def on_token(key: str, up: bool) -> None:
            node = keys.node_of_alive(key)
            if node != s.node:
                alive[node] = up
                if up:
                    someone.set()

        s.watch_liveliness(keys.alive_all(cell), on_token)
        if not someone.wait(args.timeout):
            raise unreachable(s, cell, f"no node alive on {keys.alive_all(cell)}",
                              time.monotonic() - t0, "--timeout")
        identity = "none (no controller alive)"
        if alive.get(CONTROLLER_NODE):
            try:
                identity = wait_for_info(s, cell, max(0.1, deadline - time.monotonic()),
                                         wait_option="--timeout").summary()
            except (BaxterPourError, LinkError) as exc:
                log.warning("status: cell %s has a controller but no info record: %s",
                            cell, exc)
                identity = f"none ({exc})"
        _wait_streams(waited, deadline)
        now = time.time_ns()
        nodes = sorted(n for n, up in alive.items() if up)
        print(f"cell {cell}")
        print(f"identity: {identity}")
        print(f"live nodes: {', '.join(nodes) if nodes else 'none'}")
        for last in arm.values():
            extra = ""
            if last.sample is not None:
                extra = f", status {last.sample.status}"
                if last.sample.reason:
                    extra += f" ({last.sample.reason})"
            print(f"{last.what}: {_age(last, now)}{extra}")
        extra = ""
        if scale.sample is not None:
            extra = f", {scale.sample.grams:.2f} g, {scale.sample.state}"
        print(f"{scale.what}: {_age(scale, now)}{extra}")
        extra = ""
        if turntable.sample is not None:
            extra = (f", {turntable.sample.angle_rad:.3f} rad, "
                     f"{turntable.sample.speed_rad_s:.3f} rad/s")
        print(f"{turntable.what}: {_age(turntable, now)}{extra}")
    missing = [st for st in waited if st.sample is None]
    # A cell's controller serves all three streams; another node (a lone scale) those
    # it has: then only a node with none at all is missing its streams.
    if missing and (CONTROLLER_NODE in nodes or len(missing) == len(waited)):
        names = ", ".join(f"{st.what} ({st.key})" for st in missing)
        log.warning("status: cell %s is alive but these streams are missing: %s", cell, names)
        print(f"missing streams: {names}")
        return int(ExitCode.FAILED)
    return int(ExitCode.OK)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "status", help="show who serves a cell, its live nodes and the age of its streams",
        description="Waits (at most --timeout) for a node of the cell, asks the controller "
                    "who it is (pour/<cell>/info), then waits for the "
                    f"{WAITED_LIMB} arm's state, the scale's weight and the turntable's "
                    f"state; a stream still silent {STREAM_GRACE_S} s after another one "
                    "answered is reported as none seen.",
        epilog=f"exit codes: {ExitCode.OK:d} the cell's streams are live, "
               f"{ExitCode.FAILED:d} a node is alive but streams are missing (named), "
               f"{ExitCode.USAGE:d} bad arguments, {ExitCode.UNREACHABLE:d} no node of the "
               "cell alive at the endpoint")
    add_cell_argument(parser)
    add_client_session_arguments(parser)
    parser.add_argument("--timeout", type=float, default=1.0, metavar="S",
                        help="at most this many seconds to wait for the cell and its streams "
                             "(default 1)")
    parser.set_defaults(func=run_status)
