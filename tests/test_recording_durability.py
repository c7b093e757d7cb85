"""Issue 17, durability: ``baxter-pour learn`` killed with SIGKILL in the middle of a pour
leaves a readable MCAP file up to the kill, and the store's row of that pour says
``interrupted`` and points to it.

The kill is placed without timing: the test polls (with a deadline) until the store has a
``started`` row whose recording already holds measured joint states, freezes the process
(SIGSTOP), checks that this is still so (the pour did not finish between the look and the
freeze), and only then kills it (SIGKILL); otherwise it lets the process go on (SIGCONT)
and looks again."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.stream_reader import StreamReader

from baxter_pour.errors import RecordingError
from baxter_pour.recording.reader import read_recording
from baxter_pour.store import TrialStore

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: The whole wait: the CLI's start (imports, the MuJoCo cell) and its first pours.
DEADLINE_S = 180.0
JOINT_STATES = "/arm/left/joint_states"


def _started_row(db: Path) -> tuple[str, str | None] | None:
    """(trial_id, recording) of the store's ``started`` row, if any (read without a
    lock: the writer may hold one)."""
    if not db.exists():
        return None
    try:
        con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True, timeout=1.0)
        try:
            row = con.execute("SELECT trial_id, recording FROM trials WHERE status = "
                              "'started' ORDER BY id DESC LIMIT 1").fetchone()
        finally:
            con.close()
    except sqlite3.Error:  # not created yet, or mid-migration
        return None
    return None if row is None else (str(row[0]), row[1])


def _has_joint_states(path: Path) -> bool:
    """The recording at ``path`` already holds measured joint states (what is flushed)."""
    try:
        rec = read_recording(path)
    except (OSError, RecordingError):
        return False
    return rec.count(JOINT_STATES) > 0


def test_a_trial_killed_mid_pour_leaves_a_readable_recording(tmp_path: Path) -> None:
    db = tmp_path / "trials.db"
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    log_path = tmp_path / "learn.log"  # a file, not a pipe: a full pipe would block it
    with log_path.open("wb") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "baxter_pour", "learn", "--store", str(db), "--target",
             "200", "--library-pours", "50", "--max-pours", "1"],
            cwd=tmp_path, env=env, stdout=log_file, stderr=subprocess.STDOUT)
    killed: tuple[str, str] | None = None
    try:
        deadline = time.monotonic() + DEADLINE_S
        while killed is None:
            assert proc.poll() is None, (
                f"learn ended (exit {proc.returncode}) before a pour was caught mid-way")
            assert time.monotonic() < deadline, "no pour caught mid-way within the deadline"
            row = _started_row(db)
            if row is None or row[1] is None or not _has_joint_states(Path(row[1])):
                time.sleep(0.005)  # polling the condition, not timing the kill
                continue
            proc.send_signal(signal.SIGSTOP)
            if _started_row(db) == row:  # frozen mid-pour: the row is still started
                proc.kill()
                killed = (row[0], str(row[1]))
            else:
                proc.send_signal(signal.SIGCONT)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, log_path.read_text(errors="replace")[-2000:]
    trial_id, path_text = killed
    path = Path(path_text)
    assert path == db.with_name(db.name + ".recordings") / f"{trial_id}.mcap"

    with TrialStore(db) as store:  # the next open recovers the row
        assert trial_id in store.recovered
        (row,) = [r for r in store.trials() if r["trial_id"] == trial_id]
    assert row["status"] == "interrupted"
    assert row["recording"] == str(path)
    assert path.is_file()

    # The mcap library's own stream reader reads every record up to the cut.
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    with path.open("rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if type(record).__name__ == "Channel":
                    topics[record.id] = record.topic  # type: ignore[attr-defined]
                elif type(record).__name__ == "Message":
                    topic = topics[record.channel_id]  # type: ignore[attr-defined]
                    counts[topic] = counts.get(topic, 0) + 1
        except McapError:  # the cut: no footer
            pass
    assert counts.get(JOINT_STATES, 0) > 0
    assert counts.get("/plan", 0) == 1
    assert counts.get("/trial", 0) == 0

    rec = read_recording(path)
    assert rec.truncated  # no footer: cut by the kill
    assert rec.count(JOINT_STATES) == counts[JOINT_STATES]
    assert rec.count("/plan") == 1
    assert rec.count("/trial") == 0  # the pour never finished: no summary
