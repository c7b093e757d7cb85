"""Issue 17, the wiring of the recordings: the cell service records each trial into
``<directory>/<trial_id>.mcap`` and says so in its result, its info and its store; a
recorder that cannot open never stops a pour; the store's ``recording`` column (set at
``begin``, kept by an ``interrupted`` row, replaced by the result's); the cell configs'
``[recording]`` section; the client's expected path."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Self, cast

import pytest
from mcap.reader import make_reader

from baxter_pour.bench.trial import DEFAULT_TILT
from baxter_pour.campaign.runner import (
    LinkRunner,
    expected_recording,
    recorded_trial,
    wait_for_cell,
)
from baxter_pour.cell import CellController
from baxter_pour.cell.client import outcome_from_result
from baxter_pour.cell.interface import Cell, Tilt
from baxter_pour.cell.recordings import (
    RecordingSection,
    parse_recording_section,
    recording_config,
    recording_path,
    recordings_beside,
)
from baxter_pour.cell.robot import RobotCellConfig
from baxter_pour.cell.service import RECORDINGS_DETAIL, cell_info
from baxter_pour.cell.simulated import load_sim_config, load_sim_recording
from baxter_pour.errors import CellError
from baxter_pour.recording.observer import TrialObserver
from baxter_pour.recording.reader import read_recording
from baxter_pour.recording.writer import RecordingConfig
from baxter_pour.store import RECORDING_EXTRA, TRIAL_COLUMNS, TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link.messages import JointState, TrialRequest, TrialResult, decode_json, encode_json
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

ROOT = Path(__file__).resolve().parents[1]
_TILT = list(DEFAULT_TILT)
_NAMES = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


class ObservedCell(Cell):
    """A cell whose pours take no time and feed their observer a few joint states and an
    event (what the executor does, in miniature); ``observers``: what each pour got."""

    simulated = True

    def __init__(self, name: str = "fake", *, finishes: bool = False) -> None:
        self.name = name
        self.finishes = finishes  # closes the trial itself, as the executor does
        self.geometry = CellGeometry()
        self.observers: list[TrialObserver | None] = []

    def start(self) -> Self:
        return self

    def close(self) -> None:
        return None

    def run_trial(self, tilt: Tilt, *, seed: int | None = None,
                  observer: TrialObserver | None = None) -> TrialOutcome:
        self.observers.append(observer)
        now = time.time_ns()
        if observer is not None:
            observer.event(now, "start", "trial started")
            for k in range(5):
                observer.joint_state(JointState(seq=k, stamp_ns=now + k * 10_000_000,
                                                names=_NAMES, positions_rad=[0.1 * k] * 7,
                                                velocities_rad_s=[0.0] * 7))
        out = TrialOutcome(status=TrialStatus.OK, reason="", params=tuple(tilt),
                           measured_g=123.0, scale_state="ok", tracking_error_rad=0.0,
                           plan_digest="", plan_duration_s=1.0, started_ns=now,
                           finished_ns=now + 50_000_000, timings_s={}, simulated=True)
        if observer is not None and self.finishes:
            observer.finish(out)
        return out


def _controller(cell: Cell, store: TrialStore | None,
                recording: RecordingConfig | None) -> CellController:
    # execute() runs a trial without serving it: no session is used.
    return CellController(cell, cast(Any, None), store, recording=recording)


def _topics(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with path.open("rb") as fh:
        for _, channel, _ in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.mark.parametrize("finishes", [False, True], ids=["cell-closes-not", "cell-closes"])
def test_the_service_records_each_trial_and_says_where(tmp_path: Path, finishes: bool) -> None:
    cell = ObservedCell(finishes=finishes)
    rec_dir = tmp_path / "recs"
    with TrialStore(tmp_path / "t.db") as store:
        ctl = _controller(cell, store, RecordingConfig(directory=rec_dir))
        result = ctl.execute(TrialRequest(trial_id="trial-1", tilt=_TILT, target_g=200.0))
        (row,) = store.trials()
    path = rec_dir / "trial-1.mcap"
    assert result.recording == str(path)
    assert row["recording"] == str(path)
    assert cell.observers[0] is not None
    topics = _topics(path)  # a finished file: the indexed reader opens it
    assert topics.get("/arm/left/joint_states") == 5
    assert topics.get("/trial") == 1  # one summary, whoever closed the trial
    # the result survives the link (1.6's field) and reaches a client's outcome
    back = decode_json(encode_json(result), TrialResult)
    assert outcome_from_result(back, _TILT).extras[RECORDING_EXTRA] == str(path)
    # the cell's info advertises the directory
    assert cell_info(cell, ctl.recordings_dir).details[RECORDINGS_DETAIL] == str(rec_dir)
    assert RECORDINGS_DETAIL not in cell_info(cell).details


def test_a_served_trial_is_recorded_and_its_file_finished_after_the_reply(
        tmp_path: Path) -> None:
    cell = ObservedCell("served")
    rec_dir = tmp_path / "recs"
    port = free_port()
    server = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell.name,
                         node="controller")
    client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(port),)),
                         cell=cell.name, node="test")
    with server, cell, CellController(cell, server,
                                      recording=RecordingConfig(directory=rec_dir)), client:
        runner = LinkRunner(client, cell.name)
        info = wait_for_cell(runner)
        assert info.details[RECORDINGS_DETAIL] == str(rec_dir)
        with TrialStore(tmp_path / "t.db") as store:
            recorded_trial(store, runner, _TILT, role="x", campaign="c", search=None,
                           target_g=None, tol_g=None)
            (row,) = store.trials()
    path = rec_dir / f"{row['trial_id']}.mcap"
    assert row["recording"] == str(path)
    # closed with the controller at the latest: a finished file
    rec = read_recording(path)
    assert not rec.truncated
    assert rec.count("/arm/left/joint_states") == 5
    assert rec.count("/trial") == 1


def test_a_recording_without_a_directory_goes_beside_the_store(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        ctl = _controller(ObservedCell(), store, RecordingConfig())
        assert ctl.recordings_dir == tmp_path / "t.db.recordings"
    assert _controller(ObservedCell(), None, RecordingConfig()).recordings_dir == Path(
        "recordings").absolute()


def test_recording_off_records_nothing(tmp_path: Path) -> None:
    cell = ObservedCell()
    with TrialStore(tmp_path / "t.db") as store:
        for recording in (None, RecordingConfig(enabled=False, directory=tmp_path / "r")):
            ctl = _controller(cell, store, recording)
            tid = f"off-{len(cell.observers)}"
            result = ctl.execute(TrialRequest(trial_id=tid, tilt=_TILT, target_g=200.0))
            assert result.recording is None
            assert store.trials()[-1]["recording"] is None
            assert ctl.recordings_dir is None
    assert cell.observers == [None, None]
    assert not (tmp_path / "r").exists()


def test_a_recorder_that_cannot_open_never_stops_the_pour(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the directory should be")
    cell = ObservedCell()
    with TrialStore(tmp_path / "t.db") as store:
        ctl = _controller(cell, store, RecordingConfig(directory=blocker / "recs"))
        result = ctl.execute(TrialRequest(trial_id="unrec", tilt=_TILT, target_g=200.0))
        (row,) = store.trials()
    assert result.status == "ok"
    assert result.measured_g == 123.0
    assert result.recording is None
    assert row["status"] == "measured"
    assert row["recording"] is None  # begin's expected path, replaced by the result's None
    assert cell.observers == [None]
    assert any("not recorded" in r.getMessage() and "unrec" in r.getMessage()
               for r in caplog.records)
    assert ctl.errors[-1].kind  # kept as a short record for the operator


def test_a_recording_path_never_leaves_its_directory(tmp_path: Path) -> None:
    assert recording_path(tmp_path, "a-B_9") == tmp_path / "a-B_9.mcap"
    for bad in ("../x", "a/b", "..", ".", "", "x" * 65, "a.b"):
        with pytest.raises(CellError, match="not 1-64 characters"):
            recording_path(tmp_path, bad)
    assert recordings_beside(tmp_path / "out" / "trials.db") == (
        tmp_path / "out" / "trials.db.recordings")


def test_the_expected_recording_comes_from_the_cells_advertised_directory() -> None:
    assert expected_recording({"details": {RECORDINGS_DETAIL: "/r"}}, "t1") == "/r/t1.mcap"
    assert expected_recording({"details": {}}, "t1") is None
    assert expected_recording({}, "t1") is None
    assert expected_recording({"details": {RECORDINGS_DETAIL: "/r"}}, "../t1") is None


# -- the store ---------------------------------------------------------------------------

def _outcome(extras: dict[str, Any]) -> TrialOutcome:
    return TrialOutcome(status=TrialStatus.OK, reason="", params=(1, 0.5, 1, 1, 0.5),
                        measured_g=100.0, scale_state="ok", tracking_error_rad=0.0,
                        plan_digest="", plan_duration_s=1.0, started_ns=1, finished_ns=2,
                        timings_s={}, simulated=True, extras=extras)


def test_the_store_keeps_or_replaces_the_expected_recording(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        for tid in ("keep", "replace", "none"):
            store.begin(trial_id=tid, params=(1, 0.5, 1, 1, 0.5), cell={"name": "sim"},
                        simulated=True, role="x", recording=f"/cell/{tid}.mcap")
        assert [r["recording"] for r in store.trials()] == [
            "/cell/keep.mcap", "/cell/replace.mcap", "/cell/none.mcap"]
        store.complete("keep", _outcome({}))
        store.complete("replace", _outcome({RECORDING_EXTRA: "/elsewhere/replace.mcap"}))
        store.complete("none", _outcome({RECORDING_EXTRA: None}))
        got = {r["trial_id"]: r["recording"] for r in store.trials()}
        assert got == {"keep": "/cell/keep.mcap", "replace": "/elsewhere/replace.mcap",
                       "none": None}
        store.export_json(tmp_path / "t.json")
        store.export_csv(tmp_path / "t.csv")
    assert "recording" in TRIAL_COLUMNS
    assert "/elsewhere/replace.mcap" in (tmp_path / "t.json").read_text()
    assert "recording" in (tmp_path / "t.csv").read_text().splitlines()[0].split(",")


def test_an_interrupted_row_points_to_its_recording(tmp_path: Path) -> None:
    db = tmp_path / "t.db"
    code = (
        "import os; from baxter_pour.store import TrialStore\n"
        f"s = TrialStore({str(db)!r}).open()\n"
        "s.begin(trial_id='k', params=(1,0.5,1,1,0.5), cell={'name':'sim'}, simulated=True,"
        " role='x', recording='/cell/k.mcap')\n"
        "os._exit(0)\n"  # dies without completing
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, cwd=ROOT)
    with TrialStore(db) as store:
        assert store.recovered == ["k"]
        (row,) = store.trials()
    assert row["status"] == "interrupted"
    assert row["recording"] == "/cell/k.mcap"


def test_a_store_from_before_recordings_is_migrated(tmp_path: Path) -> None:
    import sqlite3

    db = tmp_path / "old.db"
    with TrialStore(db) as store:
        store.begin(trial_id="old", params=(1, 0.5, 1, 1, 0.5), cell={"name": "sim"},
                    simulated=True, role="x")
        store.complete("old", _outcome({}))
    con = sqlite3.connect(db)
    con.execute("ALTER TABLE trials DROP COLUMN recording")
    con.commit()
    con.close()
    with TrialStore(db) as store:
        (row,) = store.trials()
        assert row["recording"] is None
        assert store.get_meta("schema_version") == 5
        store.begin(trial_id="new", params=(1, 0.5, 1, 1, 0.5), cell={"name": "sim"},
                    simulated=True, role="x", recording="/r/new.mcap")
        assert store.trials()[-1]["recording"] == "/r/new.mcap"


# -- the cell configs --------------------------------------------------------------------

def test_the_recording_section_and_its_errors(tmp_path: Path) -> None:
    f = tmp_path / "cell.toml"
    assert parse_recording_section(f, {}) == RecordingSection()
    s = parse_recording_section(f, {"enabled": False, "max_mb": 2, "directory": "recs"})
    assert s == RecordingSection(enabled=False, max_mb=2.0, directory=tmp_path / "recs")
    assert recording_config(s, default_directory=tmp_path) is None
    on = recording_config(RecordingSection(max_mb=2.0), default_directory=tmp_path / "d")
    assert on is not None
    assert on.max_bytes == 2_000_000
    assert Path(on.directory or "") == tmp_path / "d"
    for table, key, value in (({"enabled": "yes"}, "enabled", "'yes'"),
                              ({"max_mb": -1}, "max_mb", "-1"),
                              ({"max_mb": True}, "max_mb", "True"),
                              ({"max_mb": 0.000001}, "max_mb", "1e-06"),
                              ({"directory": ""}, "directory", "''"),
                              ({"colour": 1}, "colour", "colour")):
        with pytest.raises(CellError) as err:
            parse_recording_section(f, table)
        text = str(err.value)
        assert str(f) in text
        assert key in text
        assert value in text
    with pytest.raises(CellError, match=r"recording = 3 must be a \[recording\] table"):
        parse_recording_section(f, 3)


def test_the_sim_and_robot_cell_configs_take_a_recording_section(tmp_path: Path) -> None:
    sim = tmp_path / "sim.toml"
    sim.write_text("[noise]\nenabled = false\n[recording]\nmax_mb = 5\ndirectory = 'r'\n")
    load_sim_config(sim)  # the noise part still reads
    assert load_sim_recording(sim) == RecordingSection(max_mb=5.0, directory=tmp_path / "r")
    sim.write_text("[recording]\nmax_mb = 'big'\n")
    with pytest.raises(CellError, match=r"sim.toml: \[recording\] max_mb = 'big'"):
        load_sim_config(sim)  # a bad section is refused by either reader
    # the examples read, with recording on
    assert load_sim_recording(ROOT / "baxter_pour/examples/sim-cell.toml").enabled
    robot = RobotCellConfig.from_toml(ROOT / "baxter_pour/examples/robot-cell.toml")
    assert robot.recording.enabled
    assert robot.recording.max_mb == 500.0
    bad = tmp_path / "robot.toml"
    bad.write_text((ROOT / "baxter_pour/examples/robot-cell.toml").read_text()
                   .replace("max_mb = 500", "max_mb = -5"))
    with pytest.raises(CellError, match=r"robot.toml: \[recording\] max_mb = -5"):
        RobotCellConfig.from_toml(bad)


def test_learn_and_campaign_record_beside_their_store_unless_told(tmp_path: Path) -> None:
    import argparse

    from baxter_pour.commands.common import embedded_recording

    store = str(tmp_path / "out" / "trials.db")
    on = embedded_recording(argparse.Namespace(store=store, no_record=False, sim_config=None))
    assert on is not None
    assert Path(on.directory or "") == Path(store + ".recordings")
    assert embedded_recording(argparse.Namespace(store=store, no_record=True,
                                                 sim_config=None)) is None
    off = tmp_path / "sim.toml"
    off.write_text("[recording]\nenabled = false\n")
    assert embedded_recording(argparse.Namespace(store=store, no_record=False,
                                                 sim_config=off)) is None
    capped = tmp_path / "capped.toml"
    capped.write_text("[recording]\nmax_mb = 1\n")
    got = embedded_recording(argparse.Namespace(store=store, no_record=False,
                                                sim_config=capped))
    assert got is not None
    assert got.max_bytes == 1_000_000
