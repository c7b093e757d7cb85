"""One library per cell: the library's pours belong to the cell (its geometry digest),
not to a method or a campaign; another cell's library is not used, and the command says
so; a store from before the digests is migrated and still read."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from baxter_pour.campaign import LibraryConfig, ensure_library, run_search, warn_if_unreachable
from baxter_pour.cli import main
from baxter_pour.store import _SCHEMA, SCHEMA_VERSION, TrialStore, cell_digests
from baxter_pour.trial import TrialOutcome, TrialStatus
from trajectories.cell import CellGeometry
from trajectories.tilt import TILT_PARAM_BOUNDS


class _ScriptedRunner:
    """A cell whose pour of ``params`` measures a smooth function of them (fast, no sim)."""

    def __init__(self, cell: str = "fake", geometry_digest: str = "a" * 64) -> None:
        self.cell = cell
        self.geometry_digest = geometry_digest
        self.runs = 0

    def describe(self) -> dict[str, Any]:
        return {"name": self.cell, "simulated": True, "geometry_digest": self.geometry_digest}

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: dict[str, str | float | int | bool]) -> TrialOutcome:
        self.runs += 1
        lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
        u = (np.asarray(params) - lo) / (hi - lo)
        grams = float(50.0 + 350.0 * np.mean(u))
        return TrialOutcome(status=TrialStatus.OK, reason="", params=tuple(params),
                            measured_g=grams, scale_state="ok", tracking_error_rad=0.0,
                            plan_digest="", plan_duration_s=1.0, started_ns=1,
                            finished_ns=2, timings_s={}, simulated=True)


def test_any_method_and_campaign_learns_from_the_cells_library(tmp_path: Path) -> None:
    config = LibraryConfig(pours=10)
    runner = _ScriptedRunner()
    with TrialStore(tmp_path / "t.db") as store:
        first = ensure_library(store, runner, config, campaign="learn-local")
        assert runner.runs == 10
        assert first.poured == 10
        again = ensure_library(store, runner, config, campaign="learn-gpr")
        assert runner.runs == 10
        assert again.poured == 0
        assert again.trial_ids == first.trial_ids
        # A larger library pours only the draws it lacks (the same sequence, extended).
        bigger = ensure_library(store, runner, LibraryConfig(pours=12), campaign="fig2")
        assert runner.runs == 12
        assert bigger.poured == 2
        np.testing.assert_array_equal(bigger.X[:10], first.X)


def test_a_library_of_another_geometry_is_not_used_and_the_command_says_so(
        tmp_path: Path) -> None:
    said: list[str] = []
    with TrialStore(tmp_path / "t.db") as store:
        ensure_library(store, _ScriptedRunner(geometry_digest="a" * 64),
                       LibraryConfig(pours=8), campaign="c", say=said.append)
        other = _ScriptedRunner(geometry_digest="b" * 64)
        lib = ensure_library(store, other, LibraryConfig(pours=8), campaign="c",
                             say=said.append)
    assert other.runs == 8
    assert lib.poured == 8
    with TrialStore(tmp_path / "t.db") as store:
        assert store.geometry_digests() == {"a" * 64: 8, "b" * 64: 8}
    assert any("library pours not used: 8 of cell" in s for s in said), said


def test_cell_digests_come_from_the_description() -> None:
    g = CellGeometry()
    geometry, library = cell_digests({"name": "sim", "geometry": g.to_dict()})
    assert geometry == g.digest()
    assert cell_digests({"name": "sim", "geometry_digest": g.digest()}) == (geometry, library)
    # A real cell's liquid (as configured) makes another library; no geometry, no digest.
    _, wet = cell_digests({"geometry_digest": g.digest(), "liquid": {"density": 1.0}})
    assert wet != library
    assert cell_digests({"name": "old"}) == (None, None)


def test_a_store_from_before_the_digests_is_migrated_and_still_read(tmp_path: Path) -> None:
    db = tmp_path / "old.db"
    old_schema = (_SCHEMA.replace(",\n    geometry_digest TEXT,\n    library_digest TEXT", "")
                  .replace(",\n    failure_kind TEXT,\n    owner_start_ticks INTEGER,\n"
                           "    owner_boot_id TEXT", "")
                  .replace(", 'expired'", ""))  # schema 1: no digests, no `expired`
    assert "geometry_digest" not in old_schema
    assert "expired" not in old_schema
    con = sqlite3.connect(db)
    con.executescript(old_schema)
    con.execute(
        "INSERT INTO trials (trial_id, campaign, role, search, t_f_s, rate_f_rad_s, t_s_s, "
        "t_r_s, rate_r_rad_s, cell, cell_config, simulated, software_version, status, "
        "measured_g, owner_host, owner_pid, created_ns) VALUES ('old1', 'learn-local', "
        "'library', 'draw-0', 1, 0.5, 1, 1, 0.5, 'sim', '{}', 1, '0.0', 'measured', 120.0, "
        "'h', 1, 1)")
    con.commit()
    con.close()
    with TrialStore(db) as store:
        row = store.trials()[0]
        assert row["measured_g"] == 120.0
        assert row["library_digest"] is None
        assert store.library_digests() == {None: 1}
        assert store.geometry_digests() == {None: 1}
        assert store.get_meta("schema_version") == SCHEMA_VERSION == 5
        assert "'expired'" in store.db.execute(
            "SELECT sql FROM sqlite_master WHERE name = 'trials'").fetchone()[0]
        said: list[str] = []
        runner = _ScriptedRunner()
        ensure_library(store, runner, LibraryConfig(pours=7), campaign="c", say=said.append)
        assert runner.runs == 7  # the old row is not this cell's library pour
        assert any("1 of an unknown cell" in s for s in said), said


def test_a_search_says_when_the_library_already_hits(tmp_path: Path) -> None:
    runner = _ScriptedRunner()
    with TrialStore(tmp_path / "t.db") as store:
        lib = ensure_library(store, runner, LibraryConfig(pours=8), campaign="c")
        target = float(lib.y[3])
        s = run_search(store, runner, lib.X, lib.y, target_g=target, tol_g=1.0,
                       method="local", campaign="c", search="s", ids0=lib.trial_ids,
                       show=False)
    assert s.pours == 0
    assert s.hit_in_library
    assert s.best_trial_id == lib.trial_ids[3]
    assert s.summary() == (f"the library already holds a pour within tolerance: trial "
                           f"{lib.trial_ids[3]}, {target:.1f} g")


def test_learn_gpr_after_local_pours_nothing_new_for_the_library(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "t.db"
    common = ["--tol", "10", "--library-keep", "8", "--max-pours", "2", "--store", str(store)]
    main(["learn", "--target", "165", "--method", "local", *common])
    first = capsys.readouterr()
    con = sqlite3.connect(store)
    try:
        library_rows = con.execute("SELECT COUNT(*) FROM trials WHERE role='library'"
                                   ).fetchone()[0]
    finally:
        con.close()
    assert library_rows >= 8
    assert "library library" not in first.err
    assert "\r" not in first.err  # stderr is no terminal here: plain lines
    main(["learn", "--target", "165", "--method", "gpr", *common])
    second = capsys.readouterr()
    con = sqlite3.connect(store)
    try:
        assert con.execute("SELECT COUNT(*) FROM trials WHERE role='library'"
                           ).fetchone()[0] == library_rows
        digests = {r[0] for r in con.execute("SELECT DISTINCT geometry_digest FROM trials")}
    finally:
        con.close()
    assert digests == {CellGeometry().digest()}
    assert "none poured now" in second.err, second.err
    assert "library pour " not in second.err
    # The sim's seed-0 library (library noise seeds of seed 0) holds pours of 160 and
    # 168 g: both methods say it hits, pouring 0.
    for out in (first.out, second.out):
        assert "the library already holds a pour within tolerance: trial" in out, out


def test_a_target_outside_the_librarys_reach_is_warned_not_refused(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    runner = _ScriptedRunner()
    with TrialStore(tmp_path / "t.db") as store:
        lib = ensure_library(store, runner, LibraryConfig(pours=8), campaign="c")
        target = float(lib.y.max()) + 50.0
        assert warn_if_unreachable(target, lib.y)
        assert not warn_if_unreachable(float(np.median(lib.y)), lib.y)
    assert f"target {target:g} g is outside what the library reached" in caplog.text


def test_learn_refuses_a_cell_whose_geometry_differs_from_its_library(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The store's library of cell ``sim`` was poured on another geometry: ``learn`` on a
    cell ``sim`` of the default geometry refuses (exit 2) before it pours anything."""
    store_path = tmp_path / "t.db"
    with TrialStore(store_path) as store:
        ensure_library(store, _ScriptedRunner(cell="sim", geometry_digest="b" * 64),
                       LibraryConfig(pours=8), campaign="c")
        before = store.count()
    code = main(["learn", "--target", "250", "--tol", "20", "--store", str(store_path),
                 "--library-pours", "8"])
    assert code == 2
    err = capsys.readouterr().err
    assert "but its library in" in err, err
    assert "bbbbbbbb" in err, err
    with TrialStore(store_path) as store:
        assert store.count() == before  # nothing poured, nothing recorded
