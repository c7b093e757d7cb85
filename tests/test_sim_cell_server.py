"""The one simulated-cell server (``baxter-pour cell --sim``: a SimCell with a session
behind the CellController), in process (tare through the link, trials in between) and as
its own process (state, weight, turntable and ``baxter-pour status`` over real Zenoh
sessions on loopback)."""

from __future__ import annotations

import logging
import math
import os
import queue
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from baxter_pour.campaign import LinkRunner
from baxter_pour.cell import CellController, CellError, SimCell
from baxter_pour.cli import main
from drivers.link import SessionError, keys
from drivers.link.messages import (
    ArmStatus,
    JointState,
    ScaleState,
    TareReply,
    TareRequest,
    TurntableState,
    WeightReading,
    decode,
    encode,
)
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

ROOT = Path(__file__).resolve().parents[1]
#: A pour of about 400 g in the default cell.
_TILT = [1.88, 0.97, 0.34, 1.77, 0.98]


def _client(port: int, cell: str, node: str) -> LinkSession:
    return LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                     connect=(loopback_endpoint(port),)), cell=cell, node=node)


def _get(q: queue.Queue[bytes], timeout_s: float = 5.0) -> bytes:
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        raise AssertionError(f"nothing arrived within {timeout_s} s") from None


def test_config_rejects_streams_the_cell_cannot_serve() -> None:
    with pytest.raises(CellError, match="stream_rate_hz"):
        SimCell("c1", stream_rate_hz=0.0)
    with pytest.raises(CellError, match="need a session"):
        SimCell("c1", stream_rate_hz=50.0)


def test_in_process_cell_streams_tares_and_pours_between_them() -> None:
    port, cell = free_port(), "simcell-inproc"
    states: queue.Queue[bytes] = queue.Queue()
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell,
                     node="controller") as server, \
            SimCell(cell, session=server, stream_rate_hz=50.0) as sim, \
            CellController(sim, server), _client(port, cell, "probe") as probe:
        probe.subscribe(keys.arm_state(cell, "left"), lambda s: states.put(s.payload.to_bytes()))
        s = decode(_get(states), JointState)
        assert s.names[0] == "left_s0"
        assert s.status in (ArmStatus.HOLDING, ArmStatus.TRACKING)
        # The tare over the link: the transmitter confirms as the sim runs between trials.
        reply = decode(probe.query(keys.scale_tare(cell), encode(TareRequest("tare")),
                                   timeout_s=5.0), TareReply)
        assert reply.ok, reply.detail
        result = LinkRunner(probe, cell, timeout_s=120.0).run(uuid.uuid4().hex, _TILT, 0.0, {})
        assert result.ok, result.reason
        assert result.measured_g is not None
        assert 50.0 < result.measured_g < 450.0
        # After the trial the streams go on: the arm holds where the trial left it.
        while not states.empty():
            states.get_nowait()
        after = decode(_get(states), JointState)
        assert after.status in (ArmStatus.HOLDING, ArmStatus.TRACKING)
        assert sim.trials_run == 1


def test_cell_sim_as_a_process_serves_state_weight_turntable_and_status(
        capsys: pytest.CaptureFixture[str]) -> None:
    port, cell = free_port(), "simcell-proc"
    proc = subprocess.Popen(
        [sys.executable, "-m", "baxter_pour", "cell", "--sim", "--cell", cell,
         "--listen", loopback_endpoint(port)],
        cwd=ROOT, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    streams: dict[str, queue.Queue[bytes]] = {k: queue.Queue() for k in ("arm", "w", "tt")}
    up: queue.Queue[str] = queue.Queue()
    try:
        with _client(port, cell, "probe") as probe:
            probe.watch_liveliness(keys.alive(cell, "controller"),
                                   lambda k, a: up.put(k) if a else None)
            for name, key in (("arm", keys.arm_state(cell, "left")),
                              ("w", keys.scale_weight(cell)), ("tt", keys.turntable_state(cell))):
                probe.subscribe(key, lambda s, q=streams[name]: q.put(s.payload.to_bytes()))
            up.get(timeout=60.0)  # the cell is up (imports mujoco, builds the cell)
            arm = decode(_get(streams["arm"], 60.0), JointState)
            assert arm.names[0] == "left_s0"
            assert arm.status in (ArmStatus.HOLDING, ArmStatus.TRACKING)
            weight = decode(_get(streams["w"]), WeightReading)
            assert weight.state in (ScaleState.OK, ScaleState.UNSTABLE)
            assert weight.tared  # the empty cup was tared on open
            turns = [decode(_get(streams["tt"]), TurntableState) for _ in range(26)]
            span_s = (turns[-1].stamp_ns - turns[0].stamp_ns) / 1e9
            assert 25 / span_s >= 45.0, f"turntable at {25 / span_s:.1f} Hz"  # 50 Hz nominal
            assert turns[0].speed_rad_s == CellGeometry().turntable_speed_rad_s
            turned = (turns[-1].angle_rad - turns[0].angle_rad) % (2 * 3.141592653589793)
            assert turned == pytest.approx(turns[0].speed_rad_s * span_s, abs=0.02)
        capsys.readouterr()
        assert main(["status", "--cell", cell, "--connect", loopback_endpoint(port),
                     "--timeout", "1"]) == 0
        out = capsys.readouterr().out
        assert "live nodes: controller" in out
        assert (f"identity: cell {cell}: simulated, geometry {CellGeometry().digest()[:8]}…"
                in out), out
        assert f"pid {proc.pid} on " in out  # the process serving it
        assert re.search(r"arm left state: [\d.]+ ms old .*, status (holding|tracking)",
                         out), out
        assert re.search(r"scale weight: [\d.]+ ms old .*, -?[\d.]+ g, (ok|unstable)", out), out
        assert re.search(r"turntable state: [\d.]+ ms old .*, -?[\d.]+ rad, [\d.]+ rad/s",
                         out), out
        assert "missing streams" not in out
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    assert proc.returncode == 0, err


def test_the_streams_go_on_during_a_trial_on_the_sims_time_line() -> None:
    """During a trial the sim runs faster than real time: the arm, turntable and weight
    streams keep coming, stamped on sim time (the turntable turns by speed × stamp span)."""
    port, cell = free_port(), "simcell-during"
    got: dict[str, queue.Queue[tuple[float, bytes]]] = {k: queue.Queue()
                                                        for k in ("arm", "w", "tt")}
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell,
                     node="controller") as server, \
            SimCell(cell, session=server, stream_rate_hz=50.0) as sim, \
            CellController(sim, server), _client(port, cell, "probe") as probe:
        for name, key in (("arm", keys.arm_state(cell, "left")), ("w", keys.scale_weight(cell)),
                          ("tt", keys.turntable_state(cell))):
            probe.subscribe(key, lambda s, q=got[name]: q.put((time.monotonic(),
                                                               s.payload.to_bytes())))
        _get(got["tt"])  # between trials: streaming
        runner = LinkRunner(probe, cell, timeout_s=120.0)
        t0 = time.monotonic()
        result = runner.run(uuid.uuid4().hex, _TILT, 0.0, {})
        t1 = time.monotonic()
    assert result.ok, result.reason

    # After the trial the idle streams resume on the wall clock, and their first states can
    # arrive before the client has the reply. The trial's messages are those received before
    # its last turntable state: the one before the first turntable state stamped earlier
    # than its predecessor (in an idle step the weight goes out before the states).
    tt_rx = [(t, decode(b, TurntableState)) for t, b in list(got["tt"].queue) if t0 < t < t1]
    end = next((t_prev for (_, a), (t_prev, prev) in zip(tt_rx[1:], tt_rx, strict=False)
                if a.stamp_ns < prev.stamp_ns), t1)

    def during(q: queue.Queue[tuple[float, bytes]]) -> list[bytes]:
        return [b for t, b in list(q.queue) if t0 < t <= end]

    arm = [decode(b, JointState) for b in during(got["arm"])]
    turns = [decode(b, TurntableState) for b in during(got["tt"])]
    weights = [decode(b, WeightReading) for b in during(got["w"])]
    streamed_s = result.timings_s["stream"]  # wall time of the motion
    assert any(a.status == ArmStatus.TRACKING for a in arm)  # the trial's own motion
    # The motion (several s of sim time) at 50 Hz of sim time, whatever its wall time.
    assert len(turns) >= 100, (len(turns), streamed_s)
    span_s = (turns[-1].stamp_ns - turns[0].stamp_ns) / 1e9
    turned = turns[-1].angle_rad - turns[0].angle_rad
    miss = math.remainder(turned - turns[0].speed_rad_s * span_s, 2 * math.pi)
    assert abs(miss) < 0.02, (turned, span_s)
    # 50 Hz of sim time (not one per physics step); a few dropped: a trial outruns the
    # wall clock, and states are sent drop-on-congestion.
    assert 0.7 * 50.0 <= (len(turns) - 1) / span_s <= 1.05 * 50.0, (len(turns), span_s)
    assert weights, "no weight during the trial"
    stamps = [w.stamp_ns for w in weights]
    # Each subscription's callback takes its own receive time, so those of two keys are
    # not ordered: the first idle reading after the trial (on the wall clock again, so
    # stamped back) can be timed just before the trial's last turntable state (seen once
    # in CI). The trial's readings are the run up to the first stamp that goes back; it
    # must be all but such a straggler, and span the whole motion on the sim's time line.
    k = next((i for i in range(1, len(stamps)) if stamps[i] < stamps[i - 1]), len(stamps))
    assert len(stamps) - k <= 2, (k, len(stamps))
    run = stamps[:k]
    assert run[-1] - run[0] >= 0.9 * (turns[-1].stamp_ns - turns[0].stamp_ns)
    assert turns[0].stamp_ns - 1e9 <= run[-1] <= turns[-1].stamp_ns + 1e9  # one time line


def test_refusals_and_rejected_requests_leave_a_log_line_with_their_reason(
        caplog: pytest.LogCaptureFixture) -> None:
    port, cell = free_port(), "simcell-log"
    with caplog.at_level(logging.INFO, logger="baxter_pour"), \
            LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell=cell,
                        node="controller") as server, \
            SimCell(cell, session=server) as sim, CellController(sim, server), \
            _client(port, cell, "probe") as probe:
        out = sim.run_trial([9.0, *_TILT[1:]])
        assert not out.ok
        with pytest.raises(SessionError):
            probe.query(keys.trial(cell), b"not json", timeout_s=10.0)
    text = caplog.text
    assert "WARNING" in text
    assert "trial failed: invalid tilt parameters" in text  # the executor's line
    assert f"cell {cell}: trial failed: invalid tilt parameters" in text
    assert f"cell {cell}: rejected a query that is not a trial request" in text
