"""Red team, the store (issue 12): a result survives a database that stays locked or
full, a lost cell's draw is redone on resume, rows are recovered by process start time,
read-only commands write nothing, damaged or empty files are refused in one line."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import pytest

from baxter_pour.campaign import recorded_trial
from baxter_pour.campaign.runner import embedded_sim_cell
from baxter_pour.cli import main
from baxter_pour.errors import ExitCode
from baxter_pour.store import (
    STATUSES,
    StoreError,
    StoreWriteError,
    TrialStore,
    _proc_stat,
    journal_path,
)
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link.session import free_port
from tests.test_loop_e2e import _CLI, running

P = (1.0, 0.5, 1.0, 1.0, 0.5)


def _outcome(grams: float | None, status: Any = TrialStatus.OK,
             reason: str = "") -> TrialOutcome:
    return TrialOutcome(status=status, reason=reason, params=P, measured_g=grams,
                        scale_state="ok", tracking_error_rad=0.01, plan_digest="ab" * 32,
                        plan_duration_s=6.0, started_ns=1, finished_ns=2,
                        timings_s={"total": 0.5}, simulated=True)


def _begin(store: TrialStore, tid: str, **kw: Any) -> None:
    store.begin(trial_id=tid, params=P, cell={"name": "sim"}, simulated=True,
                role=kw.pop("role", "library"), **kw)


def _fast(path: Path, **kw: Any) -> TrialStore:
    """A store that gives up on a lock quickly (the default waits about 30 s)."""
    return TrialStore(path, busy_timeout_s=0.05, write_attempts=2, backoff_s=0.01, **kw)


# -- 1. the result survives an unwritable database -----------------------------------
def test_a_result_written_under_a_held_lock_is_journalled_and_in_the_store_after(
        tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with _fast(db) as store:
        _begin(store, "a")
        locker = sqlite3.connect(db, isolation_level=None)
        try:
            locker.execute("BEGIN EXCLUSIVE")  # another process holds the write lock
            store.complete("a", _outcome(246.0))  # no error: the measurement is kept
            assert journal_path(db).exists()
            line = json.loads(journal_path(db).read_text().splitlines()[0])
            assert line["trial_id"] == "a"
            assert line["values"]["measured_g"] == 246.0
            # The database still says started, this process already reads it measured,
            # and so does a read-only open (no lock needed, nothing written).
            assert locker.execute("SELECT status FROM trials").fetchone() == ("started",)
            assert store.trials(status="measured")[0]["measured_g"] == 246.0
            with TrialStore(db, read_only=True) as ro:
                assert ro.trials()[0]["status"] == "measured"
        finally:
            locker.execute("ROLLBACK")
            locker.close()
    with TrialStore(db) as store:  # the lock has ended: the next open replays it
        assert store.replayed == ["a"]
        row = store.trials()[0]
        assert (row["status"], row["measured_g"]) == ("measured", 246.0)
        assert store.recovered == []  # a journalled row is never "interrupted"
    assert not journal_path(db).exists()


def test_the_journal_replays_in_the_same_process_once_the_lock_ends(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with _fast(db) as store:
        _begin(store, "a")
        locker = sqlite3.connect(db, isolation_level=None)
        locker.execute("BEGIN EXCLUSIVE")
        store.complete("a", _outcome(100.0))
        locker.execute("ROLLBACK")
        locker.close()
        _begin(store, "b")  # the next write first writes what was journalled
        assert store.replayed == ["a"]
        assert not journal_path(db).exists()
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT trial_id, status, measured_g FROM trials ORDER BY id"
                           ).fetchall() == [("a", "measured", 100.0), ("b", "started", None)]
    finally:
        con.close()


def test_a_full_database_journals_the_result(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with _fast(db) as store:
        _begin(store, "a")
        pages = store.db.execute("PRAGMA page_count").fetchone()[0]
        store.db.execute(f"PRAGMA max_page_count = {pages}")  # the disk is full
        store.complete("a", _outcome(None, TrialStatus.ABORTED, "x" * 20_000))
        assert journal_path(db).exists()
    with TrialStore(db) as store:
        row = store.trials()[0]
        assert row["status"] == "failed"
        assert row["reason"] == "x" * 20_000


def test_journal_replay_is_idempotent_and_skips_a_torn_line(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with TrialStore(db) as store:
        _begin(store, "a")
        store.complete("a", _outcome(50.0))
        _begin(store, "b")
        _begin(store, "c")
    # A journal of an already written result (a crash between the replay's commit and
    # the journal's removal), a pending one, and a line torn by a crash while appending.
    journal_path(db).write_text(
        json.dumps({"trial_id": "a", "values": {"status": "measured", "measured_g": 999.0}})
        + "\n" + json.dumps({"trial_id": "b", "values": {"status": "measured",
                                                         "measured_g": 75.0}})
        + "\n" + '{"trial_id": "c", "val')
    # A journal claimed by a replay that crashed, with a key that is no column (it
    # would be spliced into the UPDATE).
    claimed = journal_path(db).with_name(journal_path(db).name + ".replay-1-1")
    claimed.write_text(json.dumps({"trial_id": "c", "values": {
        "status": "measured", "measured_g": 1.0,
        "status = 'measured', measured_g = 5 WHERE 1 --": 0}}) + "\n")
    with TrialStore(db) as store:
        assert sorted(store.replayed) == ["b", "c"]
        assert [(r["trial_id"], r["measured_g"]) for r in store.trials()] == [
            ("a", 50.0), ("b", 75.0), ("c", 1.0)]
    assert not claimed.exists()
    assert not journal_path(db).exists()
    with TrialStore(db) as store:
        assert store.replayed == []


def test_a_journalled_result_of_a_row_not_in_the_database_is_kept(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with TrialStore(db) as store:
        _begin(store, "a")
    journal_path(db).write_text(json.dumps(
        {"trial_id": "elsewhere", "values": {"status": "measured", "measured_g": 3.0}}) + "\n")
    with TrialStore(db) as store:
        assert store.replayed == []
    assert "elsewhere" in journal_path(db).read_text()  # not dropped


def test_a_store_locked_at_open_is_one_error_of_exit_1(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with TrialStore(db):
        pass
    locker = sqlite3.connect(db, isolation_level=None)
    try:
        locker.execute("BEGIN EXCLUSIVE")
        with pytest.raises(StoreWriteError, match=r"t\.db: database is locked") as err:
            _fast(db).open()
        assert err.value.exit_code == ExitCode.FAILED
    finally:
        locker.execute("ROLLBACK")
        locker.close()


# -- 3. recovery by process start time --------------------------------------------------
def _own(db: Path, tid: str, pid: int, ticks: int | None, boot: str | None = None) -> None:
    con = sqlite3.connect(db)
    try:
        with con:
            if boot is None:
                con.execute("UPDATE trials SET owner_pid = ?, owner_start_ticks = ? "
                            "WHERE trial_id = ?", (pid, ticks, tid))
            else:
                con.execute("UPDATE trials SET owner_pid = ?, owner_start_ticks = ?, "
                            "owner_boot_id = ? WHERE trial_id = ?", (pid, ticks, boot, tid))
    finally:
        con.close()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_started_rows_are_recovered_by_process_start_time_not_pid_alone(
        tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    with TrialStore(db) as store:
        for tid in ("live", "reused", "zombie", "reboot"):
            _begin(store, tid)
    live = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                            stdin=subprocess.PIPE)
    dead = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"],
                            stdin=subprocess.PIPE)
    try:
        live_stat, dead_stat = _proc_stat(live.pid), _proc_stat(dead.pid)
        assert live_stat is not None
        assert dead_stat is not None
        _own(db, "live", live.pid, live_stat[1])
        _own(db, "reused", live.pid, live_stat[1] + 1)  # same pid, another process
        _own(db, "zombie", dead.pid, dead_stat[1])
        _own(db, "reboot", live.pid, live_stat[1], boot="another-boot")
        assert dead.stdin is not None
        dead.stdin.close()
        os.waitid(os.P_PID, dead.pid, os.WEXITED | os.WNOWAIT)  # exited, not reaped
        stat = _proc_stat(dead.pid)
        assert stat is not None
        assert stat[0] == "Z"
        with TrialStore(db) as store:
            assert sorted(store.recovered) == ["reboot", "reused", "zombie"]
            assert {r["trial_id"]: r["status"] for r in store.trials()}["live"] == "started"
    finally:
        for p in (live, dead):
            if p.stdin is not None and not p.stdin.closed:
                p.stdin.close()
            p.wait(timeout=60)


# -- 4. read-only commands, checks on open, one-line errors ---------------------------
def test_trials_list_opens_read_only_and_recovers_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "t.db"
    code = (
        "import os; from baxter_pour.store import TrialStore\n"
        f"s = TrialStore({str(db)!r}).open()\n"
        "s.begin(trial_id='c', params=(1,0.5,1,1,0.5), cell={'name':'sim'}, simulated=True,"
        " role='x')\n"
        "os._exit(0)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    locker = sqlite3.connect(db, isolation_level=None)
    try:
        locker.execute("BEGIN EXCLUSIVE")  # a campaign writing: listing needs no lock
        assert main(["trials", "list", "--store", str(db)]) == 0
        assert main(["trials", "export", "--store", str(db),
                     "--out", str(tmp_path / "t.json")]) == 0
    finally:
        locker.execute("ROLLBACK")
        locker.close()
    out = capsys.readouterr().out
    assert "started" in out
    assert json.loads((tmp_path / "t.json").read_text())["trials"][0]["status"] == "started"
    with TrialStore(db, read_only=True) as ro:
        assert ro.recovered == []
        with pytest.raises(StoreError, match="read-only"):
            _begin(ro, "d")
    with TrialStore(db) as store:  # a writable open recovers it, as before
        assert store.recovered == ["c"]


def test_an_empty_file_is_refused_not_made_a_store(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.db"
    empty.touch()
    with pytest.raises(StoreError, match=r"empty\.db is empty \(0 bytes\)"):
        TrialStore(empty).open()
    assert empty.stat().st_size == 0
    assert main(["trials", "list", "--store", str(empty)]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "empty.db is empty" in err
    with TrialStore(tmp_path / "new.db") as store:  # a store created now is fine
        assert store.trials() == []


def test_a_missing_or_damaged_store_is_one_line_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["trials", "list", "--store", str(tmp_path / "none.db")]) == ExitCode.USAGE
    assert not (tmp_path / "none.db").exists()  # a read-only command creates nothing
    db = tmp_path / "t.db"
    with TrialStore(db) as store:
        for i in range(200):
            _begin(store, f"r{i}", campaign="c" * 200)
        store.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(db.read_bytes())
    page = 4096
    for k in range(2 * page + 16, 6 * page, 7):  # garble index and table pages
        data[k] = 0x5A
    db.write_bytes(bytes(data))
    capsys.readouterr()
    with pytest.raises(StoreError, match=r"t\.db"):
        TrialStore(db).open()
    assert main(["trials", "list", "--store", str(db)]) == ExitCode.USAGE
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "t.db" in err[0]
    assert "Traceback" not in err[0]


# -- 5. statuses, migration, description per trial ------------------------------------
def test_an_expired_trial_is_recorded_as_expired(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        _begin(store, "x")
        store.complete("x", _outcome(None, cast(Any, SimpleNamespace(value="expired")),
                                     "deadline passed before it started"))
        row = store.trials()[0]
        assert (row["status"], row["failure_kind"]) == ("expired", None)
        _begin(store, "y")
        store.complete("y", _outcome(None, TrialStatus.ABORTED, "scale stale"))
        assert store.trials()[1]["failure_kind"] == "pour_failed"
        assert not store.trials()[1].lost
        _begin(store, "z")
        store.fail("z", "no reply", kind="cell_lost")
        assert store.trials()[2].lost
        with pytest.raises(StoreError, match="'gone'"):
            store.fail("z", "no reply", kind="gone")
    assert "expired" in STATUSES


@pytest.mark.slow
def test_each_row_records_the_cell_description_of_its_own_trial(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store, embedded_sim_cell("sim", seed=5) as runner:
        for _ in range(2):
            recorded_trial(store, runner, [1.2, 0.8, 0.4, 1.2, 0.8], role="teleop",
                           campaign="teleop", search=None, target_g=None, tol_g=None)
        seeds = [json.loads(r["cell_config"])["details"]["sim_seed"] for r in store.trials()]
    assert seeds == [5, 6]


# -- 2. a cell killed under `learn --cell` ---------------------------------------------
@pytest.mark.slow
def test_a_cell_killed_under_learn_is_redone_on_resume_every_draw_once(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "trials.db"

    def learn(endpoint: str) -> list[str]:
        return [*_CLI, "learn", "--cell", "c", "--connect", endpoint, "--target", "250",
                "--tol", "20", "--library-pours", "8", "--max-pours", "2",
                "--connect-timeout", "120", "--store", str(store)]

    def cell(endpoint: str, n: int) -> list[str]:
        return [*_CLI, "--log-level", "INFO", "cell", "--sim", "--cell", "c",  # "requested"
                "--listen", endpoint, "--store", str(tmp_path / f"cell{n}.db")]

    first_ep = f"tcp/127.0.0.1:{free_port()}"
    with running(cell(first_ep, 1)) as sim:
        sim.wait_for(r"serving pour/c/trial", timeout_s=120)
        with running(learn(first_ep)) as client:
            sim.wait_for(r"trial \w+ requested", timeout_s=180, count=3)  # mid-pour
            sim.p.send_signal(signal.SIGKILL)
            assert sim.finish() == -signal.SIGKILL
            rc = client.finish(timeout_s=120)
    assert rc in (ExitCode.UNREACHABLE, ExitCode.FAILED), client.output
    assert "recorded as lost" in client.output, client.output
    assert "Traceback" not in client.output
    con = sqlite3.connect(store)
    try:
        lost = con.execute("SELECT search FROM trials WHERE failure_kind = 'cell_lost'"
                           ).fetchall()
    finally:
        con.close()
    assert lost == [("draw-2",)]

    second_ep = f"tcp/127.0.0.1:{free_port()}"
    with running(cell(second_ep, 2)) as sim:
        sim.wait_for(r"serving pour/c/trial", timeout_s=120)
        with running(learn(second_ep)) as client:
            rc = client.finish(timeout_s=300)
        sim.p.send_signal(signal.SIGTERM)
        sim.finish()
    assert rc in (0, 1), client.output  # 1: the small library did not reach the target
    assert "pours kept of 8 drawn" in client.output
    con = sqlite3.connect(store)
    try:
        rows = con.execute("SELECT search, status, failure_kind FROM trials WHERE "
                           "role = 'library' ORDER BY id").fetchall()
    finally:
        con.close()
    done = [s for s, st, kind in rows
            if st == "measured" or (st == "failed" and kind == "pour_failed")]
    assert sorted(done) == sorted(f"draw-{i}" for i in range(8)), rows  # each once
    assert ("draw-2", "failed", "cell_lost") in rows
    assert main(["trials", "list", "--store", str(store)]) == 0
    assert "failed (cell_lost)" in capsys.readouterr().out
    assert not [r for r in rows if r[1] == "started"]


def test_a_trial_the_cell_never_started_is_recorded_expired_and_redone(tmp_path: Path) -> None:
    """A cell that let the request's deadline pass before starting it: the client's row is
    ``expired`` (not measured, not a failed pour), and the error exits 3."""
    from baxter_pour.cell import TrialExpired

    class _Expiring:
        cell = "sim"

        def describe(self) -> dict[str, Any]:
            return {"name": "sim", "simulated": True}

        def run(self, trial_id: str, params: Any, target_g: float,
                options: dict[str, Any]) -> TrialOutcome:
            raise TrialExpired(f"cell sim: trial {trial_id} expired before it started")

    with TrialStore(tmp_path / "t.db") as store:
        with pytest.raises(TrialExpired) as info:
            recorded_trial(store, cast(Any, _Expiring()), [1.0, 0.5, 0.5, 1.0, 0.5],
                           role="library", campaign="c", search=None, target_g=None,
                           tol_g=None)
        (row,) = store.trials()
    assert info.value.exit_code == ExitCode.UNREACHABLE
    assert row["status"] == "expired"
    assert row["measured_g"] is None
    assert not row.lost  # not a lost pour either: the cell never moved
