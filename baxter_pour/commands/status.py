"""``baxter-pour status``: the live nodes of a cell and the age of its last readings.

Like every client it finds a local cell on the default port
(:data:`~baxter_pour.options.DEFAULT_CELL_PORT`) unless given ``--connect``.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from typing import Any, Generic, TypeVar

import zenoh

from baxter_pour.options import (
    add_cell_argument,
    add_client_session_arguments,
    client_session_config,
)
from drivers.link import MessageError, keys
from drivers.link.messages import JointState, WeightReading, decode
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["register"]

_M = TypeVar("_M", JointState, WeightReading)


class _Last(Generic[_M]):
    def __init__(self) -> None:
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
    arm: dict[str, _Last[JointState]] = {limb: _Last() for limb in keys.LIMBS}
    scale: _Last[WeightReading] = _Last()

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

    with LinkSession(cfg, cell=cell, node=f"status-{os.getpid()}") as s:
        for limb, last in arm.items():
            s.subscribe(keys.arm_state(cell, limb), sub(last, JointState))
        s.subscribe(keys.scale_weight(cell), sub(scale, WeightReading))
        alive: dict[str, bool] = {}
        s.watch_liveliness(keys.alive_all(cell),
                           lambda key, up: alive.__setitem__(keys.node_of_alive(key), up))
        deadline = time.monotonic() + args.timeout
        found = set(s.live_nodes(cell, timeout_s=max(0.1, deadline - time.monotonic())))
        found |= {n for n, up in alive.items() if up}
        nodes = sorted(found - {s.node})
        if nodes:
            _wait_streams([arm[WAITED_LIMB], scale], deadline)
        now = time.time_ns()
        print(f"cell {cell}")
        print(f"live nodes: {', '.join(nodes) if nodes else 'none'}")
        for limb, last in arm.items():
            extra = f", status {last.sample.status}" if last.sample else ""
            if last.sample is not None and last.sample.reason:
                extra += f" ({last.sample.reason})"
            print(f"arm {limb} state: {_age(last, now)}{extra}")
        extra = ""
        if scale.sample is not None:
            extra = f", {scale.sample.grams:.2f} g, {scale.sample.state}"
        print(f"scale weight: {_age(scale, now)}{extra}")
    return 0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "status", help="list a cell's live nodes and the age of its last arm state and weight",
        description="Lists the live nodes of a cell, then waits (at most --timeout) for the "
                    f"{WAITED_LIMB} arm's state and the scale's weight; a stream still silent "
                    f"{STREAM_GRACE_S} s after another one answered is reported as none "
                    "seen. Returns at once when no node of the cell is alive.")
    add_cell_argument(parser)
    add_client_session_arguments(parser)
    parser.add_argument("--timeout", type=float, default=1.0,
                        help="at most this many seconds to wait for tokens and samples (default 1)")
    parser.set_defaults(func=run_status)
