"""Independent work runs concurrently on a runner that pours several at once
(:mod:`baxter_pour.campaign.dispatch`): results in the tasks' order, the first error
raised after the running tasks finish, no thread left; the library's waves pour no draw
the sequential run would not; Fig. 2 and Fig. 3 report the same as the sequential run
(but trial ids) while pours overlap; ``campaign --sweep`` adds variants of the local
methods, checked before anything pours."""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from campaign_cell import FakeCell

from baxter_pour.campaign import LibraryConfig, ensure_library, make_learner, run_fig2, run_fig3
from baxter_pour.campaign.dispatch import run_tasks, runs_concurrently, task_threads
from baxter_pour.campaign.library import _next_wave
from baxter_pour.campaign.pool import CellPool
from baxter_pour.campaign.runner import LinkRunner, wait_for_cell
from baxter_pour.campaign.search import split_variant, sweep_methods
from baxter_pour.cell import CellController, SimCell
from baxter_pour.cli import main
from baxter_pour.errors import CampaignError
from baxter_pour.store import TrialRow, TrialStore
from baxter_pour.trial import TrialOutcome
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from learner import LocalModelLearner

#: Waits in these tests are bounded: a broken dispatcher fails them, never hangs them.
WAIT_S = 10.0


class FakePool(FakeCell):
    """:class:`FakeCell` (grams a function of the parameters and the noise seed) as a pool
    of ``cells``: up to that many pours at once, counted. A pour waits (briefly, on a
    condition) for another to be in flight, so that pours that can overlap do."""

    def __init__(self, cells: int = 3, overlap_s: float = 0.05) -> None:
        super().__init__()
        self.concurrency = cells
        self.overlap_s = overlap_s
        self._slots = threading.BoundedSemaphore(cells)
        self._changed = threading.Condition()
        self.in_flight = 0
        self.max_in_flight = 0

    @contextlib.contextmanager
    def lease(self) -> Iterator[FakePool]:
        yield self

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: dict[str, str | float | int | bool]) -> TrialOutcome:
        with self._slots:
            with self._changed:
                self.in_flight += 1
                self.max_in_flight = max(self.max_in_flight, self.in_flight)
                self._changed.notify_all()
                self._changed.wait_for(lambda: self.in_flight >= 2, timeout=self.overlap_s)
            try:
                return super().run(trial_id, params, target_g, options)
            finally:
                with self._changed:
                    self.in_flight -= 1


def _without_ids(report: dict[str, Any]) -> dict[str, Any]:
    """A report without what differs between runs of the same seeds: trial ids."""
    out = json.loads(json.dumps(report))
    for s in out["searches"]:
        s.pop("best_trial_id", None)
    return out


class _Runner:
    def __init__(self, concurrency: int = 1) -> None:
        self.cell = "r"
        self.concurrency = concurrency


# -- run_tasks ---------------------------------------------------------------------------

def test_run_tasks_returns_results_in_task_order_when_they_finish_in_reverse() -> None:
    n = 4
    finished = [threading.Event() for _ in range(n)]
    names: list[str] = []

    def task(k: int) -> int:
        names.append(threading.current_thread().name)
        if k + 1 < n:  # each waits for the next one: the last finishes first
            assert finished[k + 1].wait(WAIT_S), f"task {k + 1} never finished"
        finished[k].set()
        return k * 10

    done: list[int] = []
    tasks: list[Callable[[], int]] = [lambda k=k: task(k) for k in range(n)]  # type: ignore[misc]
    out = run_tasks(_Runner(concurrency=n), tasks, on_done=lambda i, r: done.append(i),
                    what="probe")
    assert out == [0, 10, 20, 30]
    assert done == [3, 2, 1, 0]  # on_done as they finish, in the calling thread
    assert all(name.startswith("probe-") for name in names)
    assert not [t for t in threading.enumerate() if t.name.startswith("probe-")]


def test_run_tasks_stops_on_an_error_lets_the_running_finish_and_raises_the_first(
        caplog: pytest.LogCaptureFixture) -> None:
    ran: list[int] = []
    second_started = threading.Event()
    first_failed = threading.Event()
    finished_second: list[bool] = []

    def task(k: int) -> int:
        ran.append(k)
        if k == 0:
            assert second_started.wait(WAIT_S)
            first_failed.set()
            raise ValueError("pour 0 broke")
        if k == 1:
            second_started.set()
            assert first_failed.wait(WAIT_S)
            finished_second.append(True)
            raise RuntimeError("pour 1 broke too")
        return k

    tasks: list[Callable[[], int]] = [lambda k=k: task(k) for k in range(10)]  # type: ignore[misc]
    with caplog.at_level(logging.ERROR), pytest.raises((ValueError, RuntimeError)) as err:
        run_tasks(_Runner(concurrency=2), tasks, what="probe")
    assert finished_second == [True]  # the running task finished before the raise
    assert set(ran) <= {0, 1, 2}  # no new task after the errors (one may have slipped in)
    other = "pour 1 broke too" if isinstance(err.value, ValueError) else "pour 0 broke"
    assert other in caplog.text
    assert "also failed" in caplog.text
    assert not [t for t in threading.enumerate() if t.name.startswith("probe-")]


def test_run_tasks_on_a_single_cell_runs_in_the_calling_thread_and_stops_at_once() -> None:
    ran: list[tuple[int, str]] = []

    def task(k: int) -> int:
        ran.append((k, threading.current_thread().name))
        if k == 1:
            raise ValueError("stop here")
        return k

    tasks: list[Callable[[], int]] = [lambda k=k: task(k) for k in range(4)]  # type: ignore[misc]
    with pytest.raises(ValueError, match="stop here"):
        run_tasks(FakeCell(), tasks)
    assert ran == [(0, threading.current_thread().name), (1, threading.current_thread().name)]
    assert not runs_concurrently(FakeCell())
    assert not runs_concurrently(_Runner(concurrency=1))
    assert runs_concurrently(FakePool(cells=1))  # a pool: cells may join later
    assert task_threads(_Runner(concurrency=3), 10) == 3
    assert task_threads(FakePool(cells=2), 100) == 64  # a pool's tasks wait in its lease
    assert task_threads(FakePool(cells=2), 1) == 1


# -- the library's waves -------------------------------------------------------------------

def _row(grams: float) -> TrialRow:
    return TrialRow({"status": "measured", "measured_g": grams, "trial_id": "t"})


def test_a_wave_takes_no_draw_the_sequential_run_might_not_pour() -> None:
    config = LibraryConfig(pours=10, keep=7, nothing_g=5.0)
    draws = config.draws()
    done: dict[int, TrialRow | None] = {i: _row(100.0) for i in range(5)}
    # 5 kept; draw 6 is stored and kept: draws 5 and 6 may complete the library, 7 not.
    wave, nxt = _next_wave(config, draws, {6: _row(100.0)}, done, 0, 5, 4)
    assert (wave, nxt) == ([5, 6], 7)
    # A stored draw that was dropped does not count: draw 7 may still be needed.
    wave, _ = _next_wave(config, draws, {6: _row(1.0)}, done, 0, 5, 4)
    assert wave == [5, 6, 7]
    # At most `concurrency` pours; without keep, every remaining draw.
    wave, _ = _next_wave(LibraryConfig(pours=40, keep=30), LibraryConfig(pours=40, keep=30)
                         .draws(), {}, {}, 0, 0, 3)
    assert wave == [0, 1, 2]
    free = LibraryConfig(pours=12)
    assert _next_wave(free, free.draws(), {}, {}, 0, 0, 3)[0] == list(range(12))


def test_the_library_in_waves_pours_the_sequential_draws_and_no_more(tmp_path: Path) -> None:
    # nothing_g drops the fake cell's light pours: keep needs more draws than it keeps.
    small = LibraryConfig(pours=10, keep=8, nothing_g=150.0)
    big = LibraryConfig(pours=10, keep=12, nothing_g=150.0)
    seq, pool = FakeCell(), FakePool(cells=4)
    libs: dict[str, list[Any]] = {}
    for name, runner in (("seq", seq), ("pool", pool)):
        with TrialStore(tmp_path / f"{name}.db") as store:
            first = ensure_library(store, runner, small, campaign="c", say=lambda _: None)
            second = ensure_library(store, runner, big, campaign="c", say=lambda _: None)
            libs[name] = [first, second]
    assert len(pool.calls) == len(seq.calls)  # not one draw more than sequentially
    assert sorted(pool.calls, key=repr) == sorted(seq.calls, key=repr)
    for a, b in zip(libs["seq"], libs["pool"], strict=True):
        assert (a.X == b.X).all()
        assert (a.y == b.y).all()
        assert (a.drawn, a.dropped, a.failed, a.poured) == (b.drawn, b.dropped, b.failed,
                                                             b.poured)
    assert libs["seq"][0].dropped > 0  # the waves had drops to get right
    assert pool.max_in_flight >= 2


# -- the protocols ---------------------------------------------------------------------------

LIB = LibraryConfig(pours=10, keep=8, nothing_g=80.0)
FIG2: dict[str, Any] = {"methods": ["local", "local-noise"], "tols_g": [10.0],
                        "targets_g": [150.0, 300.0], "max_pours": 4, "seeds": [0, 1],
                        "rule": "new-pour"}


def test_fig2_on_a_pool_reports_what_the_single_cell_reports(tmp_path: Path) -> None:
    seq, pool = FakeCell(), FakePool(cells=3)
    with TrialStore(tmp_path / "seq.db") as store:
        one = run_fig2(store, seq, LIB, campaign="c", **FIG2)
    with TrialStore(tmp_path / "pool.db") as store:
        many = run_fig2(store, pool, LIB, campaign="c", **FIG2)
        rows = store.trials()
    assert _without_ids(many) == _without_ids(one)
    assert len(pool.calls) == len(seq.calls)
    assert len({r["trial_id"] for r in rows}) == len(rows) == len(pool.calls)
    assert 2 <= pool.max_in_flight <= 3


def test_fig3_on_a_pool_reports_what_the_single_cell_reports(tmp_path: Path) -> None:
    args: dict[str, Any] = {"methods": ["local"], "tol_g": 10.0,
                            "targets_g": [150.0, 300.0], "repeats": 2, "max_pours": 4,
                            "seeds": [0, 1], "rule": "new-pour"}
    seq, pool = FakeCell(), FakePool(cells=3)
    with TrialStore(tmp_path / "seq.db") as store:
        one = run_fig3(store, seq, LIB, campaign="c3", **args)
    with TrialStore(tmp_path / "pool.db") as store:
        many = run_fig3(store, pool, LIB, campaign="c3", **args)
    assert _without_ids(many) == _without_ids(one)
    assert [(s["seed"], s["repeat"], s["target_g"]) for s in many["searches"]] == [
        (seed, rep, t) for seed in (0, 1) for rep in (0, 1) for t in (150.0, 300.0)]
    assert len(pool.calls) == len(seq.calls)
    assert pool.max_in_flight >= 2


def test_fig2_on_two_simulated_cells_reports_what_one_reports(tmp_path: Path) -> None:
    # Two simulated cells of the same geometry in this process, each on its own loopback
    # session connected to the campaign's: the same pours give the same grams on either.
    small = LibraryConfig(pours=7, nothing_g=0.0)
    args: dict[str, Any] = {"methods": ["local"], "tols_g": [30.0],
                            "targets_g": [200.0, 300.0], "max_pours": 3, "seeds": [0],
                            "rule": "new-pour"}
    with ExitStack() as stack:
        port = free_port()
        client = stack.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(port),)), cell="dispatch-test",
            node="campaign"))
        for name in ("sim1", "sim2"):
            session = stack.enter_context(LinkSession(
                SessionConfig(listen=(loopback_endpoint(free_port()),),
                              connect=(loopback_endpoint(port),)), cell=name,
                node="controller"))
            cell = stack.enter_context(SimCell(name, session=session))
            stack.enter_context(CellController(cell, session))
        one = LinkRunner(client, "sim1")
        wait_for_cell(one, timeout_s=WAIT_S)
        with TrialStore(tmp_path / "one.db") as store:
            single = run_fig2(store, one, small, campaign="c", **args)
        pool = stack.enter_context(CellPool(client, "sim*", trial_timeout_s=60.0))
        with TrialStore(tmp_path / "two.db") as store:
            double = run_fig2(store, pool, small, campaign="c", **args)
            rows = store.trials(status="measured")
    assert _without_ids(double) == _without_ids(single)
    assert {r["cell"] for r in rows} == {"sim1", "sim2"}  # both cells poured
    overlapped = [(a, b) for a in pool.dispatch for b in pool.dispatch
                  if a.cell < b.cell and a.leased_ns < b.released_ns
                  and b.leased_ns < a.released_ns]
    assert overlapped  # pours of the two cells overlapped in time


# -- --sweep ---------------------------------------------------------------------------------

def test_sweep_names_a_variant_per_combination_after_each_local_method() -> None:
    methods = sweep_methods("step_error=0.1,0.2;slope=plane", ["local", "gpr", "local-noise"])
    assert methods == ["local", "local[step_error=0.1,slope=plane]",
                       "local[step_error=0.2,slope=plane]", "gpr", "local-noise",
                       "local-noise[step_error=0.1,slope=plane]",
                       "local-noise[step_error=0.2,slope=plane]"]
    assert split_variant("local[step_error=0.1,slope=plane]") == (
        "local", {"step_error": 0.1, "slope": "plane"})
    learner = make_learner("local-noise[step_error=0.1,max_repeats=3]", 10.0)
    assert isinstance(learner, LocalModelLearner)
    assert (learner.step_error, learner.max_repeats, learner.noise_std) == (0.1, 3, 5.0)
    plain = make_learner("local-noise", 10.0)
    assert isinstance(plain, LocalModelLearner)
    assert plain.step_error == 0.25


@pytest.mark.parametrize(("text", "methods", "why"), [
    ("nope=1", ["local"], "unknown option 'nope'"),
    ("step_error=fast", ["local"], "step_error='fast': step_error takes a finite number"),
    ("step_error=-1", ["local"], "step_error must be a finite number >= 0"),
    ("slope=curvy", ["local"], "slope='curvy'"),
    ("incremental=2", ["local"], "incremental takes true/false"),
    ("step_error=0.1,0.10", ["local"], "distinct values"),
    ("step_error=1;step_error=2", ["local"], "step_error is given twice"),
    ("step_error", ["local"], "is not KEY=V1,V2"),
    ("step_error=0.1", ["gpr"], "name local or local-noise in --methods"),
])
def test_a_bad_sweep_is_refused_naming_it(text: str, methods: list[str], why: str) -> None:
    with pytest.raises(CampaignError, match=why.replace("[", r"\[")):
        sweep_methods(text, methods)


def _fake_runner(monkeypatch: pytest.MonkeyPatch, cell: FakeCell) -> None:
    @contextlib.contextmanager
    def fake_runner(args: Any, node: str, store: Any = None) -> Iterator[FakeCell]:
        yield cell

    monkeypatch.setattr("baxter_pour.commands.common.runner", fake_runner)


CAMPAIGN = ["campaign", "--protocol", "fig2", "--methods", "local", "--seeds", "1",
            "--tols", "10", "--targets", "2", "--low", "150", "--high", "300",
            "--library-pours", "10", "--library-keep", "8", "--nothing-g", "0",
            "--max-pours", "3"]


def test_a_sweep_campaign_compares_the_variants_as_methods(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    cell = FakeCell()
    _fake_runner(monkeypatch, cell)
    out = tmp_path / "report"
    rc = main([*CAMPAIGN, "--sweep", "step_error=0.1,0.5", "--store", str(tmp_path / "t.db"),
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    report = json.loads((out / "fig2.json").read_text())
    variants = ["local[step_error=0.1]", "local[step_error=0.5]"]
    assert report["methods"] == ["local", *variants]
    assert [r["method"] for r in report["summary"]] == report["methods"]
    assert {s["method"] for s in report["searches"]} == set(report["methods"])
    assert all(v in text for v in variants)


def test_a_bad_sweep_exits_2_before_anything_pours(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    cell = FakeCell()
    _fake_runner(monkeypatch, cell)
    rc = main([*CAMPAIGN, "--sweep", "stepp_error=0.1", "--store", str(tmp_path / "t.db"),
               "--out", str(tmp_path / "report")])
    assert rc == 2
    assert "unknown option 'stepp_error'" in capsys.readouterr().err
    assert cell.calls == []
