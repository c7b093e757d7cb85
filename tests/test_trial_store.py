"""The trial store: WAL, started-before-motion, completion, interrupted recovery, export."""

from __future__ import annotations

import csv
import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from baxter_pour import __version__
from baxter_pour.store import TRIAL_COLUMNS, StoreError, TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus

P = (1.0, 0.5, 1.0, 1.0, 0.5)


def _outcome(status: TrialStatus, grams: float | None, reason: str = "") -> TrialOutcome:
    return TrialOutcome(status=status, reason=reason, params=P, measured_g=grams,
                        scale_state="ok", tracking_error_rad=0.01, plan_digest="ab" * 32,
                        plan_duration_s=6.0, started_ns=1, finished_ns=2,
                        timings_s={"total": 0.5}, simulated=True)


def test_a_trial_is_started_before_it_completes(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        store.begin(trial_id="a", params=P, cell={"name": "sim", "simulated": True},
                    simulated=True, role="teleop")
        # Another connection sees the committed 'started' row (WAL, committed at once).
        other = sqlite3.connect(tmp_path / "t.db")
        try:
            assert other.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            assert other.execute("SELECT status FROM trials WHERE trial_id='a'").fetchone() == (
                "started",)
        finally:
            other.close()
        store.complete("a", _outcome(TrialStatus.OK, 201.5))
        row = store.trials()[0]
        assert row["status"] == "measured"
        assert row["measured_g"] == 201.5
        assert row["software_version"] == __version__
        assert row["simulated"] == 1
        assert row.params == P
        with pytest.raises(StoreError, match="status is 'measured'"):
            store.complete("a", _outcome(TrialStatus.OK, 1.0))
        with pytest.raises(StoreError, match="already in the store"):
            store.begin(trial_id="a", params=P, cell={"name": "sim"}, simulated=True,
                        role="teleop")


def test_a_failed_trial_is_never_a_measurement(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        store.begin(trial_id="b", params=P, cell={"name": "sim"}, simulated=True, role="x")
        store.complete("b", _outcome(TrialStatus.ABORTED, None, "scale stale: no reading"))
        row = store.trials()[0]
        assert row["status"] == "failed"
        assert row["measured_g"] is None
        assert row["reason"] == "scale stale: no reading"
        assert row["result_status"] == "aborted"


def test_a_started_row_of_a_dead_process_becomes_interrupted(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    code = (
        "import os, sys; from baxter_pour.store import TrialStore\n"
        f"s = TrialStore({str(db)!r}).open()\n"
        "s.begin(trial_id='c', params=(1,0.5,1,1,0.5), cell={'name':'sim'}, simulated=True,"
        " role='x')\n"
        "os._exit(0)\n"  # dies without completing (and without closing)
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    with TrialStore(db) as store:
        assert store.recovered == ["c"]
        row = store.trials()[0]
        assert row["status"] == "interrupted"
        assert row["measured_g"] is None
    with TrialStore(db) as store:
        assert store.recovered == []  # once only


def test_export_csv_and_json(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        for i, g in enumerate((10.0, None)):
            store.begin(trial_id=f"e{i}", params=P, cell={"name": "sim"}, simulated=True,
                        role="library", campaign="c1", search=f"draw-{i}")
            store.complete(f"e{i}", _outcome(TrialStatus.OK if g else TrialStatus.FAILED, g,
                                              "" if g else "infeasible pour"))
        c = store.export_csv(tmp_path / "t.csv")
        j = store.export_json(tmp_path / "t.json")
    with c.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["measured", "failed"]
    assert list(rows[0]) == list(TRIAL_COLUMNS)
    data = json.loads(j.read_text())
    assert data["trials"][0]["measured_g"] == 10.0
    assert data["trials"][1]["reason"] == "infeasible pour"
    assert data["trials"][0]["cell_config"] == {"name": "sim"}


def test_not_a_store_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.db"
    bad.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="not a usable trial store"):
        TrialStore(bad).open()
