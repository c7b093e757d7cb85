"""``baxter-pour bench link``: joint commands over real Zenoh sessions between two processes.

The parent (controller) streams 7-joint :class:`JointCommand`\\ s on
``pour/bench/arm/left/command`` with the command QoS (express, real-time priority, drop on
congestion) at each rate; a child process (the arm's place) records, per command, its seq,
the sender's stamp and the receive time. Both use ``CLOCK_MONOTONIC`` (one clock on one
machine), so one-way latency = receive − send stamp. The parent then fetches the records
from the child's queryable and prints latency (median, p99, max), the jitter of its own
send period (std and max deviation from nominal) and losses.

``--zenoh-config`` may tune both sessions but never widen them: it is checked in the parent,
before the child starts, with the loopback-only rule of
:class:`~drivers.link.session.SessionConfig` (no endpoint off loopback, no multicast
scouting) and no ``plugins`` entries (a plugin may open its own listener). The child ends
when its parent does, however the parent ends (even SIGKILL): it watches its stdin, a pipe
from the parent, and stops at end of file.

Targets (issue 5): p99 ≤ 1 ms and no loss at 100 Hz; 1 kHz sustained with no loss; codec
encode + decode ≤ 20 µs median.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import os
import statistics
import subprocess
import sys
import threading
import time
import timeit
from dataclasses import dataclass
from typing import Any

import zenoh

from baxter_pour.bench import record
from drivers import resources
from drivers.link import keys
from drivers.link.errors import SessionError
from drivers.link.messages import JointCommand, decode, encode
from drivers.link.session import (
    COMMAND_QOS,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
    wait_matching,
)

__all__ = ["LinkRun", "bench_codec", "check_extra_config", "register", "spawn_child"]

CELL = "bench"
SINK = "bench-sink"
RESULTS_KEY = f"{keys.PREFIX}/{CELL}/bench/results"
log = logging.getLogger(__name__)
JOINTS = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


def _now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def _command(seq: int) -> JointCommand:
    return JointCommand(seq, _now_ns(), JOINTS, [0.1 * i + 1e-6 * seq for i in range(7)],
                        [0.0] * 7)


# -- codec -------------------------------------------------------------------------------

def bench_codec(repeats: int = 15, number: int = 2000) -> tuple[float, float]:
    """(median µs of our encode+decode, median µs of a stdlib-json baseline)."""
    cmd = _command(1)

    def ours() -> None:
        decode(encode(cmd), JointCommand)

    as_dict = {"v": [1, 0], "kind": "joint_command",
               "body": {"seq": cmd.seq, "stamp_ns": cmd.stamp_ns, "names": cmd.names,
                        "positions_rad": cmd.positions_rad,
                        "velocities_rad_s": cmd.velocities_rad_s}}

    def baseline() -> None:
        json.loads(json.dumps(as_dict))

    def median_us(fn: Any) -> float:
        return statistics.median(
            t / number * 1e6 for t in timeit.repeat(fn, repeat=repeats, number=number)
        )

    return median_us(ours), median_us(baseline)


# -- child (the receiving process) -------------------------------------------------------

def _watch_parent(done: threading.Event) -> None:
    """Set ``done`` when the parent goes: its end of our stdin closes (kill included)."""
    parent = os.getppid()
    sys.stdin.buffer.read()
    log.warning("bench link child: parent %d is gone (stdin closed); stopping", parent)
    done.set()


def _child(port: int, extra: dict[str, Any]) -> int:
    records: list[tuple[int, int, int]] = []
    lock = threading.Condition()
    done = threading.Event()
    newest = [-1]

    def on_cmd(sample: zenoh.Sample) -> None:
        t = _now_ns()
        cmd = decode(sample.payload.to_bytes(), JointCommand)
        with lock:
            records.append((cmd.seq, cmd.stamp_ns, t))
            newest[0] = max(newest[0], cmd.seq)
            lock.notify_all()

    def on_results(query: zenoh.Query) -> None:
        last = int(query.parameters.get("last") or -1)
        with lock:
            # the last command may still be in flight behind the (lower-priority) query
            lock.wait_for(lambda: newest[0] >= last, 1.0)
            out = list(records)
            records.clear()
        query.reply(RESULTS_KEY, json.dumps(out).encode())
        if query.parameters.get("final") == "1":
            done.set()

    threading.Thread(target=_watch_parent, args=(done,), name="watch-parent",
                     daemon=True).start()
    cfg = SessionConfig(listen=(loopback_endpoint(port),), extra=extra)
    with LinkSession(cfg, cell=CELL, node=SINK) as s:
        s.subscribe(keys.arm_command(CELL, "left"), on_cmd)
        s.queryable(RESULTS_KEY, on_results)
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        done.wait(600.0)
    return 0


# -- parent ------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkRun:
    rate_hz: float
    duration_s: float
    sent: int
    received: int
    latency_ms: tuple[float, float, float]
    """median, p99, max one-way latency, ms."""
    jitter_ms: tuple[float, float]
    """std and max |deviation| of the send period from 1/rate, ms."""

    @property
    def lost(self) -> int:
        return self.sent - self.received

    def figures(self) -> dict[str, float]:
        """This run as a record's figures (ms, counts)."""
        med, p99, mx = self.latency_ms
        return {"rate_hz": self.rate_hz, "duration_s": self.duration_s, "sent": self.sent,
                "received": self.received, "lost": self.lost, "latency_ms_median": med,
                "latency_ms_p99": p99, "latency_ms_max": mx,
                "jitter_ms_std": self.jitter_ms[0], "jitter_ms_max": self.jitter_ms[1]}

    def line(self) -> str:
        med, p99, mx = self.latency_ms
        return (
            f"{self.rate_hz:g} Hz, {self.duration_s:g} s: sent {self.sent}, received "
            f"{self.received}, lost {self.lost}; one-way latency median {med:.3f} ms, "
            f"p99 {p99:.3f} ms, max {mx:.3f} ms; send period jitter std "
            f"{self.jitter_ms[0]:.3f} ms, max {self.jitter_ms[1]:.3f} ms"
        )


def _percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return float("nan")
    i = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return sorted_values[i]


def _stream(pub: zenoh.Publisher, rate_hz: float, duration_s: float, seq0: int) -> list[int]:
    """Send at ``rate_hz`` on an absolute schedule; the send times (ns)."""
    period_ns = round(1e9 / rate_hz)
    n = round(rate_hz * duration_s)
    sends: list[int] = []
    start = _now_ns() + 2_000_000
    for k in range(n):
        due = start + k * period_ns
        while True:
            remaining = due - _now_ns()
            if remaining <= 0:
                break
            if remaining > 300_000:  # sleep to ~0.2 ms before, then spin (frees the core)
                time.sleep((remaining - 200_000) / 1e9)
        cmd = _command(seq0 + k)
        sends.append(cmd.stamp_ns)
        pub.put(encode(cmd))
    return sends


def _run_rate(session: LinkSession, pub: zenoh.Publisher, rate_hz: float, duration_s: float,
              seq0: int, final: bool) -> LinkRun:
    sends = _stream(pub, rate_hz, duration_s, seq0)
    # The child answers once it has the last command (or after 1 s: then it is lost).
    params = f"?last={seq0 + len(sends) - 1}" + (";final=1" if final else "")
    raw = session.query(RESULTS_KEY + params, timeout_s=10.0)
    records = [r for r in json.loads(raw) if seq0 <= r[0] < seq0 + len(sends)]
    seqs = {r[0] for r in records}
    lat = sorted((t - stamp) / 1e6 for _, stamp, t in records)
    periods = [(b - a) / 1e6 for a, b in itertools.pairwise(sends)]
    nominal = 1e3 / rate_hz
    dev = [p - nominal for p in periods]
    return LinkRun(
        rate_hz=rate_hz,
        duration_s=duration_s,
        sent=len(sends),
        received=len(seqs),
        latency_ms=(statistics.median(lat) if lat else float("nan"), _percentile(lat, 0.99),
                    lat[-1] if lat else float("nan")),
        jitter_ms=(statistics.pstdev(periods) if periods else 0.0,
                   max((abs(d) for d in dev), default=0.0)),
    )


def check_extra_config(extra: dict[str, Any]) -> None:
    """Refuse (:class:`~drivers.link.SessionError`) extra Zenoh settings that would let
    either session reach beyond loopback: an endpoint off loopback, multicast scouting, a
    plugin (it may listen on its own)."""
    plugins = sorted(k for k in extra if k.split("/", 1)[0] in ("plugins", "plugins_loading"))
    if plugins:
        raise SessionError(f"zenoh config {', '.join(plugins)}: plugins may listen beyond "
                           "loopback; not allowed in the link benchmark")
    SessionConfig(listen=(loopback_endpoint(0),), extra=extra).to_zenoh()


def spawn_child(port: int, extra: dict[str, Any]) -> subprocess.Popen[str]:
    """Start the receiving process on ``port``; it stops when the returned process's stdin
    (kept by the caller) closes, e.g. when the caller dies."""
    return subprocess.Popen(
        [sys.executable, "-m", "baxter_pour.bench.link", "--child", str(port),
         json.dumps(extra)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )


def run_link_bench(rates: list[float], duration_s: float,
                   extra: dict[str, Any] | None = None) -> list[LinkRun]:
    """``extra``: Zenoh config entries for both sessions (see ``SessionConfig.extra``;
    checked by :func:`check_extra_config` before the child starts)."""
    extra = extra or {}
    check_extra_config(extra)
    port = free_port()
    child = spawn_child(port, extra)
    resources.track(child, "process", f"bench link child pid {child.pid}")
    runs: list[LinkRun] = []
    try:
        assert child.stdout is not None
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("bench link: the receiving process did not start")
        cfg = SessionConfig(listen=(loopback_endpoint(free_port()),),
                            connect=(loopback_endpoint(port),), extra=extra)
        with LinkSession(cfg, cell=CELL, node="controller") as s:
            pub = s.publisher(keys.arm_command(CELL, "left"), COMMAND_QOS)
            if not wait_matching(pub, 10.0):
                raise RuntimeError("bench link: the receiving process does not subscribe")
            _stream(pub, 100.0, 0.2, 0)  # warm-up, not counted
            s.query(RESULTS_KEY, timeout_s=10.0)
            seq0 = 1_000_000
            for i, rate in enumerate(rates):
                runs.append(_run_rate(s, pub, rate, duration_s, seq0, i == len(rates) - 1))
                seq0 += 10_000_000
    finally:
        if child.stdin is not None:
            child.stdin.close()  # the child stops at end of file if it has not yet
        try:
            child.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        if child.stdout is not None:
            child.stdout.close()
        resources.untrack(child)
    return runs


def run(args: argparse.Namespace) -> int:
    from baxter_pour.cli import CommandError

    rates = [float(r) for r in args.rates.split(",")]
    try:
        extra = json.loads(args.zenoh_config) if args.zenoh_config else {}
    except json.JSONDecodeError as exc:
        raise CommandError(f"--zenoh-config {args.zenoh_config!r} is not JSON: {exc}") from None
    if not isinstance(extra, dict):
        raise CommandError(f"--zenoh-config {args.zenoh_config!r} is not a JSON object")
    try:
        check_extra_config(extra)
    except SessionError as exc:
        log.warning("bench link: --zenoh-config refused: %s", exc)
        raise CommandError(f"--zenoh-config refused: {exc}") from None
    ours, base = bench_codec()
    print(f"codec: encode+decode of a 7-joint JointCommand (msgpack, validated): median "
          f"{ours:.2f} µs; stdlib-json baseline (no validation) {base:.2f} µs; "
          f"ratio {base / ours:.1f}x")
    runs = run_link_bench(rates, args.duration, extra)
    for r in runs:
        print(r.line())
    verdicts = {"codec <= 20 µs": ours <= 20}
    for r in runs:
        if r.rate_hz == 100:
            verdicts["100 Hz p99 <= 1 ms, no loss"] = r.latency_ms[1] <= 1.0 and r.lost == 0
        if r.rate_hz == 1000:
            verdicts["1 kHz no loss"] = r.lost == 0
    print("targets: " + "; ".join(f"{k}: {'PASS' if ok else 'FAIL'}"
                                  for k, ok in verdicts.items()))
    for k, ok in verdicts.items():
        if not ok:
            log.warning("bench link: target missed: %s", k)
    figures = {"codec_us_median": ours, "codec_json_baseline_us_median": base,
               "codec_ratio": base / ours, "zenoh_config": extra,
               "runs": [r.figures() for r in runs], "targets": verdicts}
    print(f"wrote {record.write(args, figures)}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "link", help="joint commands over Zenoh between two processes: latency, jitter, loss"
    )
    p.add_argument("--duration", type=float, default=10.0,
                   help="seconds streamed at each rate (default 10)")
    p.add_argument("--rates", default="100,1000", help="comma-separated rates, Hz")
    p.add_argument("--zenoh-config", default="", metavar="JSON",
                   help='extra Zenoh config for both sessions, e.g. '
                        '\'{"transport/link/tx/queue/size/real_time": 8}\'')
    record.add_out_argument(p, "link")
    p.set_defaults(func=run)


if __name__ == "__main__":  # the child process
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        sys.exit(_child(int(sys.argv[2]), json.loads(sys.argv[3])))
    sys.exit("usage: python -m baxter_pour.bench.link --child PORT EXTRA_JSON")
