"""``baxter-pour bench scale``: the scale's per-frame cost and its reading's latency.

In one process, on python-can's ``virtual`` bus, the emulated transmitter
(:class:`~drivers.scale.emulator.EmulatedTransmitter`, ticked by this bench) serving the
transmitter's EDS:

- decode cost per TPDO1 frame (its default PC6D layout: INTEGER32 counts, UNSIGNED16
  status, two bytes): a bare ``struct`` unpack of the 8 bytes (the floor); ``canopen``'s
  own PDO decoding of the same frame (``PdoMap.on_message`` and every mapped variable's
  ``raw``, the map read from the EDS); and the driver's whole per-frame path — a polled
  :class:`~drivers.scale.driver.ScaleDriver` receiving the frames and making its
  :class:`~drivers.link.messages.WeightReading` of each (its poll per frame, minus a bare
  python-can ``recv`` per frame of the same frames: what the driver adds to the bus);
- end-to-end latency of a reading: the frame sent on the bus → the ``WeightReading`` on a
  Zenoh subscriber of ``pour/bench/scale/weight`` on loopback (the driver's receive thread,
  a :class:`~drivers.scale.node.ScaleNode` publishing, another session subscribing),
  against a raw python-can receive of the same frames on the same bus (a receive thread on
  a bus of its own) in the same run. Both clocks are this process's ``perf_counter_ns``;
  each frame carries its own load (its index in grams), which names its reading.

Medians, ratios, and the JSON record (:mod:`baxter_pour.bench.record`); ``--quick`` for the
smoke test.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import statistics
import struct
import threading
import time
import timeit
import uuid
from collections.abc import Callable
from typing import Any

import can
import canopen

from baxter_pour.bench import record
from drivers.link import keys
from drivers.link.messages import WeightReading, decode
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from drivers.scale.driver import ScaleDriver
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from drivers.scale.node import ScaleNode

__all__ = ["bench_decode", "bench_latency", "register"]

log = logging.getLogger(__name__)

CELL = "bench"
NODE_ID = 1
#: The frame the decoders read: 123.45 g (12345 counts at 2 decimals), stable, channel 0.
FRAME = struct.pack("<iHBB", 12345, 0x0010, 0, 0)
#: The default TPDO1 layout of the transmitter's EDS (the bare-unpack floor).
_PC6D = struct.Struct("<iHBB")
#: Frames sent per latency run, and their spacing (a 100 Hz transmitter), s.
FRAMES, QUICK_FRAMES = 400, 40
SPACING_S = 0.01


def _median_us(fn: Callable[[], object], repeats: int, number: int) -> float:
    return statistics.median(t / number * 1e6
                             for t in timeit.repeat(fn, repeat=repeats, number=number))


def _channel() -> str:
    return f"bench-scale-{uuid.uuid4().hex[:8]}"


def _transmitter(channel: str) -> EmulatedTransmitter:
    """The emulated transmitter at 100 Hz, operational once started, ticked by the bench."""
    return EmulatedTransmitter(TransmitterConfig.exact(
        can_channel=channel, rate_hz=1.0 / SPACING_S, node_id=NODE_ID))


def bench_canopen_decode(repeats: int, number: int) -> float:
    """Median µs of ``canopen``'s PDO decoding of :data:`FRAME` (map from the EDS)."""
    network = canopen.Network()
    node = network.add_node(NODE_ID, str(TRANSMITTER_EDS))
    node.tpdo.read(from_od=True)
    pdo = node.tpdo[1]
    cob = pdo.cob_id

    def decode_canopen() -> None:
        pdo.on_message(cob, FRAME, 0.0)
        for var in pdo.map:
            var.raw  # noqa: B018 - decoding is the point

    return _median_us(decode_canopen, repeats, number)


def bench_driver_poll(frames: int) -> tuple[float, float]:
    """(µs per frame of a polled driver's receive + reading, µs per frame of a bare
    python-can ``recv`` of the same frames)."""
    channel = _channel()
    got: list[WeightReading] = []
    with _transmitter(channel) as tx, \
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as raw:
        with tx.background_service():  # the driver may configure it over SDO
            driver = ScaleDriver(tx.config.driver_config(),
                                 on_reading=got.append, receive_thread=False).connect()
        try:
            tx.tick(0.0)  # serves the NMT start
            driver.poll()
            while raw.recv(timeout=0.0) is not None:
                pass
            t_poll = t_raw = 0.0
            for k in range(1, frames + 1):
                tx.set_load(float(k))
                tx.tick(k * SPACING_S)
                t0 = time.perf_counter()
                driver.poll(max_frames=1)
                t1 = time.perf_counter()
                raw.recv(timeout=0.0)
                t_raw += time.perf_counter() - t1
                t_poll += t1 - t0
        finally:
            driver.close()
    if len(got) < frames:
        log.warning("bench scale: the driver made %d readings of %d frames", len(got), frames)
    return t_poll / frames * 1e6, t_raw / frames * 1e6


def bench_decode(*, quick: bool = False) -> dict[str, float]:
    """The per-frame decode figures, µs (medians) and their ratios."""
    repeats, number = (5, 500) if quick else (15, 5000)
    bare = _median_us(lambda: _PC6D.unpack(FRAME), repeats, number)
    canopen_us = bench_canopen_decode(repeats, number)
    poll_us, recv_us = bench_driver_poll(QUICK_FRAMES if quick else 2000)
    driver_us = max(poll_us - recv_us, 0.0)
    return {"bare_unpack_us": bare, "canopen_pdo_us": canopen_us,
            "driver_poll_us": poll_us, "raw_recv_us": recv_us,
            "driver_frame_us": driver_us,
            "canopen_vs_driver": canopen_us / driver_us if driver_us else float("nan"),
            "driver_vs_bare": driver_us / bare if bare else float("nan")}


def bench_latency(frames: int) -> dict[str, Any]:
    """Frame on the bus → WeightReading on Zenoh, against a raw python-can receive, µs."""
    channel = _channel()
    sent: dict[int, int] = {}
    raw_at: dict[int, int] = {}
    zenoh_at: dict[int, int] = {}
    done = threading.Event()

    def on_raw(msg: can.Message) -> None:
        if msg.arbitration_id == 0x180 + NODE_ID:
            raw_at[round(_PC6D.unpack(msg.data)[0] / 100.0)] = time.perf_counter_ns()

    def on_sample(sample: Any) -> None:
        t = time.perf_counter_ns()
        r = decode(bytes(sample.payload.to_bytes()), WeightReading)
        if r.usable:
            zenoh_at[round(r.grams)] = t
            if round(r.grams) >= frames:
                done.set()

    port = free_port()
    with contextlib.ExitStack() as stack:
        tx = stack.enter_context(_transmitter(channel))
        raw = stack.enter_context(can.Bus(interface="virtual", channel=channel,
                                          receive_own_messages=False))
        notifier = can.Notifier(raw, [on_raw], timeout=0.05)
        stack.callback(notifier.stop)
        node_session = stack.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(port),)), cell=CELL, node="scale"))
        with tx.background_service():  # the driver's SDO configuration and NMT start
            stack.enter_context(ScaleNode(tx.config.driver_config(stale_periods=100),
                                          node_session, CELL))
            deadline = time.monotonic() + 5.0
            while not tx.streaming and time.monotonic() < deadline:
                time.sleep(0.01)
        sub = stack.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),),
                          connect=(loopback_endpoint(port),)), cell=CELL, node="bench"))
        sub.subscribe(keys.scale_weight(CELL), on_sample)
        time.sleep(0.5)  # the subscription reaches the node's session (not a sync: a warm-up)
        t_next = time.perf_counter()
        for k in range(1, frames + 1):
            tx.set_load(float(k))
            t_next += SPACING_S
            while time.perf_counter() < t_next:
                time.sleep(0.001)
            sent[k] = time.perf_counter_ns()
            tx.tick(k * SPACING_S)
        done.wait(5.0)
    raw_us = sorted((raw_at[k] - t) / 1e3 for k, t in sent.items() if k in raw_at)
    e2e_us = sorted((zenoh_at[k] - t) / 1e3 for k, t in sent.items() if k in zenoh_at)
    med_raw = statistics.median(raw_us) if raw_us else float("nan")
    med_e2e = statistics.median(e2e_us) if e2e_us else float("nan")
    return {"frames": frames, "raw_received": len(raw_us), "zenoh_received": len(e2e_us),
            "raw_recv_latency_us_median": med_raw, "reading_latency_us_median": med_e2e,
            "reading_latency_us_p99": e2e_us[min(len(e2e_us) - 1, round(0.99 * len(e2e_us)))]
            if e2e_us else float("nan"),
            "latency_ratio": med_e2e / med_raw if raw_us and e2e_us else float("nan")}


def run(args: argparse.Namespace) -> int:
    dec = bench_decode(quick=args.quick)
    print(f"decode per TPDO1 frame (8 bytes, the EDS's default layout): bare struct unpack "
          f"{dec['bare_unpack_us']:.2f} µs; canopen PdoMap {dec['canopen_pdo_us']:.2f} µs; "
          f"the driver's per-frame path {dec['driver_frame_us']:.2f} µs (poll "
          f"{dec['driver_poll_us']:.2f} µs − python-can recv {dec['raw_recv_us']:.2f} µs); "
          f"canopen / driver {dec['canopen_vs_driver']:.1f}x, driver / bare "
          f"{dec['driver_vs_bare']:.1f}x")
    lat = bench_latency(QUICK_FRAMES if args.quick else FRAMES)
    print(f"latency of a reading, {lat['frames']} frames at {1 / SPACING_S:g} Hz: frame on "
          f"the bus -> WeightReading on Zenoh median "
          f"{lat['reading_latency_us_median']:.0f} µs (p99 {lat['reading_latency_us_p99']:.0f}"
          f" µs, {lat['zenoh_received']} received); raw python-can receive median "
          f"{lat['raw_recv_latency_us_median']:.0f} µs ({lat['raw_received']} received); "
          f"ratio {lat['latency_ratio']:.1f}x")
    if lat["zenoh_received"] < lat["frames"]:
        log.warning("bench scale: %d of %d readings reached the subscriber",
                    lat["zenoh_received"], lat["frames"])
    print(f"wrote {record.write(args, {**dec, **lat, 'quick': args.quick})}")
    return 0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "scale", help="the scale's decode cost per frame and a reading's latency to Zenoh",
        description="In one process on a virtual CAN bus: decode cost per TPDO1 frame (a "
                    "bare struct unpack, canopen's PDO decoding, the driver's per-frame "
                    "path) and the latency of a reading from the frame on the bus to the "
                    "WeightReading on a Zenoh subscriber on loopback, against a raw "
                    "python-can receive of the same frames; medians and ratios.")
    p.add_argument("--quick", action="store_true",
                   help=f"fewer repetitions and {QUICK_FRAMES} frames (a smoke test)")
    record.add_out_argument(p, "scale")
    p.set_defaults(func=run)
