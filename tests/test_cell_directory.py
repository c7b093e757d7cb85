"""Cells found, not named: cell patterns (``sim1,sim2``, ``sim*``, ``*``) as key
expressions, :func:`find_cells` listing the live controllers with their info records,
:class:`CellWatcher` seeing cells join and leave, the info record's ``state`` (idle, busy,
preparing, closing), and the ``baxter-pour cells`` command."""

from __future__ import annotations

import json
import math
import os
import queue
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any, Self

import pytest

from baxter_pour import __version__
from baxter_pour.cell import Cell, CellController, SimCell, Tilt, cell_info
from baxter_pour.cell.client import describe_cell, request_trial
from baxter_pour.cell.directory import CellPattern, CellWatcher, find_cells, parse_cells
from baxter_pour.cli import main
from baxter_pour.errors import CommandError
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link import KeyNameError, keys
from drivers.link.messages import CellInfo, TrialRequest, decode_json, encode_json
from drivers.link.session import (
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
    open_router,
)
from trajectories.cell import CellGeometry

_WAIT_S = 30.0


class _GatedCell(Cell):
    """A simulated-looking cell whose pour waits for ``release`` (so a test sees it busy),
    and that says it prepares the next pour while ``preparing`` is set."""

    simulated = True

    def __init__(self, name: str) -> None:
        self.name = name
        self.geometry = CellGeometry()
        self.started = threading.Event()
        self.release = threading.Event()
        self.interrupted = threading.Event()
        self.preparing = threading.Event()

    def start(self) -> Self:
        return self

    def close(self) -> None:
        return None

    def busy(self) -> str:
        return "preparing the next pour (test)" if self.preparing.is_set() else ""

    def interrupt(self) -> None:
        self.interrupted.set()

    def run_trial(self, tilt: Tilt, **_: Any) -> TrialOutcome:
        self.started.set()
        assert self.release.wait(_WAIT_S), "the test never released the pour"
        return TrialOutcome(status=TrialStatus.FAILED, reason="gated test cell",
                            params=tuple(tilt), measured_g=None, scale_state="",
                            tracking_error_rad=math.nan, plan_digest="",
                            plan_duration_s=math.nan, started_ns=0, finished_ns=0,
                            timings_s={}, simulated=True)


def _server_config(port: int) -> SessionConfig:
    return SessionConfig(listen=(loopback_endpoint(port),))


@contextmanager
def _serve(cell: Cell, port: int) -> Iterator[CellController]:
    with LinkSession(_server_config(port), cell=cell.name, node="controller") as server, \
            cell, CellController(cell, server) as controller:
        yield controller


class _Cells:
    """In-process cells, each a controller on its own loopback peer session."""

    def __init__(self, stack: ExitStack) -> None:
        self.stack = stack
        self.ports: dict[str, int] = {}
        self.controllers: dict[str, CellController] = {}
        self.closers: dict[str, ExitStack] = {}

    def add(self, cell: Cell) -> CellController:
        port = free_port()
        own = ExitStack()
        self.stack.callback(own.close)
        controller = own.enter_context(_serve(cell, port))
        self.ports[cell.name] = port
        self.controllers[cell.name] = controller
        self.closers[cell.name] = own
        return controller

    def stop(self, name: str) -> None:
        self.closers.pop(name).close()

    def endpoints(self) -> list[str]:
        return [loopback_endpoint(p) for p in self.ports.values()]

    def client(self, *endpoints: str) -> LinkSession:
        connect = tuple(endpoints) or tuple(self.endpoints())
        return self.stack.enter_context(LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),), connect=connect),
            cell="directory", node="probe"))


@pytest.fixture
def cells() -> Iterator[_Cells]:
    with ExitStack() as stack:
        yield _Cells(stack)


def _wait_served(session: LinkSession, names: list[str]) -> None:
    """Until each named cell's controller is found (the peers' routes settle)."""
    seen: queue.Queue[str] = queue.Queue()
    with CellWatcher(session, ",".join(names), on_join=seen.put):
        pending = set(names)
        while pending:
            pending.discard(seen.get(timeout=_WAIT_S))


# -- patterns ----------------------------------------------------------------------------

def test_a_pattern_chunk_is_a_key_expression_chunk() -> None:
    assert keys.cell_pattern("sim1") == "sim1"
    assert keys.cell_pattern("*") == "*"
    assert keys.cell_pattern("sim*") == "sim$*"
    assert keys.cell_pattern("*-b") == "$*-b"
    assert keys.controller_alive_pattern("sim*") == "pour/sim$*/alive/controller"
    assert keys.controller_alive_pattern("*", "arm") == "pour/*/alive/arm"
    assert keys.cell_info_pattern("sim*") == "pour/sim$*/info"
    assert keys.cell_of_info("pour/sim1/info") == "sim1"
    with pytest.raises(KeyNameError, match="not an info key"):
        keys.cell_of_info("pour/sim1/trial")
    for bad in ("", "si/m", "sim$", "a?b", "-x", "s**", "x" * 65):
        with pytest.raises(KeyNameError, match="cell pattern"):
            keys.cell_pattern(bad)


def test_parse_cells_reads_lists_and_globs_and_matches_as_zenoh_does() -> None:
    listed = parse_cells("sim1, sim2,sim1")
    assert listed.chunks == ("sim1", "sim2")
    assert listed.alive_keys() == ("pour/sim1/alive/controller",
                                   "pour/sim2/alive/controller")
    assert listed.matches("sim2")
    assert not listed.matches("sim3")
    glob = parse_cells("sim*")
    assert glob.matches("sim")
    assert glob.matches("sim12")
    assert not glob.matches("lab1")
    assert glob.alive_keys() == ("pour/sim$*/alive/controller",)
    both = parse_cells("*-a,lab9")
    assert both.matches("x-a")
    assert both.matches("lab9")
    assert not both.matches("x-b")
    anything = parse_cells("*")
    assert anything.is_any
    assert anything.matches("lab9")
    assert anything.matches("s")
    assert not anything.matches("not/a/name")
    assert str(glob) == "sim*"
    assert parse_cells("sim*") == glob


@pytest.mark.parametrize(("text", "says"), [
    ("", "is empty"), ("  ", "is empty"), ("sim1,,sim2", "empty part"),
    ("sim1,", "empty part"), ("si/m", "'si/m'"), ("sim**", "'**'"), ("a$b", "'a$b'"),
])
def test_a_bad_pattern_is_a_usage_error_naming_it(text: str, says: str) -> None:
    with pytest.raises(CommandError, match="cell pattern") as info:
        parse_cells(text)
    assert says in str(info.value)
    assert repr(text) in str(info.value)
    assert info.value.exit_code == 2
    with pytest.raises(CommandError, match="names no cell"):
        CellPattern(text="x", chunks=())


# -- find_cells --------------------------------------------------------------------------

def test_find_cells_lists_the_live_controllers_matching_a_pattern(cells: _Cells) -> None:
    for name in ("sim1", "sim2", "lab3"):
        cells.add(SimCell(name))
    client = cells.client()
    _wait_served(client, ["sim1", "sim2", "lab3"])

    everything = find_cells(client)
    assert [i.name for i in everything] == ["lab3", "sim1", "sim2"]
    assert all(i.simulated and i.state == "idle" for i in everything)
    assert {i.geometry_digest for i in everything} == {CellGeometry().digest()}
    assert [i.name for i in find_cells(client, "*")] == ["lab3", "sim1", "sim2"]
    assert [i.name for i in find_cells(client, parse_cells("sim*"))] == ["sim1", "sim2"]
    assert [i.name for i in find_cells(client, "sim2,lab3")] == ["lab3", "sim2"]
    assert [i.name for i in find_cells(client, "lab*,sim1", timeout_s=2.0)] == [
        "lab3", "sim1"]
    assert find_cells(client, "robot*") == []
    assert find_cells(client, "sim") == []  # a name is exact: sim is not sim1


def test_a_cell_alive_without_info_is_left_out_with_a_log_line(
        cells: _Cells, caplog: pytest.LogCaptureFixture) -> None:
    cells.add(SimCell("sim1"))
    port = free_port()
    # A controller token with nothing serving its info (a cell still starting, or hung).
    with LinkSession(_server_config(port), cell="mute", node="controller"):
        client = cells.client(*cells.endpoints(), loopback_endpoint(port))
        _wait_served(client, ["sim1", "mute"])
        t0 = time.monotonic()
        found = find_cells(client, timeout_s=1.0)
        waited_s = time.monotonic() - t0
    assert [i.name for i in found] == ["sim1"]
    assert waited_s >= 1.0  # mute was given its time to start serving
    assert "cell mute is alive but nothing served pour/mute/info within 1.0 s" in caplog.text


def test_a_cell_found_while_it_starts_is_waited_for(cells: _Cells) -> None:
    port = free_port()
    late = _GatedCell("late")
    with LinkSession(_server_config(port), cell="late", node="controller") as server:
        client = cells.client(loopback_endpoint(port))
        _wait_served(client, ["late"])  # its token, before its controller serves anything
        found: queue.Queue[list[str]] = queue.Queue()
        t = threading.Thread(target=lambda: found.put(
            [i.name for i in find_cells(client, "late", timeout_s=_WAIT_S)]),
            name="find-late")
        t.start()
        try:
            with CellController(late, server):
                assert found.get(timeout=_WAIT_S) == ["late"]
        finally:
            t.join(timeout=_WAIT_S)


def test_an_info_record_under_another_cells_key_is_left_out(
        cells: _Cells, caplog: pytest.LogCaptureFixture) -> None:
    cells.add(SimCell("sim1"))
    port = free_port()
    impostor = encode_json(cell_info(SimCell("other")))
    with LinkSession(_server_config(port), cell="sim2", node="controller") as server:
        server.queryable(keys.cell_info("sim2"), lambda q: (
            q.reply(keys.cell_info("sim2"), impostor), q.drop()))
        client = cells.client(*cells.endpoints(), loopback_endpoint(port))
        _wait_served(client, ["sim1", "sim2"])
        assert [i.name for i in find_cells(client, "sim*", timeout_s=1.0)] == ["sim1"]
    assert "pour/sim2/info answered as cell 'other'" in caplog.text


def test_behind_a_router_a_watching_session_still_finds_every_cell_while_others_churn(
        ) -> None:
    """zenoh 1.10, client mode: a liveliness query from a session that also holds a
    liveliness subscriber sometimes misses tokens just after another one came or went;
    find_cells's info query makes up for it."""
    router_ep = loopback_endpoint(free_port())
    via_router = SessionConfig(mode="client", listen=(), connect=(router_ep,))
    with ExitStack() as stack:
        stack.enter_context(open_router(SessionConfig(mode="router", listen=(router_ep,))))
        client = stack.enter_context(LinkSession(via_router, cell="directory", node="probe"))
        seen: queue.Queue[str] = queue.Queue()
        stack.enter_context(CellWatcher(client, "*", on_join=seen.put, on_leave=seen.put))
        gate = _GatedCell("steady")
        server = stack.enter_context(LinkSession(via_router, cell="steady", node="controller"))
        stack.enter_context(CellController(gate, server))
        assert seen.get(timeout=_WAIT_S) == "steady"
        missed = []
        for k in range(40):
            with LinkSession(via_router, cell="churn", node="controller"):
                assert seen.get(timeout=_WAIT_S) == "churn"  # joined
                names = [i.name for i in find_cells(client, "steady", timeout_s=2.0)]
                if names != ["steady"]:
                    missed.append((k, names))
            assert seen.get(timeout=_WAIT_S) == "churn"  # left
        assert missed == []


def test_with_no_cell_find_cells_is_empty() -> None:
    with LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),)),
                     cell="directory", node="probe") as alone:
        assert find_cells(alone, timeout_s=0.2) == []


# -- CellWatcher -------------------------------------------------------------------------

def test_the_watcher_sees_cells_there_at_its_start_join_and_leave(cells: _Cells) -> None:
    cells.add(SimCell("sim1"))
    port2 = free_port()
    client = cells.client(*cells.endpoints(), loopback_endpoint(port2))
    events: queue.Queue[tuple[str, str]] = queue.Queue()
    other: queue.Queue[str] = queue.Queue()
    with CellWatcher(client, "sim*", on_join=lambda n: events.put(("join", n)),
                     on_leave=lambda n: events.put(("leave", n))) as watcher, \
            CellWatcher(client, "lab*", on_join=other.put):
        assert events.get(timeout=_WAIT_S) == ("join", "sim1")  # alive at the start
        cells.ports["sim2"] = port2  # the client already connects to its port
        cells.controllers["sim2"] = cells.stack.enter_context(
            _serve(SimCell("sim2"), port2))
        assert events.get(timeout=_WAIT_S) == ("join", "sim2")
        assert watcher.alive() == {"sim1", "sim2"}
        cells.stop("sim1")
        assert events.get(timeout=_WAIT_S) == ("leave", "sim1")
        assert watcher.alive() == {"sim2"}
    assert other.empty()  # no lab cell: the other pattern saw nothing
    assert events.empty()  # each once


def test_overlapping_chunks_report_a_cell_once_and_close_undeclares(cells: _Cells) -> None:
    cells.add(SimCell("sim1"))
    client = cells.client()
    joined: queue.Queue[str] = queue.Queue()
    left: queue.Queue[str] = queue.Queue()
    watcher = CellWatcher(client, "sim1,sim*,*", on_join=joined.put, on_leave=left.put)
    with watcher:
        assert len(watcher._subscribers) == 3
        assert joined.get(timeout=_WAIT_S) == "sim1"
        # A second watcher's history arrives after this one's: every chunk's sample is in.
        _wait_served(client, ["sim1"])
    assert watcher._subscribers == []
    cells.stop("sim1")  # closed: no callback any more
    assert joined.empty()
    assert left.empty()


# -- the info record's state -------------------------------------------------------------

def test_the_info_state_is_idle_busy_preparing_and_closing(cells: _Cells) -> None:
    gated = _GatedCell("gate")
    controller = cells.add(gated)
    client = cells.client()
    _wait_served(client, ["gate"])
    assert describe_cell(client, "gate").state == "idle"
    gated.preparing.set()
    assert describe_cell(client, "gate").state == "preparing"
    assert find_cells(client, "gate")[0].state == "preparing"
    gated.preparing.clear()

    results: queue.Queue[object] = queue.Queue()

    def pour() -> None:
        try:
            req = TrialRequest(trial_id="t1", tilt=(1.88, 0.97, 0.34, 1.77, 0.98),
                               target_g=100.0)
            results.put(request_trial(client, "gate", req, timeout_s=_WAIT_S))
        except Exception as exc:
            results.put(exc)

    t = threading.Thread(target=pour, name="gated-pour")
    t.start()
    closer = threading.Thread(target=controller.close, name="gated-close")
    try:
        assert gated.started.wait(_WAIT_S), results.queue
        assert describe_cell(client, "gate").state == "busy"
        assert controller.state == "busy"
        closer.start()
        # close() stops taking work first, then waits for the running pour: meanwhile
        # the info record says so.
        assert gated.interrupted.wait(_WAIT_S)
        assert describe_cell(client, "gate").state == "closing"
        assert find_cells(client, "gate")[0].state == "closing"
    finally:
        gated.release.set()
        t.join(timeout=_WAIT_S)
        if closer.is_alive() or closer.ident is not None:
            closer.join(timeout=_WAIT_S)
    result = results.get(timeout=1.0)
    assert getattr(result, "trial_id", None) == "t1", result  # the pour still answered
    assert controller.state == "closing"


# -- baxter-pour cells -------------------------------------------------------------------

def _connect(cells: _Cells) -> list[str]:
    return [arg for ep in cells.endpoints() for arg in ("--connect", ep)]


def test_the_cells_command_lists_them_as_a_table_and_as_json(
        cells: _Cells, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("sim2", "sim1", "lab3"):
        cells.add(SimCell(name))
    gate = _GatedCell("gate")
    cells.add(gate)
    gate.preparing.set()
    _wait_served(cells.client(), ["sim1", "sim2", "lab3", "gate"])

    assert main(["cells", *_connect(cells), "--timeout", "5"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split() == ["name", "kind", "geometry", "version", "state", "host", "pid"]
    assert set(lines[1]) == {"-", " "}
    rows = [line.split() for line in lines[2:]]
    assert [r[0] for r in rows] == ["gate", "lab3", "sim1", "sim2"]
    digest = CellGeometry().digest()[:8]
    assert rows[2] == ["sim1", "simulated", digest, __version__, "idle",
                       socket.gethostname(), str(os.getpid())]
    assert rows[0][4] == "preparing"

    assert main(["cells", *_connect(cells), "--cells", "sim*", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [c["name"] for c in listed] == ["sim1", "sim2"]
    assert [decode_json(encode_json(CellInfo(**c)), CellInfo).name for c in listed] == [
        "sim1", "sim2"]
    assert {c["state"] for c in listed} == {"idle"}
    assert listed[0]["geometry_digest"] == CellGeometry().digest()
    assert listed[0]["simulated"] is True


def test_the_cells_command_with_no_match_exits_3_naming_pattern_and_endpoints(
        cells: _Cells, capsys: pytest.CaptureFixture[str]) -> None:
    cells.add(SimCell("sim1"))
    _wait_served(cells.client(), ["sim1"])
    assert main(["cells", *_connect(cells), "--cells", "robot*", "--timeout", "0.5"]) == 3
    err = capsys.readouterr().err
    assert f"no cell matching 'robot*' at {cells.endpoints()[0]} within 0.5 s" in err
    dead = loopback_endpoint(free_port())
    assert main(["cells", "--connect", dead, "--timeout", "0.3", "--json"]) == 3
    captured = capsys.readouterr()
    assert f"no cell at {dead} within 0.3 s" in captured.err
    assert captured.out == ""


@pytest.mark.parametrize(("pattern", "says"), [
    ("sim1,,sim2", "has an empty part"), ("si/m", "'si/m'"), ("sim**", "'**'"),
])
def test_the_cells_command_refuses_a_bad_pattern_with_exit_2(
        pattern: str, says: str, capsys: pytest.CaptureFixture[str]) -> None:
    dead = loopback_endpoint(free_port())
    assert main(["cells", "--connect", dead, "--cells", pattern]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"baxter-pour cells: error: cell pattern {pattern!r}")
    assert says in err


def test_the_cells_command_refuses_a_timeout_that_is_not_positive(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["cells", "--timeout", "0"])
    assert info.value.code == 2
    assert "not a positive, finite number of seconds" in capsys.readouterr().err


def test_cells_are_found_and_followed_through_a_router(
        capsys: pytest.CaptureFixture[str]) -> None:
    router_ep = loopback_endpoint(free_port())
    via_router = SessionConfig(mode="client", listen=(), connect=(router_ep,))
    with ExitStack() as stack:
        stack.enter_context(open_router(SessionConfig(mode="router", listen=(router_ep,))))
        client = stack.enter_context(LinkSession(via_router, cell="directory", node="probe"))
        joined: queue.Queue[str] = queue.Queue()
        left: queue.Queue[str] = queue.Queue()
        stack.enter_context(CellWatcher(client, "sim*", on_join=joined.put,
                                        on_leave=left.put))
        own: dict[str, ExitStack] = {}
        for name in ("sim1", "sim2"):
            own[name] = stack.enter_context(ExitStack())
            cell = own[name].enter_context(SimCell(name))
            server = own[name].enter_context(
                LinkSession(via_router, cell=name, node="controller"))
            own[name].enter_context(CellController(cell, server))
        assert {joined.get(timeout=_WAIT_S), joined.get(timeout=_WAIT_S)} == {"sim1", "sim2"}

        assert main(["cells", "--router", router_ep, "--json", "--timeout", "5"]) == 0
        assert [c["name"] for c in json.loads(capsys.readouterr().out)] == ["sim1", "sim2"]
        own["sim1"].close()
        assert left.get(timeout=_WAIT_S) == "sim1"
        assert [i.name for i in find_cells(client, "sim*")] == ["sim2"]
        assert main(["cells", "--router", router_ep, "--cells", "sim1",
                     "--timeout", "0.5"]) == 3
        err = capsys.readouterr().err
        assert f"no cell matching 'sim1' at {router_ep} within 0.5 s" in err
        assert f"`baxter-pour cell --sim --cell sim1 --router {router_ep}`" in err
        # A cell that comes back joins again.
        cell = stack.enter_context(SimCell("sim1"))
        server = stack.enter_context(LinkSession(via_router, cell="sim1", node="controller"))
        stack.enter_context(CellController(cell, server))
        assert joined.get(timeout=_WAIT_S) == "sim1"
        assert [i.name for i in find_cells(client, "sim*")] == ["sim1", "sim2"]
