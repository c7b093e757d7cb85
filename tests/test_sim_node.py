"""The simulated cell node: in process (arm + tare through the link) and as its own process
(state, weight, turntable and ``baxter-pour status`` over real Zenoh sessions on loopback)."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from baxter_pour.cli import main
from baxter_pour.sim_node import SimCellConfig, SimCellNode
from drivers.link import keys
from drivers.link.messages import (
    ArmStatus,
    JointCommand,
    JointState,
    ScaleState,
    TareReply,
    TareRequest,
    TurntableState,
    WeightReading,
    decode,
    encode,
)
from drivers.link.session import (
    COMMAND_QOS,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
    wait_matching,
)
from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.errors import SimConfigError

ROOT = Path(__file__).resolve().parents[1]
_NO_LIQUID = SimConfig(liquid=LiquidConfig(enabled=False))


def _client(port: int, cell: str, node: str) -> LinkSession:
    return LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                     connect=(loopback_endpoint(port),)), cell=cell, node=node)


def _get(q: queue.Queue[bytes], timeout_s: float = 5.0) -> bytes:
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        raise AssertionError(f"nothing arrived within {timeout_s} s") from None


def test_config_rejects_a_scale_the_node_cannot_read() -> None:
    with pytest.raises(SimConfigError, match="virtual"):
        SimCellConfig(cell="c1", sim=SimConfig(scale=ScaleConfig(interface=None)))
    with pytest.raises(SimConfigError, match="turntable_rate_hz"):
        SimCellConfig(cell="c1", turntable_rate_hz=0.0)


def test_in_process_node_tracks_commands_and_tares() -> None:
    port, cell = free_port(), "simnode-inproc"
    config = SimCellConfig(cell=cell, session=SessionConfig(listen=(loopback_endpoint(port),)),
                           sim=_NO_LIQUID)
    states: queue.Queue[bytes] = queue.Queue()
    with SimCellNode(config) as node, _client(port, cell, "controller") as ctrl:
        ctrl.subscribe(keys.arm_state(cell, "left"), lambda s: states.put(s.payload.to_bytes()))
        pub = ctrl.publisher(keys.arm_command(cell, "left"), COMMAND_QOS)
        assert wait_matching(pub, 5.0)
        while "waiting for the controller" in (s := decode(_get(states), JointState)).reason:
            pass
        q = list(s.positions_rad)
        q[6] += 0.02
        deadline = time.monotonic() + 3.0
        seq = 0
        while True:  # a steady command stream until the arm is there
            seq += 1
            pub.put(encode(JointCommand(seq, time.time_ns(), list(s.names), q)))
            s = decode(_get(states), JointState)
            if s.command_seq == seq and abs(s.positions_rad[6] - q[6]) < 1e-3:
                break
            assert time.monotonic() < deadline, f"the arm did not arrive: {s}"
        assert s.status == ArmStatus.TRACKING
        assert node.arm.sim_state().q_rad[6] == pytest.approx(q[6], abs=2e-3)
        reply = decode(ctrl.query(keys.scale_tare(cell), encode(TareRequest("tare")),
                                  timeout_s=5.0), TareReply)
        assert reply.ok, reply.detail


def test_node_as_a_process_serves_state_weight_turntable_and_status(
        capsys: pytest.CaptureFixture[str]) -> None:
    port, cell = free_port(), "simnode-proc"
    script = (
        "from drivers.link.session import SessionConfig\n"
        "from baxter_pour.sim_node import SimCellConfig, run_sim_cell\n"
        f"raise SystemExit(run_sim_cell(SimCellConfig(cell={cell!r}, "
        f"session=SessionConfig(listen=('tcp/127.0.0.1:{port}',)))))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=dict(os.environ),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    streams: dict[str, queue.Queue[bytes]] = {k: queue.Queue() for k in ("arm", "w", "tt")}
    up: queue.Queue[str] = queue.Queue()
    try:
        with _client(port, cell, "probe") as probe:
            probe.watch_liveliness(keys.alive(cell, "sim"), lambda k, a: up.put(k) if a else None)
            for name, key in (("arm", keys.arm_state(cell, "left")),
                              ("w", keys.scale_weight(cell)), ("tt", keys.turntable_state(cell))):
                probe.subscribe(key, lambda s, q=streams[name]: q.put(s.payload.to_bytes()))
            up.get(timeout=60.0)  # the node is up (imports mujoco, builds the cell)
            arm = decode(_get(streams["arm"]), JointState)
            assert arm.names[0] == "left_s0"
            assert arm.status == ArmStatus.IDLE
            weight = decode(_get(streams["w"]), WeightReading)
            assert weight.state in (ScaleState.OK, ScaleState.UNSTABLE)
            assert weight.tared  # the empty cup was tared on open
            turns = [decode(_get(streams["tt"]), TurntableState) for _ in range(26)]
            span_s = (turns[-1].stamp_ns - turns[0].stamp_ns) / 1e9
            assert 25 / span_s >= 45.0, f"turntable at {25 / span_s:.1f} Hz"  # 50 Hz nominal
            assert turns[0].speed_rad_s == SimConfig().cell.angular_speed_rad_s
            turned = (turns[-1].angle_rad - turns[0].angle_rad) % (2 * 3.141592653589793)
            assert turned == pytest.approx(turns[0].speed_rad_s * span_s, abs=0.02)
        capsys.readouterr()
        assert main(["status", "--cell", cell, "--connect", loopback_endpoint(port),
                     "--timeout", "1"]) == 0
        out = capsys.readouterr().out
        assert "live nodes: sim" in out
        assert re.search(r"arm left state: [\d.]+ ms old .*, status idle", out), out
        assert re.search(r"scale weight: [\d.]+ ms old .*, -?[\d.]+ g, (ok|unstable)", out), out
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
    assert proc.returncode == 0, err
