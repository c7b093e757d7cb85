"""``baxter_pour.bench.fleet.LocalFleet``: a router and ``cell --sim`` processes on
loopback, started, found, killed, restarted and closed with nothing left running."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from baxter_pour.bench.fleet import FleetError, LocalFleet, cell_names
from baxter_pour.cell.client import describe_cell
from drivers.link.session import LinkSession


def _gone(pid: int) -> bool:
    """Whether no process ``pid`` exists (reaped: not even a zombie)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("router", [True, False], ids=["router", "peers"])
def test_fleet_starts_kills_restarts_and_closes_its_processes(tmp_path: Path,
                                                              router: bool) -> None:
    with LocalFleet(2, router=router, workdir=tmp_path) as fleet:
        assert fleet.names == ["sim1", "sim2"]
        assert fleet.running() == ["sim1", "sim2"]
        if router:
            assert fleet.router_endpoint is not None
            assert fleet.client_arguments() == ["--router", fleet.router_endpoint]
            assert fleet.process("router").running
        else:
            assert fleet.router_endpoint is None
            assert fleet.client_arguments()[::2] == ["--connect", "--connect"]
        pids = {n: fleet.process(n).pid for n in ("sim1", "sim2")}
        with LinkSession(fleet.client_config(), cell="sim1", node="probe") as s:
            infos = [describe_cell(s, n) for n in ("sim1", "sim2")]
            assert [(i.name, i.simulated, i.pid) for i in infos] == [
                ("sim1", True, pids["sim1"]), ("sim2", True, pids["sim2"])]
            assert infos[0].geometry_digest == infos[1].geometry_digest

            assert fleet.kill("sim2") == -9
            assert fleet.running() == ["sim1"]
            assert _gone(pids["sim2"] or 0)
            line = fleet.start_cell("sim2")
            assert line.startswith("cell sim2 (simulated) serving")
            new_pid = fleet.process("sim2").pid
            assert new_pid != pids["sim2"]
            if router:  # the router tells a client of a cell that joins
                assert describe_cell(s, "sim2").pid == new_pid
        if not router:  # a peer connects to its endpoints when it opens
            with LinkSession(fleet.client_config(), cell="sim1", node="probe") as s:
                assert describe_cell(s, "sim2").pid == new_pid
        procs = [fleet.process(n) for n in ("sim1", "sim2")]
        if router:
            procs.append(fleet.process("router"))
    # Closed: SIGTERM stopped each cleanly, every pipe closed and reader joined.
    assert [p.proc.returncode for p in procs if p.proc is not None] == [0] * len(procs)
    assert all(p.reader is None for p in procs)
    assert all(p.proc is not None and p.proc.stdout is not None and p.proc.stdout.closed
               for p in procs)
    assert all(_gone(p.pid or 0) for p in procs)
    assert "served 0 trial(s)" in (tmp_path / "sim1.out").read_text()


def test_a_cell_that_exits_early_is_a_fleet_error_quoting_its_stderr(tmp_path: Path) -> None:
    fleet = LocalFleet(["bad"], router=False, workdir=tmp_path,
                       cell_arguments=["--stream-rate-hz", "-1"])
    with pytest.raises(FleetError, match=r"fleet process bad \(pid \d+\) exited with code "
                                         r"[1-9]") as err:
        fleet.open()
    assert "stream" in str(err.value)  # the cell's own sentence, from its stderr
    assert fleet.running() == []


def test_a_cell_not_ready_in_time_is_a_fleet_error_and_is_stopped(tmp_path: Path) -> None:
    fleet = LocalFleet(1, router=False, workdir=tmp_path, start_timeout_s=0.05)
    with pytest.raises(FleetError, match=r"did not print 'cell sim1 \(simulated\) serving' "
                                         r"within 0.05 s"):
        fleet.open()
    assert fleet.running() == []


def test_cell_names_are_counted_or_given_never_repeated() -> None:
    assert cell_names(3) == ["sim1", "sim2", "sim3"]
    assert cell_names(["a", "b"]) == ["a", "b"]
    with pytest.raises(FleetError, match="at least one cell, got 0"):
        cell_names(0)
    with pytest.raises(FleetError, match=r"repeat: \['a', 'a'\]"):
        cell_names(["a", "a"])


def test_bench_cell_counts_are_distinct_and_positive() -> None:
    from baxter_pour.bench.campaign_cells import parse_cell_counts
    from baxter_pour.errors import CommandError

    assert parse_cell_counts("1,2") == [1, 2]
    assert parse_cell_counts("4") == [4]
    for bad in ("", "0,1", "1,1", "one"):
        with pytest.raises(CommandError, match="--cells"):
            parse_cell_counts(bad)


def test_comparable_report_drops_only_ids_timing_and_cells() -> None:
    from baxter_pour.bench.campaign_cells import comparable_report

    a: dict[str, Any] = {"searches": [{"best_trial_id": "x1", "pours": 2, "history_g": [1.0, 2.0],
                       "cell": "sim1"}], "store": "a.db", "wall_s": 3.0, "t_ns": 5,
         "summary": [{"mean_pours": 2.0}]}
    b: dict[str, Any] = {"searches": [{"best_trial_id": "y9", "pours": 2, "history_g": [1.0, 2.0],
                       "cell": "sim2"}], "store": "b.db", "wall_s": 9.0, "t_ns": 7,
         "summary": [{"mean_pours": 2.0}]}
    assert comparable_report(a) == comparable_report(b)
    b["searches"][0]["history_g"] = [1.0, 2.5]  # a gram differs: not equal
    assert comparable_report(a) != comparable_report(b)


def test_dispatch_overhead_per_trial_and_per_cell() -> None:
    from baxter_pour.bench.campaign_cells import dispatch_overhead
    from baxter_pour.campaign.pool import DispatchRecord

    ms = 1_000_000
    records = [DispatchRecord("sim1", "a", 0, 10 * ms, 12 * ms, 100 * ms, 101 * ms),
               DispatchRecord("sim2", "b", 0, 11 * ms, 15 * ms, 90 * ms, 91 * ms),
               DispatchRecord("sim1", "c", 0, 130 * ms, 131 * ms, 200 * ms, 201 * ms),
               DispatchRecord("sim2", "d", 0, 95 * ms, 0, 0, 96 * ms)]  # no result
    d = dispatch_overhead(records)
    assert d["request_to_start"]["n"] == 3
    assert d["request_to_start"]["median_ms"] == pytest.approx(2.0)
    # result -> next request on the same cell: sim1 100 -> 130, sim2 90 -> 95
    assert d["result_to_next_request"]["n"] == 2
    assert d["result_to_next_request"]["median_ms"] == pytest.approx(17.5)
    assert d["trials_per_cell"] == {"sim1": 2, "sim2": 1}
