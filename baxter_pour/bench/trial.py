"""``baxter-pour bench trial``: the overhead of a trial through the Zenoh trial service
over the same simulated pour run directly with ``PourSim.run``, in the same process.

Direct: ``PourSim.reset`` (a fresh bottle and cup) + ``plan_pour`` + ``PourSim.run`` on
one open sim (opening it is not counted). Service: the round trip of a ``TrialRequest``
to an embedded simulated cell: the same reset of its sim, planning, checks, tare through
CAN, streaming in sim time through the watchdog and the scale driver, settling, both
Zenoh hops, and the bottle weighed by the arm at rest before and after the pour.

Both sides do the same physical work: the direct pour pours with the embedded cell's
noise, and rests at home for the weighing's shortest time (two windows of
``ExecutorConfig.weigh_window_s`` before and two after the pour: the executor weighs once
two windows agree), so the ratio is the service's overhead, not the weighing's physics
(any rest beyond the shortest still counts against the service).

The service is measured twice, on two embedded cells in the same process: one recording
each trial into an MCAP file (the default of ``learn``/``campaign``: the figure judged,
``service``) and one recording nothing (``service_norec``). Each round runs the three
(direct, recording on, recording off) in a rotated order (d-on-off, on-off-d, off-d-on, ...)
after one warm-up round that is not counted, so that drift in the machine's speed hits them
alike. Reported: the medians and their ratios (service / direct, the figure judged; off /
direct; on / off: what recording costs), the median of the per-round ratios, and the ratio
of the fastest runs (the least disturbed by other load on a shared machine), and the
recordings' sizes, and this process's CPU time per pour (all its threads: the recorder's
writer thread included; other processes' load moves it least).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import statistics
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from baxter_pour.bench import add_pour_bench, record
from baxter_pour.options import Tilt5, tilt_from_args
from baxter_pour.progress import progress

log = logging.getLogger(__name__)

__all__ = ["measure", "register"]

#: A pour of about 400 g in the default cell (forward 1.88 s at 0.97 rad/s).
DEFAULT_TILT: Tilt5 = (1.88, 0.97, 0.34, 1.77, 0.98)


def measure(tilt: tuple[float, ...] = DEFAULT_TILT, repeats: int = 11) -> dict[str, Any]:
    from baxter_pour.campaign import LinkRunner, embedded_sim_cell
    from baxter_pour.recording.writer import RecordingConfig
    from baxter_pour.store import RECORDING_EXTRA
    from baxter_pour.trial import ExecutorConfig
    from sim.config import CELL_NOISE, ScaleConfig, SimConfig
    from sim.pour import PourSim
    from trajectories.cell import CellGeometry
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    if repeats < 1:
        raise ValueError(f"repeats={repeats!r} must be at least 1")
    cell = CellGeometry()
    # The direct sim pours with the embedded cell's noise too: the same work per pour.
    cfg = dataclasses.replace(SimConfig.for_cell(cell, SimConfig(noise=CELL_NOISE)),
                              scale=ScaleConfig(interface=None))
    params = TiltParams.from_array(tilt)
    rest_s = 2 * ExecutorConfig().weigh_window_s  # the weighing's shortest rest, each side
    times: dict[str, list[float]] = {"direct": [], "service": [], "service_norec": []}
    grams: dict[str, list[float]] = {k: [] for k in times}
    recording_bytes: list[int] = []
    cpu: dict[str, list[float]] = {k: [] for k in times}  # this process's CPU s, all threads

    with tempfile.TemporaryDirectory(prefix="bench-trial-") as tmp, \
            embedded_sim_cell("bench", recording=RecordingConfig(directory=Path(tmp))) \
            as recorded, embedded_sim_cell("benchoff", recording=None) as unrecorded, \
            PourSim(cfg) as sim:

        def direct(k: int) -> tuple[float, float]:
            t0 = time.perf_counter()
            sim.reset(seed=k)
            sim.step(rest_s)  # the weighing before the pour
            plan = plan_pour(params, cell)
            outcome = sim.run(cast(Any, plan))
            sim.step(rest_s)  # and after it
            return time.perf_counter() - t0, outcome.cup_g

        def service(runner: LinkRunner, recording: bool) -> tuple[float, float]:
            t0 = time.perf_counter()
            out = runner.run(uuid.uuid4().hex, tilt, 0.0, {"role": "bench"})
            dt = time.perf_counter() - t0
            if not out.ok or out.measured_g is None:
                log.error("bench trial: the service's trial was %s: %s", out.status.value,
                          out.reason)
                raise RuntimeError(f"bench trial failed: {out.status.value}: {out.reason}")
            path = out.extras.get(RECORDING_EXTRA)
            if recording != (path is not None):
                raise RuntimeError(f"bench trial: recording {'on' if recording else 'off'} "
                                   f"but the result's recording is {path!r}")
            if path is not None:
                recording_bytes.append(Path(path).stat().st_size)
                Path(path).unlink()  # the next ones are not written beside a growing pile
            return dt, out.measured_g

        runs: dict[str, Callable[[int], tuple[float, float]]] = {
            "direct": direct,
            "service": lambda k: service(recorded, True),
            "service_norec": lambda k: service(unrecorded, False),
        }
        order = list(runs)
        for key in order:  # warm-up round: first-call costs are not the overhead
            runs[key](0)
        recording_bytes.clear()
        with progress(total=repeats, desc="bench trial", unit="round", leave=False) as bar:
            for k in range(repeats):
                for key in order[k % 3:] + order[:k % 3]:
                    c0 = time.process_time()
                    dt, g = runs[key](k)
                    cpu[key].append(time.process_time() - c0)
                    times[key].append(dt)
                    grams[key].append(g)
                bar.update(1)
    med = {k: statistics.median(v) for k, v in times.items()}

    def paired(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

    return {"tilt": list(tilt), "repeats": repeats,
            **{f"{k}_s": v for k, v in times.items()},
            **{f"{k}_median_s": v for k, v in med.items()},
            "ratio": med["service"] / med["direct"],
            "paired_ratio": paired("service", "direct"),
            "fastest_ratio": min(times["service"]) / min(times["direct"]),
            "norec_ratio": med["service_norec"] / med["direct"],
            "norec_paired_ratio": paired("service_norec", "direct"),
            "norec_fastest_ratio": min(times["service_norec"]) / min(times["direct"]),
            "on_off_ratio": med["service"] / med["service_norec"],
            "on_off_paired_ratio": paired("service", "service_norec"),
            "on_off_fastest_ratio": min(times["service"]) / min(times["service_norec"]),
            **{f"{k}_cpu_median_s": statistics.median(v) for k, v in cpu.items()},
            "on_off_cpu_ratio": (statistics.median(cpu["service"])
                                 / statistics.median(cpu["service_norec"])),
            "recording_bytes_median": (statistics.median(recording_bytes)
                                       if recording_bytes else None),
            "grams": grams}


def run(args: argparse.Namespace) -> int:
    r = measure(tilt_from_args(args), args.repeats)

    def spread(xs: list[float]) -> str:
        return f"{min(xs) * 1e3:.0f}-{max(xs) * 1e3:.0f} ms"

    print(f"pour {r['tilt']} x {r['repeats']} rounds (rotated order, after a warm-up "
          "round):")
    print(f"  PourSim directly (reset+plan+run):  median {r['direct_median_s'] * 1e3:7.1f} ms  "
          f"({spread(r['direct_s'])}; cup {statistics.median(r['grams']['direct']):.1f} g)")
    print(f"  service, recording on (MCAP):       median {r['service_median_s'] * 1e3:7.1f} ms  "
          f"({spread(r['service_s'])}; measured "
          f"{statistics.median(r['grams']['service']):.1f} g)")
    print(f"  service, recording off:             median "
          f"{r['service_norec_median_s'] * 1e3:7.1f} ms  ({spread(r['service_norec_s'])}; "
          f"measured {statistics.median(r['grams']['service_norec']):.1f} g)")
    print(f"  ratio of the medians, recording on / direct: {r['ratio']:.3f}  "
          f"(overhead {100 * (r['ratio'] - 1):+.1f} %; target <= 1.10)")
    print(f"  ratio of the medians, recording off / direct: {r['norec_ratio']:.3f};  "
          f"on / off: {r['on_off_ratio']:.3f}")
    print(f"  median of the per-round ratios: on/direct {r['paired_ratio']:.3f}, off/direct "
          f"{r['norec_paired_ratio']:.3f}, on/off {r['on_off_paired_ratio']:.3f};  fastest / "
          f"fastest: on/direct {r['fastest_ratio']:.3f}, off/direct "
          f"{r['norec_fastest_ratio']:.3f}")
    print(f"  CPU of this process per pour (all its threads; median): direct "
          f"{r['direct_cpu_median_s'] * 1e3:.0f} ms, recording on "
          f"{r['service_cpu_median_s'] * 1e3:.0f} ms, off "
          f"{r['service_norec_cpu_median_s'] * 1e3:.0f} ms; on / off "
          f"{r['on_off_cpu_ratio']:.3f} (what other load on the machine moves least)")
    if r["recording_bytes_median"] is not None:
        print(f"  a trial's recording: median {r['recording_bytes_median'] / 1e3:.0f} kB")
    print(f"wrote {record.write(args, r)}")
    return 0


#: ``--help``'s description.
DESCRIPTION = (
    "Rounds of the same pour (by default about 400 g: the tilt defaults "
    "below), run directly with PourSim.run and through an embedded cell's "
    "Zenoh trial service with MCAP recording on and with it off, in a rotated "
    "order; prints the medians and their ratios.")


def register(subparsers: Any) -> None:
    add_pour_bench(
        subparsers, "trial",
        help="trial overhead: the Zenoh trial service vs PourSim.run directly",
        description=DESCRIPTION, tilt=DEFAULT_TILT, repeats=(11, "counted rounds of pours"),
        func=run)
