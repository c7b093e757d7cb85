"""``baxter-pour bench campaign --cells 1,2``: the same seeded Fig. 2 campaign on a
:class:`~baxter_pour.bench.fleet.LocalFleet` of N ``cell --sim`` processes behind a
``baxter-pour router``, for each N, poured by this process as the campaign's client (a
:class:`~baxter_pour.campaign.pool.CellPool` over a client session on the router; a fresh
store per N).

Per N: the campaign's wall time (from the first pour asked to the report; the fleet's
start-up not counted), the pours (measured rows), seconds per pour, the speed-up against
the first N, the dispatch overhead per trial from the pool's
:class:`~baxter_pour.campaign.pool.DispatchRecord`\\ s (request → the cell's start: the
result's ``started_wall_ns`` minus the request's time; result → the next request on the
same cell), the CPU seconds of the router and of this client per pour, and whether the
report equals the first N's (:func:`comparable_report`: all but trial ids, timing and
cell names). After the last N, on its fleet: the router probe (small express messages
through the router process, the router's CPU per message; and its CPU while a client
publishes with no subscriber) and the streams a cell sends while a client subscribes to
``pour/**`` (per idle second and per trial): the figures docs/scaling.md projects from.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import logging
import os
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from baxter_pour import jsonio
from baxter_pour.bench import record
from baxter_pour.bench.fleet import LocalFleet, cpu_seconds
from baxter_pour.errors import CampaignError, CommandError
from drivers.link.messages import CellInfo
from drivers.link.session import STATE_QOS, LinkSession, Qos

log = logging.getLogger(__name__)

__all__ = ["RECORD_NAME", "comparable_report", "parse_cell_counts", "run"]

#: The record's bench name and file name (``<out>/campaign-cells.json``).
RECORD_NAME = "campaign-cells"
#: Keys of a campaign report that differ between runs of the same seeds on other cells:
#: trial ids, the store's path, the cells' names and descriptions, timing.
_VARYING_KEYS = frozenset({"trial_id", "trial_ids", "best_trial_id", "store", "cell", "cells",
                           "wall_s"})
#: The pour of the stream probe's trial (``bench sim``'s: forward 2 s at 0.9 rad/s,
#: steady 3 s, back 2 s at 0.9 rad/s).
_PROBE_TILT = (2.0, 0.9, 3.0, 2.0, 0.9)
#: How long the fleet's cells may take to be found by the client, seconds.
_FIND_TIMEOUT_S = 60.0


def parse_cell_counts(text: str) -> list[int]:
    """``"1,2"`` → ``[1, 2]``: distinct counts ≥ 1, in the order given."""
    try:
        counts = [int(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise CommandError(f"--cells {text!r}: give cell counts such as 1,2") from None
    if not counts or min(counts) < 1 or len(set(counts)) != len(counts):
        raise CommandError(f"--cells {text!r}: give distinct cell counts of at least 1, "
                           "such as 1,2")
    return counts


def comparable_report(report: Any) -> Any:
    """A campaign report without what differs between runs of the same seeds on other
    cells or stores (:data:`_VARYING_KEYS`, any ``*_ns`` key): what must be equal."""
    if isinstance(report, dict):
        return {k: comparable_report(v) for k, v in report.items()
                if k not in _VARYING_KEYS and not k.endswith("_ns")}
    if isinstance(report, list | tuple):
        return [comparable_report(v) for v in report]
    return report


def _options(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` with :data:`~baxter_pour.bench.campaign.CELLS_DEFAULTS` in place of the
    options left at their defaults (written back, so that the record's command is the
    run's), then ``--quick``'s over them (a copy)."""
    from baxter_pour.bench.campaign import CELLS_DEFAULTS, QUICK

    parser: argparse.ArgumentParser = args.bench_parser
    for key, value in CELLS_DEFAULTS.items():
        if getattr(args, key) == parser.get_default(key):
            setattr(args, key, value)
    return argparse.Namespace(**{**vars(args), **(QUICK if args.quick else {})})


def _simulated_only(info: CellInfo) -> CellInfo:
    if not info.simulated:
        raise CampaignError(f"cell {info.name} is a real robot cell (pid {info.pid} on "
                            f"{info.host}): the bench pours on its own simulated cells only")
    return info


def _quantiles_ms(values_ns: list[int]) -> dict[str, float | None]:
    if not values_ns:
        return {"median_ms": None, "p90_ms": None, "n": 0}
    a = np.asarray(values_ns, dtype=float) / 1e6
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "n": len(values_ns)}


def dispatch_overhead(records: list[Any]) -> dict[str, Any]:
    """Request → cell start and result → next request on the same cell, from the pool's
    dispatch records (those with a result)."""
    done = [r for r in records if r.result_ns]  # 0: did not happen
    to_start = [r.started_ns - r.requested_ns for r in done
                if r.started_ns and r.requested_ns]
    gaps: list[int] = []
    by_cell: dict[str, list[Any]] = {}
    for r in records:
        if r.requested_ns:
            by_cell.setdefault(r.cell, []).append(r)
    for rs in by_cell.values():
        rs.sort(key=lambda r: r.requested_ns)
        gaps += [b.requested_ns - a.result_ns for a, b in itertools.pairwise(rs)
                 if a.result_ns]
    per_cell = Counter(r.cell for r in done)
    return {"request_to_start": _quantiles_ms(to_start),
            "result_to_next_request": _quantiles_ms(gaps),
            "trials_per_cell": dict(sorted(per_cell.items()))}


def _wait_for_cells(session: LinkSession, n: int) -> None:
    from baxter_pour.cell.directory import find_cells, parse_cells

    pattern = parse_cells("sim*")
    deadline = time.monotonic() + _FIND_TIMEOUT_S
    while True:
        found = find_cells(session, pattern, timeout_s=1.0)
        if len(found) >= n:
            return
        if time.monotonic() > deadline:
            raise CampaignError(f"the fleet's {n} cell(s) not all found through the router "
                                f"within {_FIND_TIMEOUT_S:g} s: {[c.name for c in found]}")


def _one_count(n: int, spec: dict[str, Any], work: Path, *, probe: bool) -> dict[str, Any]:
    """The campaign on a fleet of ``n`` cells; with ``probe``, the router probe and the
    streams after it, on the same fleet."""
    from baxter_pour.campaign import LibraryConfig, run_fig2
    from baxter_pour.campaign.pool import CellPool
    from baxter_pour.cell.directory import parse_cells
    from baxter_pour.store import TrialStore

    t_start = time.perf_counter()
    with contextlib.ExitStack() as stack:
        fleet = stack.enter_context(LocalFleet(n, workdir=work / "fleet"))
        session = stack.enter_context(LinkSession(fleet.client_config(), cell="bench",
                                                  node="campaign"))
        store = stack.enter_context(TrialStore(work / "store.db"))
        _wait_for_cells(session, n)
        startup_s = time.perf_counter() - t_start
        pool = stack.enter_context(CellPool(session, parse_cells("sim*"),
                                            admit=_simulated_only))
        router0 = fleet.cpu_s("router")
        cells0 = [fleet.cpu_s(c) for c in fleet.names]
        load0 = _load_avg()
        t0, cpu0 = time.perf_counter(), time.process_time()
        report = run_fig2(store, pool, LibraryConfig(**spec["library"]),
                          campaign="bench-campaign-cells", methods=spec["methods"],
                          tols_g=spec["tols_g"], targets_g=spec["targets_g"],
                          max_pours=spec["max_pours"], seeds=spec["seeds"],
                          rule=spec["rule"])
        wall_s = time.perf_counter() - t0
        client_cpu_s = time.process_time() - cpu0
        router_cpu_s = _delta(fleet.cpu_s("router"), router0)
        cells_cpu_s = sum(filter(None, (_delta(fleet.cpu_s(c), c0)
                                        for c, c0 in zip(fleet.names, cells0, strict=True))))
        pours = store.count(status="measured")
        figures: dict[str, Any] = {
            "cells": n, "wall_s": wall_s, "startup_s": startup_s, "pours": pours,
            "s_per_pour": wall_s / pours if pours else None,
            "interrupted": store.count(status="interrupted"),
            "failed": store.count(status="failed"),
            "dispatch": dispatch_overhead(list(pool.dispatch)),
            "router_cpu_s": router_cpu_s,
            "router_cpu_ms_per_pour": (1e3 * router_cpu_s / pours
                                       if router_cpu_s is not None and pours else None),
            "client_cpu_s": client_cpu_s,
            "client_cpu_ms_per_pour": 1e3 * client_cpu_s / pours if pours else None,
            "cells_cpu_s": cells_cpu_s,
            "cells_cpu_ms_per_pour": 1e3 * cells_cpu_s / pours if pours else None,
            "store_bytes": (work / "store.db").stat().st_size,
            "load_avg_1m": [load0, _load_avg()],  # at the campaign's start and end
        }
        if probe:
            figures["router_probe"] = router_probe(fleet)
            figures["streams"], outcome, cell = stream_fanout(fleet, session, spec)
            figures["store_probe"] = store_probe(work / "store-probe.db", outcome, cell)
    return {"figures": figures, "report": report}


def _load_avg() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _delta(now: float | None, before: float | None) -> float | None:
    return None if now is None or before is None else now - before


def router_probe(fleet: LocalFleet, *, duration_s: float = 2.0,
                 payload_bytes: int = 200) -> dict[str, Any]:
    """Small express messages (``payload_bytes``, as a state sample) through the fleet's
    router process for ``duration_s``, as fast as they go: with no subscriber (the
    router's CPU: a client sends nothing no one subscribed to), then with one: messages
    received per second and the router's CPU per message forwarded, microseconds."""
    router_pid = fleet.process("router").pid
    cfg = fleet.client_config()
    key = "pour/bench-probe/probe"
    payload = b"\0" * payload_bytes
    out: dict[str, Any] = {"payload_bytes": payload_bytes, "duration_s": duration_s}
    with LinkSession(cfg, cell="bench-probe", node="pub") as pub, \
            LinkSession(cfg, cell="bench-probe", node="sub") as sub:
        # A state sample's priority and express flag, but blocking, not dropping: every
        # message reaches the subscriber, so the rate is what the path carries.
        publisher = pub.publisher(key, Qos(STATE_QOS.priority, zenoh.CongestionControl.BLOCK,
                                           express=True))
        got = [0]
        lock = threading.Lock()

        def on_sample(_: zenoh.Sample) -> None:
            with lock:
                got[0] += 1

        for phase in ("no_subscriber", "one_subscriber"):
            if phase == "one_subscriber":
                sub.subscribe(key, on_sample)
                from drivers.link.session import wait_matching

                if not wait_matching(publisher, 10.0):
                    raise CampaignError("router probe: the subscriber was not matched "
                                        "through the router within 10 s")
            c0, t0, sent = cpu_seconds(router_pid), time.perf_counter(), 0
            while time.perf_counter() - t0 < duration_s:
                for _ in range(50):
                    publisher.put(payload)
                sent += 50
            dt = time.perf_counter() - t0
            cpu = _delta(cpu_seconds(router_pid), c0)
            with lock:
                received, got[0] = got[0], 0
            out[phase] = {"sent_per_s": sent / dt, "received_per_s": received / dt,
                          "router_cpu_s_per_s": None if cpu is None else cpu / dt,
                          "router_cpu_us_per_message": (
                              None if cpu is None or not (received or sent)
                              else 1e6 * cpu / (received or sent))}
    return out


def stream_fanout(fleet: LocalFleet, session: LinkSession, spec: dict[str, Any]
                  ) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """What the cells send while a client subscribes to ``pour/**`` (a live view of
    every cell): samples per second of the fleet idle, and during one trial on its first
    cell (by key class: the arm's state, the turntable's, the scale's); with that trial's
    outcome and the cell's description."""
    from baxter_pour.campaign.runner import LinkRunner

    counts: Counter[str] = Counter()
    lock = threading.Lock()

    cells = set(fleet.names)

    def on_sample(sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 3 or parts[1] not in cells:  # e.g. the router probe's own key
            return
        with lock:
            counts["/".join(parts[2:3] + parts[-1:])] += 1

    def take() -> dict[str, int]:
        with lock:
            c = dict(counts)
            counts.clear()
        return c

    sub = session.subscribe("pour/**", on_sample)
    try:
        take()
        t0 = time.perf_counter()
        idle_window_s = 2.0
        threading.Event().wait(idle_window_s)  # a measuring window, not synchronisation
        idle = take()
        idle_s = time.perf_counter() - t0
        cell = fleet.names[0]
        runner = LinkRunner(session, cell)
        t0 = time.perf_counter()
        outcome = runner.run("fanout-probe", list(_PROBE_TILT), 0.0, {"campaign": "probe"})
        trial_s = time.perf_counter() - t0
        during = take()
    finally:
        session.undeclare(sub)
    return {"idle_cells": len(fleet.names), "idle_s": idle_s,
            "idle_per_s": {k: v / idle_s for k, v in sorted(idle.items())},
            "trial_s": trial_s, "during_trial": dict(sorted(during.items())),
            "during_trial_total": sum(during.values())}, outcome, runner.describe()


def store_probe(path: Path, outcome: Any, cell: dict[str, Any], *,
                trials: int = 200) -> dict[str, Any]:
    """What a campaign's store writes per pour, timed: ``trials`` begin + complete pairs
    (a ``started`` row with the cell's real description, then its real outcome) into a
    fresh store at ``path``, one after the other as one writer does."""
    import uuid

    from baxter_pour.store import TrialStore

    with TrialStore(path) as store:
        t0, cpu0 = time.perf_counter(), time.process_time()
        for _ in range(trials):
            tid = uuid.uuid4().hex
            store.begin(trial_id=tid, params=list(_PROBE_TILT), cell=cell, simulated=True,
                        role="search", campaign="store-probe", search="probe",
                        target_g=250.0, tol_g=10.0)
            store.complete(tid, outcome)
        wall_s = time.perf_counter() - t0
        cpu_s = time.process_time() - cpu0
    return {"trials": trials, "ms_per_trial": 1e3 * wall_s / trials,
            "cpu_ms_per_trial": 1e3 * cpu_s / trials,
            "bytes_per_trial": path.stat().st_size / trials}


@contextlib.contextmanager
def _workdir(args: argparse.Namespace) -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="bench-campaign-cells-") as tmp:
        yield Path(args.store_dir) if args.store_dir is not None else Path(tmp)


def run(args: argparse.Namespace) -> int:
    from baxter_pour.campaign import (
        LibraryConfig,
        fig2_targets,
        parse_methods,
        parse_seeds,
        parse_tols,
    )
    from baxter_pour.inputs import at_least

    counts = parse_cell_counts(args.cells)
    o = _options(args)
    if o.sim_config is not None:
        raise CommandError("--sim-config is the embedded cells': with --cells the cells are "
                           "`cell --sim` processes of the default simulated cell")
    seeds = parse_seeds(o.seeds)
    at_least("--max-pours", o.max_pours, 1)
    library = LibraryConfig(pours=o.library_pours, keep=o.library_keep,
                            max_pours=max(LibraryConfig().max_pours, o.library_pours))
    spec = {"seeds": seeds, "library": dataclasses.asdict(library),
            "methods": parse_methods(o.methods), "tols_g": parse_tols(o.tols),
            "targets_g": fig2_targets(o.targets, o.low, o.high), "max_pours": o.max_pours,
            "rule": o.rule}
    runs: list[dict[str, Any]] = []
    with _workdir(args) as work:
        for k, n in enumerate(counts):
            print(f"bench campaign --cells: {n} cell(s)...", flush=True)
            runs.append(_one_count(n, spec, work / f"cells-{n}",
                                   probe=k == len(counts) - 1))
    first = runs[0]
    base = comparable_report(first["report"])
    per_n = []
    for r in runs:
        f = r["figures"]
        f["speedup"] = first["figures"]["wall_s"] / f["wall_s"]
        f["report_equal"] = comparable_report(r["report"]) == base
        per_n.append(f)
    probe = per_n[-1].pop("router_probe", None)
    streams = per_n[-1].pop("streams", None)
    store_figures = per_n[-1].pop("store_probe", None)
    figures = {"protocol": "fig2", "seeds": seeds, "methods": spec["methods"],
               "tols_g": spec["tols_g"], "targets_g": spec["targets_g"],
               "max_pours": spec["max_pours"], "library": spec["library"],
               "rule": spec["rule"], "runs": per_n, "reports_equal": all(
                   f["report_equal"] for f in per_n),
               "router_probe": probe, "streams": streams, "store_probe": store_figures,
               "summary": first["report"]["summary"]}
    _table(figures, print)
    path = _write(args, figures)
    print(f"wrote {path}")
    return 0


def _ms(q: dict[str, Any], key: str) -> str:
    v = q.get(key)
    return "–" if v is None else f"{v:.1f}"


def _table(figures: dict[str, Any], echo: Any) -> None:
    from baxter_pour.campaign import format_table

    rows = []
    for f in figures["runs"]:
        d = f["dispatch"]
        rows.append({"cells": f["cells"], "wall s": f"{f['wall_s']:.1f}", "pours": f["pours"],
                     "s/pour": "–" if f["s_per_pour"] is None else f"{f['s_per_pour']:.2f}",
                     "speed-up": f"{f['speedup']:.2f}",
                     "request→start ms (median/p90)": f"{_ms(d['request_to_start'], 'median_ms')}"
                                                      f" / {_ms(d['request_to_start'], 'p90_ms')}",
                     "result→next ms (median/p90)":
                         f"{_ms(d['result_to_next_request'], 'median_ms')} / "
                         f"{_ms(d['result_to_next_request'], 'p90_ms')}",
                     "interrupted": f["interrupted"]})
    echo(format_table(rows, list(rows[0])))
    echo(f"reports equal: {'yes' if figures['reports_equal'] else 'NO'}")
    probe = figures.get("router_probe")
    if probe:
        one = probe["one_subscriber"]
        echo(f"router probe: {one['received_per_s']:.0f} messages/s of {probe['payload_bytes']}"
             f" B through the router, {one['router_cpu_us_per_message'] or 0:.1f} µs of "
             "router CPU each; with no subscriber the router used "
             f"{probe['no_subscriber']['router_cpu_s_per_s'] or 0:.3f} CPU-s/s")
    streams = figures.get("streams")
    if streams:
        per_cell = sum(streams["idle_per_s"].values()) / streams["idle_cells"]
        echo(f"streams to a subscriber of pour/**: {per_cell:.0f} samples/s per idle cell, "
             f"{streams['during_trial_total']} during one trial")
    store = figures.get("store_probe")
    if store:
        echo(f"store: {store['ms_per_trial']:.2f} ms per pour's begin + complete "
             f"({store['bytes_per_trial'] / 1e3:.1f} kB)")


def _write(args: argparse.Namespace, figures: dict[str, Any]) -> Path:
    out = Path(args.out)
    default = args.bench_parser.get_default("out")
    if out == Path(default):
        out = out.parent
    path = out if out.suffix == ".json" else out / f"{RECORD_NAME}.json"
    doc = record.envelope(RECORD_NAME, record.command_line(args), jsonio.strict(figures))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(jsonio.dumps(doc, indent=2) + "\n", encoding="utf-8")
    log.info("bench campaign --cells: wrote %s", path)
    return path
