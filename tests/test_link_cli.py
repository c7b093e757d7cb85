"""``baxter-pour status`` and ``baxter-pour scale`` end to end (real sessions, virtual CAN)."""

from __future__ import annotations

import queue
import threading
import time

import pytest

from baxter_pour.cli import main
from drivers.link import keys
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint


def test_scale_node_and_status(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    done = threading.Event()
    rc: list[int] = []

    def run_scale() -> None:
        rc.append(main(["scale", "--interface", "virtual", "--channel", "cli-scale",
                        "--emulate", "123.4", "--duration", "4", "--period", "0.01",
                        "--cell", "clicell", "--listen", loopback_endpoint(port)]))
        done.set()

    t = threading.Thread(target=run_scale, name="cli-scale")
    t.start()
    up: queue.Queue[str] = queue.Queue()
    try:
        with LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(port),)),
                         cell="clicell", node="probe") as probe:
            probe.watch_liveliness(keys.alive("clicell", "scale"), lambda k, a: up.put(k))
            up.get(timeout=10.0)  # the scale node is up
        t0 = time.monotonic()
        assert main(["status", "--cell", "clicell", "--connect", loopback_endpoint(port),
                     "--timeout", "30"]) == 0
        # No node serves an arm: status does not wait out its timeout for one.
        elapsed = time.monotonic() - t0
        assert elapsed < 3.0, elapsed
    finally:
        assert done.wait(10.0)
        t.join()
    out = capsys.readouterr().out
    assert rc == [0]
    assert "live nodes: scale" in out
    assert "scale weight:" in out
    assert "123.40 g, ok" in out
    assert "arm left state: none seen" in out
    assert "scale: ok 123.40 g" in out


def test_status_of_a_dead_endpoint_says_no_cell_there_and_exits_3(
        capsys: pytest.CaptureFixture[str]) -> None:
    dead = loopback_endpoint(free_port())  # nothing listens there
    t0 = time.monotonic()
    assert main(["status", "--cell", "nobody", "--connect", dead, "--timeout", "1"]) == 3
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert f"no cell nobody at {dead}" in err
    assert 0.9 < elapsed < 3.0, elapsed  # it waited for the cell, then gave up


def test_status_of_an_empty_cell_names_the_missing_streams_and_exits_1(
        capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell="empty",
                     node="controller"):
        assert main(["status", "--cell", "empty", "--connect", loopback_endpoint(port),
                     "--timeout", "1"]) == 1
    out = capsys.readouterr().out
    assert "live nodes: controller" in out
    assert "identity: none (no cell empty at" in out  # alive, but serves no info record
    assert ("missing streams: arm left state (pour/empty/arm/left/state), scale weight "
            "(pour/empty/scale/weight), turntable state (pour/empty/turntable/state)") in out


def test_bad_cell_name_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["status", "--cell", "a/b"]) == 2
    assert "cell 'a/b'" in capsys.readouterr().err
