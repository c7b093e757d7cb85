"""The closed loop end to end through real Zenoh sessions: a short campaign in the
embedded simulated cell, a teleoperated trial from the CLI against a cell in another
process, and a campaign resumed after its process was killed with SIGKILL."""

from __future__ import annotations

import itertools
import json
import os
import queue
import re
import signal
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from baxter_pour.campaign import LinkRunner, recorded_trial, wait_for_cell
from baxter_pour.cli import main
from baxter_pour.store import TrialStore
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

pytestmark = pytest.mark.slow

_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
_CLI = [sys.executable, "-m", "baxter_pour"]


class Proc:
    """A subprocess whose stdout lines arrive on a queue (read by a joined thread)."""

    def __init__(self, args: list[str]) -> None:
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, env=_ENV)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self._t = threading.Thread(target=self._read, name="proc-reader", daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, pattern: str, timeout_s: float, count: int = 1) -> str:
        """Block until the ``count``-th stdout line matching ``pattern`` (or fail)."""
        rx = re.compile(pattern)
        found = 0
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                pytest.fail(f"no line matching {pattern!r} within {timeout_s} s; output:\n"
                            + "".join(self.seen[-30:]))
            if line is None:
                pytest.fail(f"process ended before {pattern!r}; output:\n"
                            + "".join(self.seen[-30:]))
            self.seen.append(line)
            if rx.search(line):
                found += 1
                if found == count:
                    return line

    def finish(self, timeout_s: float = 60.0) -> int:
        rc = self.p.wait(timeout=timeout_s)
        self._t.join(timeout=timeout_s)
        while True:
            line = self.lines.get_nowait() if not self.lines.empty() else None
            if line is None:
                break
            self.seen.append(line)
        assert self.p.stdout is not None
        self.p.stdout.close()
        return rc

    @property
    def output(self) -> str:
        return "".join(self.seen)


@contextmanager
def running(args: list[str]) -> Iterator[Proc]:
    proc = Proc(args)
    try:
        yield proc
    finally:
        if proc.p.poll() is None:
            proc.p.kill()
        proc.finish()


def test_a_short_fig2_campaign_in_the_embedded_sim_cell(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    store = tmp_path / "trials.db"
    out = tmp_path / "report"
    rc = main(["campaign", "--protocol", "fig2", "--methods", "local", "--tols", "30",
               "--targets", "2", "--low", "150", "--high", "250", "--library-keep", "8",
               "--max-pours", "8", "--store", str(store), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    report = json.loads((out / "fig2.json").read_text())
    assert report["library_kept"] == 8
    assert len(report["searches"]) == 2
    assert (out / "fig2.png").stat().st_size > 10_000
    assert "mean_pours" in text
    db = sqlite3.connect(store)
    try:
        search_pours = db.execute("SELECT COUNT(*) FROM trials WHERE role='search' AND "
                                  "status='measured'").fetchone()[0]
        statuses = {r[0] for r in db.execute("SELECT DISTINCT status FROM trials")}
    finally:
        db.close()
    assert search_pours == sum(s["pours"] for s in report["searches"])
    assert statuses <= {"measured", "failed"}
    for s in report["searches"]:  # each search either hit or says why not
        assert s["success"] or s["reason"]


def test_teleoperated_trial_from_the_cli_against_a_cell_in_another_process(
        tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    store = tmp_path / "cell.db"
    with running([*_CLI, "cell", "--sim", "--cell", "tele", "--listen", endpoint,
                  "--store", str(store)]) as cell:
        cell.wait_for(r"serving pour/tele/trial", timeout_s=120)
        trial = subprocess.run(
            [*_CLI, "trial", "--cell", "tele", "--connect", endpoint, "--t-f", "1.88",
             "--rate-f", "0.97", "--t-s", "0.34", "--t-r", "1.77", "--rate-r", "0.98",
             "--json", "--store", str(tmp_path / "teleop.db")], capture_output=True,
            text=True, timeout=180, env=_ENV, check=False)
        assert trial.returncode == 0, trial.stdout + trial.stderr
        assert "cell tele: simulated, geometry " in trial.stderr  # who answered
        result = json.loads(trial.stdout.strip().splitlines()[-1])
        bad = subprocess.run(
            [*_CLI, "trial", "--cell", "tele", "--connect", endpoint, "--t-f", "9",
             "--rate-f", "0.97", "--t-s", "0.34", "--t-r", "1.77", "--rate-r", "0.98",
             "--store", str(tmp_path / "teleop.db")],
            capture_output=True, text=True, timeout=180, env=_ENV, check=False)
        # The command line refuses it before sending (exit 2); the cell refuses it too,
        # when a client sends it anyway (recorded as the command line records a trial).
        with LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(endpoint,)), cell="tele", node="raw") as s, \
                TrialStore(tmp_path / "teleop.db") as client_store:
            runner = LinkRunner(s, "tele", timeout_s=180)
            wait_for_cell(runner, timeout_s=60)
            refused = recorded_trial(client_store, runner, [9.0, 0.97, 0.34, 1.77, 0.98],
                                     role="teleop", campaign="teleop", search=None,
                                     target_g=None, tol_g=None)
        cell.p.send_signal(signal.SIGTERM)
        assert cell.finish() == 0
    assert result["status"] == "ok"
    assert result["simulated"] is True
    assert 50.0 < result["measured_g"] < 450.0  # a real pour: some, not more than the fill
    assert result["scale_state"] == "ok"
    assert bad.returncode == 2
    assert "argument --t-f: 9 is outside [0.3, 2] s" in bad.stderr
    assert not refused.ok
    assert "t_f_s = 9.0 is outside its range" in (refused.reason or "")
    assert "served 2 trial(s)" in cell.output
    db = sqlite3.connect(store)
    try:
        rows = db.execute("SELECT status, measured_g, reason FROM trials ORDER BY id").fetchall()
    finally:
        db.close()
    assert rows[0][0] == "measured"
    assert rows[0][1] == pytest.approx(result["measured_g"])
    assert rows[1][0] == "failed"
    assert rows[1][1] is None
    assert "invalid tilt" in rows[1][2]
    db = sqlite3.connect(tmp_path / "teleop.db")  # the client records them too
    try:
        teleop = db.execute("SELECT status, role FROM trials ORDER BY id").fetchall()
    finally:
        db.close()
    assert teleop == [("measured", "teleop"), ("failed", "teleop")]


def test_a_campaign_killed_mid_run_resumes_with_nothing_lost_or_counted_twice(
        tmp_path: Path) -> None:
    store = tmp_path / "trials.db"
    args = [*_CLI, "learn", "--target", "250", "--tol", "20", "--library-pours", "12",
            "--max-pours", "3", "--store", str(store)]
    with running(args) as first:
        first.wait_for(r"library pour +5:", timeout_s=180)
        first.p.send_signal(signal.SIGKILL)
        assert first.finish() == -signal.SIGKILL
    db = sqlite3.connect(store)
    try:
        before = db.execute("SELECT search, status FROM trials ORDER BY id").fetchall()
    finally:
        db.close()
    done_before = [s for s, st in before if st in ("measured", "failed")]
    started_before = [s for s, st in before if st == "started"]
    assert len(done_before) >= 5
    with running(args) as second:
        rc = second.finish(timeout_s=300)
    db = sqlite3.connect(store)
    try:
        after = db.execute("SELECT search, status, role FROM trials ORDER BY id").fetchall()
    finally:
        db.close()
    library = [(s, st) for s, st, role in after if role == "library"]
    finished = [s for s, st in library if st in ("measured", "failed")]
    # Every draw once, the ones done before the kill not repeated, none lost.
    assert sorted(finished) == sorted(f"draw-{i}" for i in range(12)), second.output
    assert set(done_before) <= set(finished)
    interrupted = [s for s, st in library if st == "interrupted"]
    assert interrupted == started_before
    if started_before:
        assert "interrupted trial(s)" in second.output
    assert not [r for r in after if r[1] == "started"]
    assert "pours kept of 12 drawn" in second.output
    assert rc in (0, 1), second.output  # 1: the small library did not reach the target


def test_a_short_fig3_campaign_grows_the_library_target_by_target(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "trials.db"
    out = tmp_path / "report"
    rc = main(["campaign", "--protocol", "fig3", "--methods", "local", "--targets", "4",
               "--repeats", "2", "--library-keep", "12", "--max-pours", "8",
               "--store", str(store), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    report = json.loads((out / "fig3.json").read_text())
    assert report["protocol"] == "fig3"
    assert report["library_kept"] == 12
    searches = report["searches"]
    assert [(s["repeat"], s["target_g"]) for s in searches] == [
        (r, t) for r in (0, 1) for t in (100.0, 200.0, 300.0, 400.0)]
    for rep in (0, 1):
        run = [s for s in searches if s["repeat"] == rep]
        # Each repeat starts from the initial library and keeps every pour of its
        # earlier targets: a target starts with exactly the earlier targets' pours added.
        assert run[0]["library_size"] == report["library_kept"]
        for before, after in itertools.pairwise(run):
            assert after["library_size"] == before["library_size"] + before["pours"]
        assert sum(s["pours"] for s in run) > 0
        assert run[-1]["library_size"] > run[0]["library_size"]
        assert all(s["success"] or s["reason"] for s in run)
    # The summary: bins ordered by library size, covering every search once, each mean
    # the mean of the searches in its range.
    bins = report["summary"]
    assert sum(b["targets"] for b in bins) == len(searches)
    for a, b in itertools.pairwise(bins):
        assert a["library_to"] < b["library_from"]
    for b in bins:
        inside = [s["pours"] for s in searches
                  if b["library_from"] <= s["library_size"] <= b["library_to"]]
        assert len(inside) == b["targets"]
        assert b["mean_pours"] == pytest.approx(sum(inside) / len(inside))
    assert len(bins) >= 2
    png = (out / "fig3.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 10_000
    assert "library_from" in text
