"""Issue 18's end-to-end test: four processes on loopback (``baxter-pour router``, two
``baxter-pour cell --sim`` and a ``baxter-pour campaign --cells 'sim*'`` client through the
router); one cell SIGKILLed mid-trial; the campaign finishes on the other cell, its report
equals the single-cell report of the same seeds, and its store holds every pour once (the
killed cell's in-flight pour an ``interrupted`` row, poured again on the other cell)."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

from baxter_pour.bench.campaign_cells import comparable_report
from baxter_pour.bench.fleet import LocalFleet
from baxter_pour.bench.record import REPO_ROOT
from baxter_pour.store import PARAM_COLUMNS

#: A small seeded Fig. 2 campaign: a library of 7 kept pours (the fewest the learners
#: take), 3 targets at 10 g, at most 3 pours each (some 15 pours).
CAMPAIGN = ["campaign", "--protocol", "fig2", "--methods", "local", "--targets", "3",
            "--tols", "10", "--library-pours", "7", "--library-keep", "7", "--max-pours",
            "3", "--seeds", "1", "--rule", "new-pour", "--no-record"]
#: The killed cell's pour is one begun this recently (a pour takes over a second on the
#: simulated cell): it is still running on the cell, its result far from sent.
_FRESH_NS = 400_000_000
#: Measured rows before the kill: the campaign is well under way on both cells.
_MEASURED_BEFORE_KILL = 3
_TIMEOUT_S = 120.0


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}


def _campaign(words: list[str], store: Path, out: Path, log: Path) -> subprocess.Popen[str]:
    with log.open("w") as f:
        return subprocess.Popen([sys.executable, "-m", "baxter_pour", *CAMPAIGN, *words,
                                 "--store", str(store), "--out", str(out)],
                                stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                text=True, env=_env(), cwd=out.parent)


def _rows(store: Path) -> list[dict[str, Any]]:
    """The store's rows, read-only (the campaign may still write it)."""
    db = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5.0)
    try:
        db.row_factory = sqlite3.Row
        return [dict(r) for r in db.execute("SELECT * FROM trials ORDER BY id")]
    finally:
        db.close()


def _kill_mid_trial(fleet: LocalFleet, cell: str, store: Path,
                    campaign: subprocess.Popen[str], log: Path) -> dict[str, Any]:
    """SIGKILL ``cell`` while a pour just begun on it runs, once the campaign measured a
    few pours; that pour's row. Polls the store file (read-only) every 20 ms."""
    deadline = time.monotonic() + _TIMEOUT_S
    tick = threading.Event()  # never set: a wait with a timeout between two looks
    while time.monotonic() < deadline:
        assert campaign.poll() is None, f"campaign ended before the kill:\n{log.read_text()}"
        try:
            rows = _rows(store)
        except sqlite3.OperationalError:  # not there yet, or its schema not yet
            rows = []
        measured = sum(r["status"] == "measured" for r in rows)
        now = time.time_ns()
        fresh = [r for r in rows if r["status"] == "started" and r["cell"] == cell
                 and now - r["created_ns"] < _FRESH_NS]
        if measured >= _MEASURED_BEFORE_KILL and fresh:
            assert fleet.kill(cell) == -9
            return fresh[-1]
        tick.wait(0.02)
    raise AssertionError(f"no pour of {cell} seen begun within {_TIMEOUT_S} s")


def _pours(rows: list[dict[str, Any]]) -> Counter[tuple[Any, ...]]:
    """Each measured pour by what makes it the same pour anywhere: role, search, its
    parameters and its grams."""
    return Counter((r["role"], r["search"], *(r[c] for c in PARAM_COLUMNS), r["measured_g"])
                   for r in rows if r["status"] == "measured")


def test_campaign_on_two_cells_survives_one_killed_and_reports_as_one_cell(
        tmp_path: Path) -> None:
    t0 = time.monotonic()
    multi_store, multi_out = tmp_path / "cells.db", tmp_path / "cells-out"
    with LocalFleet(2, workdir=tmp_path / "fleet") as fleet:
        campaign = _campaign(["--cells", "sim*", *fleet.client_arguments()], multi_store,
                             multi_out, tmp_path / "cells.log")
        try:
            killed = _kill_mid_trial(fleet, "sim2", multi_store, campaign,
                                     tmp_path / "cells.log")
            rc = campaign.wait(timeout=_TIMEOUT_S)
        finally:
            if campaign.poll() is None:
                campaign.kill()
                campaign.wait()
        assert fleet.running() == ["sim1"]
    text = (tmp_path / "cells.log").read_text()
    assert rc == 0, text
    multi_s = time.monotonic() - t0

    # The reference: the same campaign on the embedded default cell, one pour at a time.
    one_store, one_out = tmp_path / "one.db", tmp_path / "one-out"
    reference = _campaign([], one_store, one_out, tmp_path / "one.log")
    assert reference.wait(timeout=_TIMEOUT_S) == 0, (tmp_path / "one.log").read_text()

    multi = json.loads((multi_out / "fig2.json").read_text())
    one = json.loads((one_out / "fig2.json").read_text())
    assert comparable_report(multi) == comparable_report(one)
    assert multi["summary"] == one["summary"]

    rows, one_rows = _rows(multi_store), _rows(one_store)
    by_id = {r["trial_id"]: r for r in rows}
    # The killed cell's pour: interrupted, never measured, poured again on sim1.
    assert by_id[killed["trial_id"]]["status"] == "interrupted"
    assert [r["trial_id"] for r in rows if r["status"] == "interrupted"] == [
        killed["trial_id"]]
    again = [r for r in rows if r["status"] == "measured"
             and (r["role"], r["search"], *(r[c] for c in PARAM_COLUMNS))
             == (killed["role"], killed["search"], *(killed[c] for c in PARAM_COLUMNS))]
    assert [r["cell"] for r in again] == ["sim1"]
    # Every pour once, the same pours with the same grams as on one cell.
    assert max(_pours(rows).values()) == 1
    assert _pours(rows) == _pours(one_rows)
    assert {r["status"] for r in rows} == {"measured", "interrupted"}
    # Both cells poured, and sim2 nothing after its kill.
    cells = Counter(r["cell"] for r in rows if r["status"] == "measured")
    assert cells["sim1"] > 0
    assert cells["sim2"] > 0
    assert all(r["created_ns"] <= killed["created_ns"] for r in rows if r["cell"] == "sim2")
    assert multi_s < _TIMEOUT_S
