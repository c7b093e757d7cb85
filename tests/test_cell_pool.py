"""Pours dispatched across cells (:class:`~baxter_pour.campaign.pool.CellPool`): leases
spread over the live cells from several threads, one pour per cell at a time; a cell lost
mid-trial has its row interrupted and the pour poured again on another cell (same noise,
same grams, one measured row); a cell joining later gets work; with no matching cell a
lease waits and says so; a cell of another geometry is never leased.

The cells run in this process (SimCell + CellController, each on its own loopback peer
session connected to the test's client session)."""

from __future__ import annotations

import dataclasses
import itertools
import queue
import threading
import uuid
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Self

import pytest

from baxter_pour.campaign.pool import CellPool, DispatchRecord
from baxter_pour.campaign.runner import LinkRunner, recorded_trial
from baxter_pour.cell import NOISE_SEED_OPTION, Cell, CellController, SimCell, Tilt
from baxter_pour.cli import main
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

_WAIT_S = 60.0
#: A pour of about 400 g in the default cell.
_TILT = (1.88, 0.97, 0.34, 1.77, 0.98)


class _GatedSim(SimCell):
    """A SimCell that says when a trial starts (``started``, with its name put on
    ``starts``) and, while ``gate`` is set, holds it until ``release`` is set."""

    def __init__(self, name: str, starts: queue.Queue[str], *,
                 gate: threading.Event | None = None,
                 release: threading.Event | None = None, broken: bool = False,
                 **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.starts = starts
        self.gate = gate
        self.release = release
        self.broken = broken

    def run_trial(self, tilt: Tilt, **kwargs: Any) -> TrialOutcome:
        self.starts.put(self.name)
        if self.broken:
            raise RuntimeError(f"cell {self.name} is broken (test)")
        if self.gate is not None and self.release is not None and self.gate.is_set():
            self.gate.clear()  # only the first pour is held
            assert self.release.wait(_WAIT_S), "the test never released the pour"
        return super().run_trial(tilt, **kwargs)


class _LabCell(Cell):
    """A real-looking cell (not simulated) that pours at once and then prepares the next
    pour (``busy()`` says so) until the test sets ``ready``."""

    simulated = False

    def __init__(self, name: str) -> None:
        self.name = name
        self.geometry = CellGeometry()
        self.ready = threading.Event()
        self.ready.set()
        self.preparing = threading.Event()  # set once it prepares (after its reply)

    def start(self) -> Self:
        return self

    def close(self) -> None:
        return None

    def busy(self) -> str:
        return "" if self.ready.is_set() else f"cell {self.name} is preparing (test)"

    def after_trial(self) -> None:
        self.ready.clear()
        self.preparing.set()

    def run_trial(self, tilt: Tilt, **_: Any) -> TrialOutcome:
        return TrialOutcome(status=TrialStatus.OK, reason="", params=tuple(tilt),
                            measured_g=100.0, scale_state="ok", tracking_error_rad=0.0,
                            plan_digest="", plan_duration_s=1.0, started_ns=0,
                            finished_ns=0, timings_s={}, simulated=False)


class _Cells:
    """In-process cells that connect to the test's client session (so a cell may join at
    any time)."""

    def __init__(self, stack: ExitStack) -> None:
        self.stack = stack
        self.client_port = free_port()
        self.client = stack.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(self.client_port),)),
            cell="pool-test", node="campaign"))
        self.sessions: dict[str, LinkSession] = {}
        self.ports: dict[str, int] = {}
        self.closers: dict[str, ExitStack] = {}
        self.starts: queue.Queue[str] = queue.Queue()

    def add(self, name: str, cell: Cell | None = None, **kwargs: Any) -> None:
        own = ExitStack()
        self.stack.callback(own.close)
        self.ports[name] = free_port()
        session = own.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(self.ports[name]),),
                          connect=(loopback_endpoint(self.client_port),)),
            cell=name, node="controller"))
        served = own.enter_context(cell if cell is not None else
                                   _GatedSim(name, self.starts, session=session, **kwargs))
        own.enter_context(CellController(served, session))
        self.sessions[name] = session
        self.closers[name] = own

    def kill(self, name: str) -> None:
        """The cell's session goes first (its token and its queryables vanish with any
        query in flight, as when its process dies); its controller is closed later."""
        self.sessions.pop(name).close()


@pytest.fixture
def cells() -> Iterator[_Cells]:
    with ExitStack() as stack:
        yield _Cells(stack)


def _pool(cells: _Cells, pattern: str = "sim*", **kwargs: Any) -> CellPool:
    kwargs.setdefault("trial_timeout_s", _WAIT_S)
    return cells.stack.enter_context(CellPool(cells.client, pattern, **kwargs))


def _lease_in_thread(pool: CellPool, got: queue.Queue[str],
                     hold: threading.Event) -> threading.Thread:
    """A thread that leases a cell, puts its name on ``got`` and keeps it until ``hold``
    is set."""

    def lease() -> None:
        with pool.lease() as runner:
            got.put(runner.cell)
            hold.wait(_WAIT_S)

    t = threading.Thread(target=lease, name="pool-lease")
    t.start()
    return t


def _pour_in_thread(store: TrialStore, pool: CellPool, noise_seed: int,
                    result: queue.Queue[TrialOutcome | BaseException]) -> threading.Thread:
    """A thread that pours one library pour through ``pool`` and puts its outcome (or
    its error, which the test's assertion then names) on ``result``."""

    def pour() -> None:
        try:
            result.put(recorded_trial(store, pool, _TILT, role="library", campaign="c",
                                      search=None, target_g=None, tol_g=None,
                                      noise_seed=noise_seed))
        except BaseException as exc:  # the assertion below names it
            result.put(exc)

    t = threading.Thread(target=pour, name="pour")
    t.start()
    return t


def _check_record(r: DispatchRecord) -> None:
    assert r.leased_ns <= r.requested_ns <= r.started_ns <= r.result_ns <= r.released_ns, r
    assert r.trial_id


def test_leases_spread_over_the_cells_one_pour_per_cell(cells: _Cells,
                                                         tmp_path: Path) -> None:
    cells.add("sim1")
    cells.add("sim2")
    cells.add("other")  # alive, not matching: never used
    pool = _pool(cells)
    assert pool.describe()["name"] in ("sim1", "sim2")
    errors: list[BaseException] = []
    outcomes: list[TrialOutcome] = []
    with TrialStore(tmp_path / "t.db") as store:

        def pour(k: int) -> None:
            try:
                outcomes.append(recorded_trial(
                    store, pool, _TILT, role="library", campaign="c", search=None,
                    target_g=None, tol_g=None, noise_seed=100 + k))
            except BaseException as exc:  # the assertion below names it
                errors.append(exc)

        threads = [threading.Thread(target=pour, args=(k,), name=f"pour-{k}")
                   for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=_WAIT_S * 2)
        assert not any(t.is_alive() for t in threads)
        assert errors == []
        rows = store.trials(campaign="c")
    assert pool.concurrency == 2
    assert [r["status"] for r in rows] == ["measured"] * 4
    assert all(o.ok for o in outcomes)
    by_cell = {name: [r for r in pool.dispatch if r.cell == name] for name in ("sim1", "sim2")}
    assert sorted(r.cell for r in pool.dispatch) == sorted(r["cell"] for r in rows)
    assert all(by_cell.values()), by_cell  # both cells poured
    for records in by_cell.values():
        for r in records:
            _check_record(r)
        spans = sorted((r.leased_ns, r.released_ns) for r in records)
        assert all(a[1] <= b[0] for a, b in itertools.pairwise(spans)), spans
    # The two cells poured at once: some leases of different cells overlap.
    assert any(a.leased_ns < b.released_ns and b.leased_ns < a.released_ns
               for a in by_cell["sim1"] for b in by_cell["sim2"])


def test_a_cell_lost_mid_trial_is_interrupted_and_its_pour_poured_again(
        cells: _Cells, tmp_path: Path) -> None:
    gate, release = threading.Event(), threading.Event()
    gate.set()
    cells.add("sim1", gate=gate, release=release)
    cells.add("sim2", gate=gate, release=release)
    pool = _pool(cells)
    seed = 4242
    result: queue.Queue[TrialOutcome | BaseException] = queue.Queue()
    with TrialStore(tmp_path / "t.db") as store:

        t = _pour_in_thread(store, pool, seed, result)
        try:
            lost = cells.starts.get(timeout=_WAIT_S)  # its trial runs, held at the gate
            assert store.trials()[0]["status"] == "started"
            cells.kill(lost)
        finally:
            release.set()
            t.join(timeout=_WAIT_S * 2)
        outcome = result.get(timeout=1.0)
        assert isinstance(outcome, TrialOutcome), outcome
        rows = store.trials(campaign="c")
        survivor = ({"sim1", "sim2"} - {lost}).pop()
        assert [(r["status"], r["cell"]) for r in rows] == [("interrupted", lost),
                                                              ("measured", survivor)]
        assert f"cell {lost} left mid-trial" in rows[0]["reason"]
        assert rows[0]["measured_g"] is None
        assert rows[1]["measured_g"] == outcome.measured_g
        assert rows[0].params == rows[1].params
        assert store.count(campaign="c", status="measured") == 1
    assert cells.starts.get(timeout=1.0) == survivor
    # The same pour and noise seed on one cell alone pours the same grams.
    alone = LinkRunner(cells.client, survivor, timeout_s=_WAIT_S).run(
        uuid.uuid4().hex, _TILT, 0.0, {NOISE_SEED_OPTION: seed})
    assert outcome.ok
    assert alone.ok
    assert outcome.measured_g == alone.measured_g
    assert pool.concurrency == 1


def test_a_live_cell_that_gives_no_result_is_dropped_and_the_pour_poured_again(
        cells: _Cells, tmp_path: Path) -> None:
    cells.add("sim1", broken=True)
    pool = _pool(cells)
    assert pool.describe()["name"] == "sim1"  # sim1 is the only cell: it gets the pour
    result: queue.Queue[TrialOutcome | BaseException] = queue.Queue()
    with TrialStore(tmp_path / "t.db") as store:

        t = _pour_in_thread(store, pool, 7, result)
        try:
            assert cells.starts.get(timeout=_WAIT_S) == "sim1"
            cells.add("sim2")  # the pour waits for it: sim1 is dropped
        finally:
            t.join(timeout=_WAIT_S * 2)
        outcome = result.get(timeout=1.0)
        assert isinstance(outcome, TrialOutcome), outcome
        rows = store.trials(campaign="c")
    assert [(r["status"], r["cell"]) for r in rows] == [("interrupted", "sim1"),
                                                          ("measured", "sim2")]
    assert "cell sim1 is alive but gave no result" in rows[0]["reason"]
    assert "broken (test)" in rows[0]["reason"]
    assert pool.concurrency == 1  # sim1 is alive, never leased again
    with pool.lease() as runner:
        assert runner.cell == "sim2"


def test_a_real_cell_preparing_its_next_pour_waits_while_an_idle_one_pours(
        cells: _Cells) -> None:
    labs = {name: _LabCell(name) for name in ("lab1", "lab2")}
    for name, cell in labs.items():
        cells.add(name, cell)
    pool = _pool(cells, "lab*", poll_s=0.05)
    assert not pool.describe()["simulated"]

    def pour() -> str:
        with pool.lease() as runner:
            assert runner.run(uuid.uuid4().hex, _TILT, 0.0, {}).ok
            return runner.cell

    first = pour()
    assert labs[first].preparing.wait(_WAIT_S)  # it prepares its next pour now
    second = pour()
    assert second != first  # the idle cell, not the preparing one
    assert labs[second].preparing.wait(_WAIT_S)
    got: queue.Queue[str] = queue.Queue()
    t = threading.Thread(target=lambda: got.put(pour()), name="pool-pour")
    t.start()
    try:
        with pytest.raises(queue.Empty):
            got.get(timeout=0.5)  # both prepare: the lease waits
        labs[second].ready.set()
        assert got.get(timeout=_WAIT_S) == second
    finally:
        for cell in labs.values():
            cell.ready.set()
        t.join(timeout=_WAIT_S)


def test_a_cell_joining_later_gets_leases(cells: _Cells) -> None:
    cells.add("sim1")
    pool = _pool(cells)
    got: queue.Queue[str] = queue.Queue()
    hold = threading.Event()
    first = _lease_in_thread(pool, got, hold)
    second: threading.Thread | None = None
    try:
        assert got.get(timeout=_WAIT_S) == "sim1"
        second = _lease_in_thread(pool, got, hold)  # waits: sim1 is leased
        cells.add("sim2")
        assert got.get(timeout=_WAIT_S) == "sim2"
        assert pool.concurrency == 2
    finally:
        hold.set()
        first.join(timeout=_WAIT_S)
        if second is not None:
            second.join(timeout=_WAIT_S)
    assert sorted(r.cell for r in pool.dispatch) == ["sim1", "sim2"]
    assert all(r.requested_ns == 0 and r.leased_ns <= r.released_ns for r in pool.dispatch)


def test_with_no_matching_cell_a_lease_waits_and_says_why(cells: _Cells) -> None:
    said: queue.Queue[str] = queue.Queue()
    pool = _pool(cells, say=said.put, say_every_s=0.2)
    got: queue.Queue[str] = queue.Queue()
    hold = threading.Event()
    t = _lease_in_thread(pool, got, hold)
    try:
        message = said.get(timeout=_WAIT_S)
        assert "waiting for a live idle cell matching 'sim*'" in message
        assert "none alive" in message
        assert "baxter-pour cell --sim --cell NAME" in message
        assert loopback_endpoint(cells.client_port) in message  # where a cell connects
        assert got.empty()
        cells.add("sim7")
        assert got.get(timeout=_WAIT_S) == "sim7"
    finally:
        hold.set()
        t.join(timeout=_WAIT_S)


def test_a_cell_of_another_geometry_is_never_leased(cells: _Cells) -> None:
    cells.add("sim1")
    said: queue.Queue[str] = queue.Queue()
    pool = _pool(cells, say=said.put, say_every_s=0.2)
    assert pool.describe()["name"] == "sim1"  # the first admitted cell: its digest
    other = dataclasses.replace(CellGeometry(), turntable_phase_rad=0.4)
    cells.add("sim2", geometry=other)
    got: queue.Queue[str] = queue.Queue()
    hold = threading.Event()
    first = _lease_in_thread(pool, got, hold)
    second: threading.Thread | None = None
    try:
        assert got.get(timeout=_WAIT_S) == "sim1"
        second = _lease_in_thread(pool, got, hold)
        # The waiting lease asks sim2 who it is, refuses it, and goes on waiting.
        for _ in range(int(_WAIT_S / 0.2)):
            message = said.get(timeout=_WAIT_S)
            if "sim2" in pool.refused:
                break
        assert "is not the pool's" in pool.refused["sim2"]
        message = said.get(timeout=_WAIT_S)
        assert "1 alive, all busy" in message, message
        assert got.empty()
        assert pool.concurrency == 1
    finally:
        hold.set()
        first.join(timeout=_WAIT_S)
        if second is not None:
            second.join(timeout=_WAIT_S)
    assert got.get(timeout=1.0) == "sim1"  # the second lease got sim1 once it was free
    assert {r.cell for r in pool.dispatch} == {"sim1"}


@pytest.mark.parametrize(("extra", "says"), [
    (["--cell", "sim1"], "--cells sim* and --cell sim1: give one"),
    (["--view"], "--view shows one cell"),
    (["--sim-config", "x.toml"], "the cells of --cells sim* have their own"),
])
def test_cells_refuses_what_is_for_one_cell(extra: list[str], says: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["learn", "--target", "200", "--cells", "sim*", *extra,
                 "--store", str(tmp_path / "t.db")]) == 2
    assert says in capsys.readouterr().err


def test_a_bad_cells_pattern_is_a_usage_error(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "--protocol", "fig2", "--cells", "sim1,,sim2",
                 "--store", str(tmp_path / "t.db")]) == 2
    assert "'sim1,,sim2'" in capsys.readouterr().err


def test_learn_pours_on_the_cells_of_a_pattern(cells: _Cells, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    cells.add("sim1")
    cells.add("sim2")
    store = tmp_path / "t.db"
    code = main(["learn", "--target", "250", "--tol", "30", "--cells", "sim1,sim2",
                 *(f"--connect={loopback_endpoint(p)}" for p in cells.ports.values()),
                 "--library-pours", "7", "--max-pours", "1", "--store", str(store),
                 "--no-record"])
    assert code in (0, 1)  # hit or not: the pours are the point
    err = capsys.readouterr().err
    assert "sim1" in err
    assert "sim2" in err  # both admitted: their identities said
    with TrialStore(store, read_only=True) as st:
        rows = st.trials()
    assert len(rows) >= 7  # the library, and the learner's pour unless a library pour hit
    assert {r["cell"] for r in rows} == {"sim1", "sim2"}  # the idle one longest pours next
    assert all(r["status"] == "measured" for r in rows)
