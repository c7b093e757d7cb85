"""Connecting to the right cell: clients wait for the cell to appear (``--connect-timeout``),
fail with exit 3 naming cell, endpoints and time when it does not, say who answered
(``pour/<cell>/info``), refuse a real cell without ``--real`` and a cell of another name
or geometry; ``cell --sim`` refuses a taken port in one line."""

from __future__ import annotations

import json
import math
import os
import queue
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Self

import pytest

from baxter_pour import __version__
from baxter_pour.campaign.runner import check_cell_matches_library
from baxter_pour.cell import Cell, CellController, SimCell, Tilt, cell_info
from baxter_pour.cli import main
from baxter_pour.errors import CampaignError
from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link import MessageError, keys
from drivers.link.messages import CellInfo, decode_json, encode_json
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

#: A trial's tilt, recorded nowhere (trial records to out/trials.db by default).
_TILT = ["--t-f", "1.88", "--rate-f", "0.97", "--t-s", "0.34", "--t-r", "1.77",
         "--rate-r", "0.98", "--no-store"]


class _FakeRobot(Cell):
    """A real (not simulated) cell that records the pours asked of it and fails them."""

    simulated = False

    def __init__(self, name: str) -> None:
        self.name = name
        self.geometry = CellGeometry()
        self.poured: list[Tilt] = []

    def start(self) -> Self:
        return self

    def close(self) -> None:
        return None

    def run_trial(self, tilt: Tilt) -> TrialOutcome:
        self.poured.append(tilt)
        return TrialOutcome(status=TrialStatus.FAILED, reason="fake robot", params=(),
                            measured_g=None, scale_state="", tracking_error_rad=math.nan,
                            plan_digest="", plan_duration_s=math.nan, started_ns=0,
                            finished_ns=0, timings_s={}, simulated=False)


@contextmanager
def _served(cell: Cell, port: int) -> Iterator[CellController]:
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell.name,
                     node="controller") as server, cell, CellController(cell, server) as c:
        yield c


def test_the_info_record_is_json_with_the_cells_identity() -> None:
    robot = _FakeRobot("lab9")
    info = cell_info(robot)
    data = json.loads(encode_json(info))
    assert data["kind"] == "cell_info"
    body = data["body"]
    assert body["name"] == "lab9"
    assert body["simulated"] is False
    assert body["geometry_digest"] == CellGeometry().digest()
    assert len(body["config_digest"]) == 64
    assert body["pid"] == os.getpid()
    assert body["host"] == socket.gethostname()
    assert body["version"] == __version__
    assert decode_json(encode_json(info), CellInfo) == info
    assert info.summary().startswith(f"cell lab9: REAL robot, geometry "
                                     f"{CellGeometry().digest()[:8]}…")
    with pytest.raises(MessageError, match="geometry_digest is empty"):
        CellInfo(name="x", simulated=True, geometry_digest="", config_digest="c",
                 version="1", host="h", pid=1)


def test_a_sim_cells_config_digest_is_its_own_and_stays_while_it_pours() -> None:
    a, b = SimCell("s", seed=0), SimCell("s", seed=1)
    assert cell_info(a).config_digest != cell_info(b).config_digest
    before = cell_info(a).config_digest
    a.trials_run = 3  # its description changes (the next seed), not its configuration
    assert cell_info(a).config_digest == before
    assert cell_info(a).details["sim_seed"] == 3


def test_trial_waits_for_a_cell_that_starts_after_it(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    port, client_port, cell = free_port(), free_port(), "late"
    rc: list[int] = []
    t = threading.Thread(target=lambda: rc.append(main([
        "trial", "--cell", cell, "--connect", loopback_endpoint(port), "--listen",
        loopback_endpoint(client_port), "--connect-timeout", "60", "--json", *_TILT])),
        name="late-trial")
    t.start()
    try:
        # The client is up (its token is alive) before the cell exists.
        up: queue.Queue[str] = queue.Queue()
        with LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(client_port),)),
                         cell=cell, node="probe") as probe:
            probe.watch_liveliness(keys.alive(cell, "teleop"), lambda k, a: up.put(k))
            up.get(timeout=30.0)
        with _served(SimCell(cell), port) as controller:
            t.join(timeout=120.0)
            assert controller.served == 1
    finally:
        t.join(timeout=120.0)
    captured = capsys.readouterr()
    assert rc == [0], captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["status"] == "ok"
    assert f"cell {cell}: simulated, geometry {CellGeometry().digest()[:8]}…" in captured.err


def test_with_no_cell_trial_fails_after_the_timeout_with_exit_3(
        capsys: pytest.CaptureFixture[str]) -> None:
    dead = loopback_endpoint(free_port())
    t0 = time.monotonic()
    assert main(["trial", "--cell", "ghost", "--connect", dead, "--connect-timeout", "1.5",
                 *_TILT]) == 3
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert 1.4 < elapsed < 5.0, elapsed  # waited the timeout, not less
    assert f"no cell ghost at {dead}: nothing served pour/ghost/info within 1." in err
    assert "--connect-timeout" in err


def test_learn_against_no_cell_exits_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    dead = loopback_endpoint(free_port())
    assert main(["learn", "--cell", "ghost", "--connect", dead, "--connect-timeout", "0.5",
                 "--target", "150", "--store", str(tmp_path / "t.db")]) == 3
    assert f"no cell ghost at {dead}" in capsys.readouterr().err


def test_a_real_cell_is_refused_without_real(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    robot = _FakeRobot("lab9")
    argv = ["trial", "--cell", "lab9", "--connect", loopback_endpoint(port), *_TILT]
    with _served(robot, port):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "cell lab9: REAL robot" in err  # who answered
        assert "pass --real to pour on it" in err
        assert robot.poured == []
        assert main([*argv, "--real"]) == 1  # let through: the (fake) pour fails
        assert len(robot.poured) == 1


def test_a_cell_answering_with_another_name_is_refused(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    port = free_port()
    impostor = encode_json(cell_info(_FakeRobot("other")))
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell="wanted",
                     node="controller") as server:
        server.queryable(keys.cell_info("wanted"),
                         lambda q: q.reply(q.key_expr, impostor))
        assert main(["trial", "--cell", "wanted", "--connect", loopback_endpoint(port),
                     "--real", *_TILT]) == 2
    assert "asked for cell 'wanted', but 'other' answered" in capsys.readouterr().err


def test_cell_sim_on_a_taken_port_is_one_clear_line(capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["cell", "--sim", "--cell", "clash", "--listen",
                     f"tcp/127.0.0.1:{port}", "--duration", "0"]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [
        f"baxter-pour cell: error: port {port} on 127.0.0.1 is in use (another cell?): pass "
        "--listen tcp/127.0.0.1:PORT"]


def _library_row(store: TrialStore, cell: dict[str, object]) -> None:
    trial_id = uuid.uuid4().hex
    store.begin(trial_id=trial_id, params=[1.0] * 5, cell=cell, simulated=True,
                role="library", campaign="c")
    store.complete(trial_id, TrialOutcome(
        status=TrialStatus.OK, reason="", params=(1.0,) * 5, measured_g=100.0,
        scale_state="ok", tracking_error_rad=0.0, plan_digest="", plan_duration_s=1.0,
        started_ns=0, finished_ns=0, timings_s={}, simulated=True))


def test_a_cell_of_another_geometry_than_its_library_is_refused(tmp_path: Path) -> None:
    geometry = CellGeometry()
    other = CellGeometry.from_mapping({**geometry.to_dict(), "turntable_speed_rad_s":
                                       geometry.turntable_speed_rad_s + 0.1})
    assert CellGeometry.from_mapping(geometry.to_dict()).digest() == geometry.digest()
    info = cell_info(SimCell("c1"))
    with TrialStore(tmp_path / "t.db") as store:
        check_cell_matches_library(info, store)  # no library yet
        # Rows as the store carries them: the geometry (older rows) or its digest.
        _library_row(store, {"name": "c1", "simulated": True, "geometry": geometry.to_dict()})
        _library_row(store, {"name": "c1", "geometry_digest": geometry.digest()})
        _library_row(store, {"name": "c2", "geometry": other.to_dict()})  # another cell
        check_cell_matches_library(info, store)
        check_cell_matches_library({"name": "c1"}, store)  # a runner that is no cell
        moved = cell_info(SimCell("c1", other))
        with pytest.raises(CampaignError, match=(
                f"cell c1 has geometry {other.digest()[:8]}…, but its library in .* was "
                f"poured on geometry {geometry.digest()[:8]}… \\(2 pours\\)")):
            check_cell_matches_library(moved, store)


@pytest.mark.parametrize("command", [["trial"], ["learn"], ["campaign"], ["status"]])
def test_help_documents_the_exit_codes(command: list[str],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "exit codes: 0 " in text
    assert " 3 no " in text  # unreachable
    if command != ["status"]:
        assert "--real" in text


def test_asking_for_a_cell_that_is_not_there_names_the_cells_that_are(
        capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    endpoint = loopback_endpoint(port)
    with LinkSession(SessionConfig(listen=(endpoint,)), cell="sim1", node="controller"):
        assert main(["trial", "--cell", "sim", "--connect", endpoint, "--connect-timeout",
                     "0.5", *_TILT]) == 3
        err = capsys.readouterr().err
        assert f"no cell sim at {endpoint}: nothing served pour/sim/info within" in err
        assert "cells there: sim1 (pass --cell sim1?)" in err
        assert main(["status", "--cell", "sim", "--connect", endpoint,
                     "--timeout", "0.5"]) == 3
        assert "cells there: sim1" in capsys.readouterr().err
