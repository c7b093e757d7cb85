"""One TrialStore shared by several threads (a campaign pouring on several cells at once):
every row written once, reads never collide with a write's transaction; and
``interrupt``: a started row whose cell is gone, never a measurement."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from baxter_pour.store import StoreError, TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus

P = (1.0, 0.5, 1.0, 1.0, 0.5)
THREADS = 8
TRIALS_PER_THREAD = 25


def _outcome(grams: float) -> TrialOutcome:
    return TrialOutcome(status=TrialStatus.OK, reason="", params=P, measured_g=grams,
                        scale_state="ok", tracking_error_rad=0.01, plan_digest="ab" * 32,
                        plan_duration_s=6.0, started_ns=1, finished_ns=2,
                        timings_s={"total": 0.5}, simulated=True)


def test_many_threads_begin_complete_and_read_one_store(tmp_path: Path) -> None:
    errors: list[BaseException] = []
    start = threading.Barrier(THREADS)

    def worker(k: int) -> None:
        try:
            start.wait(timeout=10.0)
            for i in range(TRIALS_PER_THREAD):
                tid = f"t{k}-{i}"
                store.begin(trial_id=tid, params=P, cell={"name": f"sim{k}"},
                            simulated=True, role="library", campaign="c")
                store.count(campaign="c", status="measured")  # a read between writes
                if i % 5 == 4:
                    store.interrupt(tid, f"interrupted: cell sim{k} left mid-trial")
                else:
                    store.complete(tid, _outcome(100.0 * k + i))
                store.trials(campaign="c", role="library")
        except BaseException as exc:  # re-raised by the test below
            errors.append(exc)

    with TrialStore(tmp_path / "t.db") as store:
        threads = [threading.Thread(target=worker, args=(k,), name=f"store-{k}")
                   for k in range(THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60.0)
        assert not any(t.is_alive() for t in threads)
        assert errors == []
        rows = store.trials(campaign="c")
    ids = [r["trial_id"] for r in rows]
    assert len(ids) == THREADS * TRIALS_PER_THREAD
    assert len(set(ids)) == len(ids)
    by_id = {r["trial_id"]: r for r in rows}
    for k in range(THREADS):
        for i in range(TRIALS_PER_THREAD):
            row = by_id[f"t{k}-{i}"]
            assert row["cell"] == f"sim{k}"
            if i % 5 == 4:
                assert row["status"] == "interrupted"
                assert row["measured_g"] is None
            else:
                assert row["status"] == "measured"
                assert row["measured_g"] == 100.0 * k + i


def test_interrupt_marks_a_started_row_never_a_measurement(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        store.begin(trial_id="a", params=P, cell={"name": "sim2"}, simulated=True,
                    role="library", campaign="c")
        store.interrupt("a", "interrupted: cell sim2 left mid-trial: no reply")
        row = store.trials()[0]
        assert row["status"] == "interrupted"
        assert row["reason"] == "interrupted: cell sim2 left mid-trial: no reply"
        assert row["completed_ns"] is not None
        assert not row.lost  # not a failure a resume has to redo: it was poured again
        assert store.count(status="measured") == 0
        assert store.library_digests() == {}
        with pytest.raises(StoreError, match="status is 'interrupted'"):
            store.complete("a", _outcome(1.0))
        with pytest.raises(StoreError, match="not in the store"):
            store.interrupt("nope", "interrupted")
