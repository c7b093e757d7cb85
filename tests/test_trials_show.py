"""``trials show`` and ``trials export --mcap``: a trial's recording as series and a PNG
(:mod:`baxter_pour.recording.plot`), the row printed, the recordings collected."""

from __future__ import annotations

import itertools
import json
import math
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from baxter_pour.cli import main
from baxter_pour.recording.plot import trial_series
from baxter_pour.store import TrialStore
from trajectories.cell import CellGeometry
from trajectories.plan import PourPlan, plan_pour
from trajectories.tilt import TiltParams

SHORT = (1.0, 0.5, 1.0, 1.0, 0.5)
T0_NS = 1_700_000_000_000_000_000


def _ts(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _joints(t_ns: int, names: tuple[str, ...], q: np.ndarray) -> dict[str, Any]:
    return {"timestamp": _ts(t_ns),
            "joints": [{"name": n, "position": float(v), "velocity": 0.0}
                       for n, v in zip(names, q, strict=True)]}


def _replayed(plan: PourPlan, cell: CellGeometry, offset_rad: np.ndarray
              ) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """A recording in the channels' layout of ``plan`` streamed exactly: commands are the
    plan's samples, the measured joints the plan's plus ``offset_rad``, the turntable at the
    plan's cup angle (wrapped, as the state is)."""
    t_ns = [T0_NS + round(float(t) * 1e9) for t in plan.t - plan.t[0]]
    ang = cell.cup_angle_rad(plan.t)
    return {
        "/plan": [(T0_NS, {
            "timestamp": _ts(T0_NS), "trial_id": "synthetic", "joint_names":
            list(plan.joint_names), "t_s": (plan.t - plan.t[0]).tolist(),
            "tilt_rad": plan.tilt.tolist(), "spout_in_world": plan.spout_in_world.tolist(),
            "cup_in_world": plan.cup_in_world.tolist(),
            "phases_s": {k: list(v) for k, v in plan.phases_s.items()}})],
        "/arm/left/command": [(t, _joints(t, plan.joint_names, q))
                              for t, q in zip(t_ns, plan.q, strict=True)],
        "/arm/left/joint_states": [(t, _joints(t, plan.joint_names, q + offset_rad))
                                   for t, q in zip(t_ns, plan.q, strict=True)],
        "/turntable/state": [(t, {"timestamp": _ts(t), "seq": i,
                                  "angle_rad": math.remainder(float(a), 2 * math.pi),
                                  "speed_rad_s": cell.turntable_speed_rad_s})
                             for i, (t, a) in enumerate(zip(t_ns, ang, strict=True))],
    }


@pytest.fixture(scope="module")
def planned() -> tuple[CellGeometry, PourPlan]:
    cell = CellGeometry(turntable_phase_rad=2.5)  # the cup crosses ±π during the pour
    return cell, plan_pour(TiltParams.from_array(SHORT), cell)


def test_the_measured_tilt_and_distance_are_the_plans_for_the_planned_joints(
        planned: tuple[CellGeometry, PourPlan]) -> None:
    """FK of the measured joints and the cup from the turntable's (wrapped) angle give back
    what the planner computed for the same joints: same frames, sign and geometry."""
    cell, plan = planned
    s = trial_series(_replayed(plan, cell, np.zeros(7)), cell)
    assert s.measured_t_s.shape == plan.t.shape
    np.testing.assert_allclose(s.measured_t_s, plan.t - plan.t[0], atol=1e-9)
    np.testing.assert_allclose(s.measured_tilt_rad, plan.tilt, atol=1e-9)
    planned_d = np.linalg.norm(plan.spout_in_world - plan.cup_in_world, axis=1)
    np.testing.assert_allclose(s.measured_spout_cup_m, planned_d, atol=1e-9)
    np.testing.assert_allclose(s.plan_spout_cup_m, planned_d)
    assert float(np.max(np.abs(s.tracking_error_rad))) < 1e-12
    assert s.phases_s == {k: tuple(v) for k, v in plan.phases_s.items()}
    # While tracking, the spout rides its fixed offset above the cup (a few cm).
    a, b = s.phases_s["steady"]
    steady = (s.measured_t_s >= a) & (s.measured_t_s <= b)
    offset = float(np.linalg.norm(cell.spout_offset_from_cup_in_world()))
    np.testing.assert_allclose(s.measured_spout_cup_m[steady], offset, atol=2e-3)


def test_the_tracking_error_is_measured_minus_commanded(
        planned: tuple[CellGeometry, PourPlan]) -> None:
    cell, plan = planned
    offset = np.array([0.0, 0.02, 0.0, -0.01, 0.0, 0.0, 0.003])
    s = trial_series(_replayed(plan, cell, offset), cell)
    assert s.joint_names == plan.joint_names
    np.testing.assert_allclose(s.tracking_error_rad, np.broadcast_to(
        offset, s.tracking_error_rad.shape), atol=1e-12)
    assert not np.allclose(s.measured_tilt_rad, plan.tilt, atol=1e-4)  # FK saw the offset


def _outcome(status: Any, grams: float | None, reason: str = "") -> Any:
    from baxter_pour.trial import TrialOutcome

    return TrialOutcome(status=status, reason=reason, params=SHORT, measured_g=grams,
                        scale_state="ok", tracking_error_rad=0.012, plan_digest="ab" * 32,
                        plan_duration_s=8.4, started_ns=T0_NS, finished_ns=T0_NS + 10**10,
                        timings_s={"plan": 0.3, "stream": 8.4}, simulated=True)


def _store(path: Path, ids: tuple[str, ...]) -> Path:
    from baxter_pour.trial import TrialStatus

    with TrialStore(path) as store:
        for i, tid in enumerate(ids):
            store.begin(trial_id=tid, params=SHORT, cell={"name": "sim", "simulated": True},
                        simulated=True, role="teleop", campaign="c1" if i % 2 else "c0")
            store.complete(tid, _outcome(TrialStatus.OK, 100.0 + i))
    return path


def test_an_unknown_or_ambiguous_trial_is_a_clear_usage_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _store(tmp_path / "t.db", ("abc-1", "abd-2"))
    assert main(["trials", "show", "7", "--store", str(db)]) == 2
    err = capsys.readouterr().err
    assert "no trial '7'" in err
    assert "row ids 1..2" in err
    assert main(["trials", "show", "ab", "--store", str(db)]) == 2
    assert "ambiguous" in capsys.readouterr().err
    assert main(["trials", "show", "--store", str(db)]) == 2
    assert "needs a trial" in capsys.readouterr().err


def test_a_row_without_a_recording_is_printed_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _store(tmp_path / "t.db", ("abc-1", "abd-2"))
    for ident in ("2", "abd-2", "abd"):  # row id, trial_id, unique prefix
        assert main(["trials", "show", ident, "--store", str(db)]) == 1
        out = capsys.readouterr().out
        for line in (r"trial_id +abd-2", r"measured +101\.0 g", r"param t_f_s +1\.0000",
                     r"tracking error +0\.01200 rad", r"campaign +c1 / teleop",
                     r"timings +plan 0\.300 s, stream 8\.400 s", r"recording +none"):
            assert re.search(f"^{line}", out, flags=re.M), (line, out)
        assert "abd-2 has no recording" in out
    assert not list(tmp_path.glob("*.png"))


# ----------------------------------------------------------- real recorded sim trials

ABORT_AT = re.compile(r"tracking error [\d.]+ rad at t = ([\d.]+) s")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with two trials of the embedded simulated cell (what ``learn`` runs), each
    recorded where it records (``<store>.recordings/<trial_id>.mcap``, the row's
    ``recording``): row 1 (campaign ``c-ok``) measured, row 2 (``c-aborted``) aborted
    mid-pour by a tracking-error limit the sim's arm cannot keep."""
    from baxter_pour.campaign.runner import embedded_sim_cell, recorded_trial
    from baxter_pour.cell.recordings import recordings_beside
    from baxter_pour.recording.writer import RecordingConfig
    from baxter_pour.trial import ExecutorConfig

    db = tmp_path_factory.mktemp("show") / "trials.db"
    recording = RecordingConfig(directory=recordings_beside(db))
    runs = (("c-ok", None), ("c-aborted", ExecutorConfig(tracking_error_max_rad=0.01)))
    with TrialStore(db) as store:
        for campaign, config in runs:
            with embedded_sim_cell("show", executor_config=config,
                                   recording=recording) as runner:
                recorded_trial(store, runner, SHORT, role="teleop", campaign=campaign,
                               search=None, target_g=None, tol_g=None)
    return db


def _row(db: Path, campaign: str) -> Any:
    with TrialStore(db, read_only=True) as store:
        (row,) = store.trials(campaign=campaign)
    return row


def _series(db: Path, campaign: str) -> tuple[Any, Any]:
    from baxter_pour.recording.reader import read_recording

    row = _row(db, campaign)
    return row, trial_series(read_recording(row["recording"]))


def test_show_prints_the_row_and_writes_a_png_beside_the_recording(
        recorded: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from PIL import Image

    row = _row(recorded, "c-ok")
    assert main(["trials", "show", "1", "--store", str(recorded)]) == 0
    out = capsys.readouterr().out
    png = recorded.with_name(recorded.name + ".recordings") / f"{row['trial_id']}.png"
    assert re.search(r"^status +measured$", out, flags=re.M), out
    assert re.search(f"^recording +{re.escape(row['recording'])}$", out, flags=re.M), out
    assert re.search(r"^plan digest +[0-9a-f]{64}$", out, flags=re.M), out
    assert f"wrote {png}" in out
    with Image.open(png) as im:
        assert im.format == "PNG"
        assert im.size[0] > 600
        assert im.size[1] > 600
    other = recorded.parent / "elsewhere" / "x.png"
    aborted = _row(recorded, "c-aborted")["trial_id"]
    assert main(["trials", "show", aborted[:12], "--store", str(recorded), "--out",
                 str(other)]) == 0
    assert other.is_file()
    assert "stopped at" in capsys.readouterr().out


def test_the_series_of_a_measured_pour_end_at_its_measurement(recorded: Path) -> None:
    row, s = _series(recorded, "c-ok")
    assert s.status == "ok"
    assert not s.stopped
    assert not s.truncated
    assert row["measured_g"] > 20  # it poured
    assert s.settle_g is not None
    assert abs(s.settle_g - row["measured_g"]) < 3.0
    assert abs(float(s.weight_g[-1]) - row["measured_g"]) < 3.0
    assert s.settle_t_s is not None
    assert s.settle_t_s > row["plan_duration_s"]  # settled after the motion
    # Phases come from the plan: they tile it from 0 to its duration.
    spans = sorted(s.phases_s.values())
    assert spans[0][0] == 0.0
    assert spans[-1][1] == pytest.approx(row["plan_duration_s"])
    assert all(a[1] == pytest.approx(b[0]) for a, b in itertools.pairwise(spans))
    assert set(s.phases_s) >= {"approach", "forward_tilt", "steady", "reverse_tilt", "return"}
    # The measured tilt follows the planned one; the error is small but not zero (a
    # servo lags its set points), and none of it is past the executor's limit.
    assert s.measured_t_s.size > 0.9 * s.plan_t_s.size
    planned = np.interp(s.measured_t_s, s.plan_t_s, s.plan_tilt_rad)
    assert float(np.max(np.abs(s.measured_tilt_rad - planned))) < 0.1
    err = np.abs(s.tracking_error_rad)
    assert 0.0 < float(err.max()) <= row["tracking_error_rad"] + 1e-6
    # While tracking the cup, the spout stays near its planned offset above the cup.
    a, b = s.phases_s["steady"]
    steady = (s.measured_t_s >= a) & (s.measured_t_s <= b)
    assert steady.any()
    assert float(np.nanmax(s.measured_spout_cup_m[steady])) < 0.06


def test_an_aborted_pour_says_where_and_why_it_stopped(recorded: Path) -> None:
    row, s = _series(recorded, "c-aborted")
    assert row["status"] == "failed"
    assert s.status == "aborted"
    assert s.stopped
    assert "tracking error" in s.stop_reason
    assert row["reason"].startswith(s.stop_reason.split(";")[0])
    m = ABORT_AT.search(row["reason"])
    assert m, row["reason"]
    assert s.stopped_t_s == pytest.approx(float(m.group(1)), abs=0.05)
    assert s.measured_g is None
    assert s.settle_t_s is None


def test_export_mcap_copies_the_listed_recordings_with_an_index(
        recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = recorded.read_bytes()
    with TrialStore(recorded, read_only=True) as store:
        rows = store.trials()
    out = tmp_path / "all"
    assert main(["trials", "export", "--mcap", str(out), "--store", str(recorded)]) == 0
    assert "copied 2 recording(s) of 2 trial(s)" in capsys.readouterr().out
    for r in rows:
        assert (out / f"{r['trial_id']}.mcap").read_bytes() == Path(
            r["recording"]).read_bytes()
    index = json.loads((out / "index.json").read_text())
    assert [(e["id"], e["trial_id"], e["status"], e["grams"], e["file"])
            for e in index["trials"]] == [
        (r["id"], r["trial_id"], r["status"], r["measured_g"], f"{r['trial_id']}.mcap")
        for r in rows]
    # Filters: only the failed row, only one campaign.
    failed = tmp_path / "failed"
    assert main(["trials", "export", "--mcap", str(failed), "--status", "failed",
                 "--store", str(recorded)]) == 0
    assert sorted(p.name for p in failed.iterdir()) == [
        f"{_row(recorded, 'c-aborted')['trial_id']}.mcap", "index.json"]
    one = tmp_path / "one"
    assert main(["trials", "export", "--mcap", str(one), "--campaign", "c-ok",
                 "--store", str(recorded)]) == 0
    assert sorted(p.name for p in one.iterdir()) == [
        f"{_row(recorded, 'c-ok')['trial_id']}.mcap", "index.json"]
    assert recorded.read_bytes() == before  # read-only on the store
    capsys.readouterr()
    # A row whose file is gone is reported and indexed as missing (a copy of the store
    # without its recordings directory).
    moved = tmp_path / "moved"
    moved.mkdir()
    for f in recorded.parent.glob(recorded.name + "*"):
        if f.is_file():
            shutil.copy2(f, moved / f.name)
    gone = Path(rows[0]["recording"])  # the copy's rows still point to the originals
    saved = gone.read_bytes()
    gone.unlink()
    try:
        assert main(["trials", "export", "--mcap", str(tmp_path / "m"), "--store",
                     str(moved / recorded.name)]) == 0
    finally:
        gone.write_bytes(saved)
    text = capsys.readouterr().out
    assert f"missing recording of trial 1 ({rows[0]['trial_id']}): {gone}" in text
    assert "copied 1 recording(s) of 2 trial(s)" in text
    assert "1 missing" in text
    entry = json.loads((tmp_path / "m" / "index.json").read_text())["trials"][0]
    assert entry["file"] is None
    assert entry["missing"] == f"{gone} not found"


def _rechunk(src: Path, dst: Path, *, chunk_bytes: int) -> list[int]:
    """Copy the MCAP file ``src`` to ``dst`` (same schemas, channels, messages) in chunks of
    about ``chunk_bytes``; the chunks' start offsets."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as fi, dst.open("wb") as fo:
        w = Writer(fo, chunk_size=chunk_bytes)
        w.start(profile="", library="test")
        ids: dict[int, int] = {}
        for schema, channel, m in make_reader(fi).iter_messages(log_time_order=False):
            if channel.id not in ids:
                assert schema is not None
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                     sid)
            w.add_message(ids[channel.id], m.log_time, m.data, m.publish_time)
        w.finish()
    with dst.open("rb") as fi:
        summary = make_reader(fi).get_summary()
    assert summary is not None
    return [c.chunk_start_offset for c in summary.chunk_indexes]


def test_a_file_cut_by_a_kill_is_plotted_up_to_the_cut(recorded: Path, tmp_path: Path) -> None:
    from baxter_pour.recording.plot import plot_series
    from baxter_pour.recording.reader import read_recording

    row, full = _series(recorded, "c-ok")
    # The recording rewritten in small chunks (by size: the recorder's are by wall time),
    # then cut in the middle of a chunk halfway through, as a SIGKILL mid-write leaves it.
    whole = tmp_path / "small-chunks.mcap"
    chunk_starts = _rechunk(Path(row["recording"]), whole, chunk_bytes=16_384)
    assert len(chunk_starts) > 4
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: chunk_starts[len(chunk_starts) // 2] + 100])
    rec = read_recording(cut)
    assert rec.truncated
    s = trial_series(rec)
    assert s.truncated
    assert s.status == ""  # no summary: it was never written
    assert s.stopped
    assert "killed" in s.stop_reason
    assert 0 < s.measured_t_s.size < full.measured_t_s.size
    assert s.stopped_t_s == pytest.approx(max(s.measured_t_s[-1], s.weight_t_s[-1]))
    assert plot_series(s, tmp_path / "cut.png").stat().st_size > 10_000


def test_a_rows_recording_is_found_where_the_cell_wrote_it_or_beside_the_store(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from baxter_pour.commands.trials import recording_path
    from baxter_pour.store import TrialRow

    store = tmp_path / "lab" / "trials.db"
    row = TrialRow({"trial_id": "t1", "recording": "out/trials.db.recordings/t1.mcap"})
    monkeypatch.chdir(tmp_path)
    # Nowhere yet: the column's path as it is (reported missing).
    assert recording_path(row, store) == Path("out/trials.db.recordings/t1.mcap")
    beside = tmp_path / "lab" / "trials.db.recordings" / "t1.mcap"
    beside.parent.mkdir(parents=True)
    beside.write_bytes(b"x")
    assert recording_path(row, store) == beside  # the store moved with its recordings
    relative = tmp_path / "lab" / "out" / "trials.db.recordings" / "t1.mcap"
    relative.parent.mkdir(parents=True)
    relative.write_bytes(b"x")
    assert recording_path(row, store) == relative  # relative to the store's directory
    cwd = tmp_path / "out" / "trials.db.recordings" / "t1.mcap"
    cwd.parent.mkdir(parents=True)
    cwd.write_bytes(b"x")
    assert recording_path(row, store) == Path("out/trials.db.recordings/t1.mcap")  # as written
    assert recording_path(TrialRow({"trial_id": "t1", "recording": None}), store) == beside
    assert recording_path(TrialRow({"trial_id": "t2", "recording": None}), store) is None


def test_a_capped_recording_is_plotted_up_to_its_cap(tmp_path: Path) -> None:
    from baxter_pour.cell import SimCell
    from baxter_pour.recording.plot import plot_series
    from baxter_pour.recording.reader import read_recording
    from baxter_pour.recording.writer import RecordingConfig, TrialRecorder

    path = tmp_path / "capped.mcap"
    with SimCell("capped") as cell, TrialRecorder(
            # Uncompressed: the cap then falls at the same bytes however the chunks were
            # flushed (a full one is ~2 MB, its plan ~0.4 MB).
            path, RecordingConfig(max_bytes=1_000_000, compression="none"),
            trial_id="capped") as rec:
        outcome = cell.run_trial(SHORT, observer=rec)
    assert outcome.ok, outcome.reason
    s = trial_series(read_recording(path))
    assert s.capped_t_s is not None
    assert 0 < s.capped_t_s < outcome.plan_duration_s  # the cap came mid-pour
    assert s.measured_t_s.size > 0
    assert float(s.measured_t_s[-1]) <= s.capped_t_s + 1e-9  # nothing after the cap
    assert not s.stopped  # the trial did not stop: its recording did
    assert plot_series(s, tmp_path / "capped.png").stat().st_size > 10_000


def test_show_draws_what_a_killed_trial_left(
        recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A row the killed trial left (``started`` in a read-only open; ``interrupted`` once
    the store is opened for writing) points to a cut file: shown, drawn up to the cut."""
    row = _row(recorded, "c-ok")
    whole = tmp_path / "small-chunks.mcap"
    starts = _rechunk(Path(row["recording"]), whole, chunk_bytes=16_384)
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(whole.read_bytes()[: starts[len(starts) // 2] + 100])
    db = tmp_path / "killed.db"
    with TrialStore(db) as store:
        store.begin(trial_id="killed", params=SHORT, cell={"name": "sim"}, simulated=True,
                    role="teleop", recording=cut)
    assert main(["trials", "show", "killed", "--store", str(db)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^status +started$", out, flags=re.M), out
    assert f"recording {cut} is cut" in out
    assert "stopped at" in out
    assert "the process was killed" in out
    assert cut.with_suffix(".png").is_file()


def test_a_refused_trial_says_why_nothing_moved(tmp_path: Path) -> None:
    from baxter_pour.cell import SimCell
    from baxter_pour.recording.plot import plot_series
    from baxter_pour.recording.reader import read_recording
    from baxter_pour.recording.writer import TrialRecorder

    path = tmp_path / "refused.mcap"
    with SimCell("refused") as cell, TrialRecorder(path, trial_id="refused") as rec:
        outcome = cell.run_trial((-1.0, 0.5, 1.0, 1.0, 0.5), observer=rec)
    assert outcome.status.value == "failed"
    s = trial_series(read_recording(path))
    assert s.status == "failed"
    assert s.stopped
    assert s.stop_reason == outcome.reason
    assert "invalid tilt parameters" in s.stop_reason
    assert s.phases_s == {}  # never planned
    assert s.measured_t_s.size == 0  # never streamed
    assert plot_series(s, tmp_path / "refused.png").stat().st_size > 10_000
