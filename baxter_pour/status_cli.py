"""``baxter-pour status``: the live nodes of a cell and the age of its last readings."""

from __future__ import annotations

import argparse
import os
import threading
import time
from typing import Any

import zenoh

from drivers.link import MessageError, keys
from drivers.link.messages import JointState, WeightReading, decode
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

__all__ = ["add_session_arguments", "register", "session_config_from_args"]


def add_session_arguments(parser: argparse.ArgumentParser, *, listen_default: str) -> None:
    parser.add_argument("--cell", required=True, help="cell name (pour/<cell>/...)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help=f"Zenoh listen endpoint, loopback only (default {listen_default})")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="Zenoh endpoint of a peer to connect to (repeatable)")


def session_config_from_args(args: argparse.Namespace, listen_default: str) -> SessionConfig:
    return SessionConfig(listen=tuple(args.listen or [listen_default]),
                         connect=tuple(args.connect))


class _Last:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.sample: Any = None
        self.arrived = 0.0
        self.event = threading.Event()
        self.errors = 0

    def put(self, value: Any) -> None:
        with self.lock:
            self.sample = value
            self.arrived = time.monotonic()
        self.event.set()


def _age(last: _Last, now_ns: int) -> str:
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


def _wait_streams(streams: list[_Last], deadline: float) -> None:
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
    cfg = session_config_from_args(args, loopback_endpoint(free_port()))
    arm = {limb: _Last() for limb in keys.LIMBS}
    scale = _Last()

    def sub(target: _Last, cls: type[Any]) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                target.put(decode(sample.payload.to_bytes(), cls))
            except MessageError:
                target.errors += 1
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
    add_session_arguments(parser, listen_default="tcp/127.0.0.1:<free port>")
    parser.add_argument("--timeout", type=float, default=1.0,
                        help="at most this many seconds to wait for tokens and samples (default 1)")
    parser.set_defaults(func=run_status)
