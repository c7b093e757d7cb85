"""The robot cell end to end against fakes, in wall-clock time: a :class:`RobotCell` built
from a TOML file (BaxterArm over a real Zenoh peer speaking zenoh-bridge-ros1's bytes, the
CAN ScaleDriver on python-can's ``virtual`` bus) executes a real trial through the trial
service; the fake scale's load is set by the test during the pour, so the measured grams
are known."""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import numpy as np
import pytest
import zenoh
from robot_world import turntable_node

from baxter_pour.cell import CellController, RobotCell, RobotCellConfig, request_trial
from baxter_pour.cell.robot import ARM_STATE_BURST, ARM_STATE_MAX_HZ, _RateLimit
from drivers.baxter.fake import FakeBaxter
from drivers.errors import JumpTooLarge
from drivers.limits import BAXTER_LEFT_JOINTS
from drivers.link import keys
from drivers.link.messages import ArmStatus, JointState, TrialRequest, decode
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from trajectories.cell import CellGeometry
from trajectories.tilt import TILT_PARAM_BOUNDS

EXAMPLE = Path(__file__).resolve().parents[1] / "baxter_pour" / "examples" / "robot-cell.toml"
#: The shortest pour inside the bounds (about 5 s of plan).
SHORT = [float(v) for v in TILT_PARAM_BOUNDS[:, 0]]
SHORT[1] = SHORT[4] = 0.5
CUP_G = 212.0
"""The empty cup's gross weight (tared away before the pour)."""
POURED_G = 137.5
RAMP_STEPS = 50
"""Streamed samples over which the load ramps (unstable) to CUP_G + POURED_G."""


def _config(tmp_path: Path, *, baxter_port: int, listen_port: int, channel: str,
            turntable_port: int) -> Path:
    """The example config on loopback and the virtual CAN ``channel`` (the scale's and the
    turntable drive's bus), connecting to the fake Baxter and to the turntable node."""
    text = EXAMPLE.read_text()
    text = text.replace('"tcp/127.0.0.1:7447"', f'"{loopback_endpoint(baxter_port)}", '
                                                 f'"{loopback_endpoint(turntable_port)}"')
    text = text.replace('"tcp/127.0.0.1:7460"', f'"{loopback_endpoint(listen_port)}"')
    text = text.replace('interface = "socketcan"', 'interface = "virtual"')
    text = text.replace('channel = "can0"', f'channel = "{channel}"')
    text = text.replace("settle_min_s = 1.0", "settle_min_s = 0.3")
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_the_example_config_parses_with_every_section() -> None:
    rc = RobotCellConfig.from_toml(EXAMPLE)
    assert rc.name == "lab1"
    assert rc.connect
    assert rc.scale["interface"] == "socketcan"
    assert {"namespace", "speed_ratio", "command_timeout_s"} <= set(rc.baxter)
    assert "tracking_error_max_rad" in rc.executor


@pytest.mark.slow
def test_a_robot_cell_pours_against_a_fake_baxter_and_a_virtual_scale(tmp_path: Path) -> None:
    geometry = CellGeometry()
    baxter_port, cell_port, turntable_port = free_port(), free_port(), free_port()
    channel = f"robot-cell-{uuid.uuid4().hex[:8]}"
    rc = RobotCellConfig.from_toml(_config(tmp_path, baxter_port=baxter_port,
                                           listen_port=cell_port, channel=channel,
                                           turntable_port=turntable_port))
    assert rc.geometry == geometry
    device = EmulatedTransmitter(TransmitterConfig.exact(can_channel=channel, rate_hz=50.0),
                                 real_time=True)
    device.set_load(CUP_G, stable=True)
    steps: list[int] = []
    commands_at_ramp_end = threading.Event()

    def on_step(k: int, state: JointState) -> None:
        # The liquid arrives while the arm moves: unstable readings, then the settled load.
        steps.append(k)
        frac = min(1.0, (k + 1) / RAMP_STEPS)
        device.set_load(CUP_G + frac * POURED_G, stable=frac >= 1.0)
        if frac >= 1.0:
            commands_at_ramp_end.set()

    with turntable_node(channel, turntable_port, geometry), \
            FakeBaxter(baxter_port, home_rad=geometry.home_q_rad) as fake, device:
        session = LinkSession(rc.session_config(), cell=rc.name, node="controller")
        client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                           connect=(loopback_endpoint(cell_port),)),
                             cell=rc.name, node="teleop")
        with session, RobotCell(rc, session) as cell, CellController(cell, session), client:
            assert fake.enabled
            assert fake.got_timeout.is_set()
            assert fake.speed_ratio == pytest.approx(rc.baxter["speed_ratio"])
            # The controller's own watchdog stands before Baxter: a jump is rejected
            # before anything is sent, the arm holds, and the next trial starts cleanly.
            far = list(geometry.home_q_rad)
            far[5] += 2 * rc.watchdog["max_step_rad"]
            with pytest.raises(JumpTooLarge, match="left_w1 jumps"):
                cell.arm.send(far)
            assert cell.arm.read_state().status == ArmStatus.HOLDING
            assert fake.commands == []
            cell.on_step = on_step
            result = request_trial(client, rc.name, TrialRequest(
                trial_id="robot-1", tilt=SHORT, target_g=POURED_G), timeout_s=60.0)
        commands = list(fake.commands)

    assert result.status == "ok", result.detail
    assert result.simulated is False
    assert result.measured_g == pytest.approx(POURED_G, abs=0.02)  # 0.01 g counts
    assert result.scale_state == "ok"
    assert commands_at_ramp_end.is_set()
    # Every streamed sample reached the fake Baxter as a ROS1 JointCommand, in order.
    # (the fake bridge loses the first one, as the real one does before Baxter's TCPROS link)
    lost = fake.dropped.get("robot/limb/left/joint_command", 0)
    assert len(commands) + lost == len(steps) > RAMP_STEPS
    assert result.plan_duration_s is not None
    assert result.timings_s["stream"] >= 0.9 * result.plan_duration_s  # paced in wall time
    assert result.tracking_error_rad is not None
    assert result.tracking_error_rad < 0.15
    last = np.asarray(commands[-1].command)
    assert np.allclose(last, geometry.home_q_rad, atol=0.02)  # the return ends home
    assert list(commands[0].names) == [f"left_{j}" for j in
                                       ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]


@pytest.mark.slow
def test_a_robot_cell_trial_is_recorded_with_its_scale_and_turntable(tmp_path: Path) -> None:
    """Issue 17 on the robot cell: the observer gets the executor's calls and the cell's
    own scale readings (50 Hz device) and turntable states (from the turntable node)."""
    from baxter_pour.recording import TrialRecorder, read_recording
    from drivers.turntable.node import TurntableConfig

    geometry = CellGeometry()
    baxter_port, cell_port, turntable_port = free_port(), free_port(), free_port()
    channel = f"robot-rec-{uuid.uuid4().hex[:8]}"
    rc = RobotCellConfig.from_toml(_config(tmp_path, baxter_port=baxter_port,
                                           listen_port=cell_port, channel=channel,
                                           turntable_port=turntable_port))
    device = EmulatedTransmitter(TransmitterConfig.exact(can_channel=channel, rate_hz=50.0),
                                 real_time=True)
    device.set_load(CUP_G, stable=True)
    path = tmp_path / "robot.mcap"
    with turntable_node(channel, turntable_port, geometry), \
            FakeBaxter(baxter_port, home_rad=geometry.home_q_rad), device:
        session = LinkSession(rc.session_config(), cell=rc.name, node="controller")
        with session, RobotCell(rc, session) as cell:
            cell.on_step = lambda k, _st: device.set_load(CUP_G + POURED_G, stable=True) \
                if k == RAMP_STEPS else None
            with TrialRecorder(path, trial_id="robot-rec") as rec:
                out = cell.run_trial(SHORT, observer=rec)
            assert cell.reader.observer is None
            assert cell.turntable.on_state is None
    assert out.ok, out.reason
    got = read_recording(path)
    assert got.count("/arm/left/command") == got.count("/arm/left/joint_states") \
        == out.samples_streamed
    names = [e["name"] for e in got.events()]
    assert names[:4] == ["trial_start", "tare", "stream_start", "stream_end"]
    assert names[-1] == "result"
    at = {e["name"]: t for t, e in got.topic("/events")}
    span_s = (at["result"] - at["trial_start"]) / 1e9
    # Wall-clock streams at the scale's frame period (the driver sets the transmitter's,
    # [scale] period_s) and the turntable node's rate, loosely (a loaded machine delays
    # frames; none may be missing for long).
    assert got.count("/scale/weight") >= 0.5 * span_s / rc.scale_config().period_s
    assert got.count("/turntable/state") >= 0.5 * span_s * TurntableConfig().publish_rate_hz
    last = got.topic("/scale/weight")[-1][1]
    assert last["tared"]
    assert last["grams"] == pytest.approx(POURED_G, abs=0.02)


def test_a_robot_cell_publishes_its_left_arm_states_for_the_live_view(tmp_path: Path) -> None:
    """The live view's (and ``status``'s) pour/<cell>/arm/left/state: every left-arm
    JointState the fake robot publishes reaches a subscriber on loopback, with the 7 left
    joints; nothing is left declared after close (the leak fixture)."""
    geometry = CellGeometry()
    baxter_port, cell_port, turntable_port = free_port(), free_port(), free_port()
    channel = f"robot-view-{uuid.uuid4().hex[:8]}"
    rc = RobotCellConfig.from_toml(_config(tmp_path, baxter_port=baxter_port,
                                           listen_port=cell_port, channel=channel,
                                           turntable_port=turntable_port))
    device = EmulatedTransmitter(TransmitterConfig.exact(can_channel=channel, rate_hz=50.0),
                                 real_time=True)
    got: list[JointState] = []
    cond = threading.Condition()

    def on_state(sample: zenoh.Sample) -> None:
        st = decode(sample.payload.to_bytes(), JointState)
        with cond:
            got.append(st)
            cond.notify_all()

    want = 20
    with FakeBaxter(baxter_port, home_rad=geometry.home_q_rad), device:
        session = LinkSession(rc.session_config(), cell=rc.name, node="controller")
        viewer = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                           connect=(loopback_endpoint(cell_port),)),
                             cell=rc.name, node="viewer")
        with session, viewer:
            viewer.subscribe(keys.arm_state(rc.name, "left"), on_state)
            with RobotCell(rc, session) as cell:
                with cond:
                    assert cond.wait_for(lambda: len(got) >= want, timeout=20.0), \
                        f"{len(got)} left-arm states in 20 s"
                published = cell.arm_states_published
            assert cell._arm_state_pub is None  # undeclared by close
    assert published >= want
    assert all(st.names == list(BAXTER_LEFT_JOINTS) for st in got)
    assert all(len(st.positions_rad) == len(st.velocities_rad_s) == 7 for st in got)
    assert np.allclose(got[-1].positions_rad, geometry.home_q_rad, atol=1e-6)
    seqs = [st.seq for st in got]
    assert seqs == sorted(seqs)


def test_the_arm_states_rate_limit_passes_100_hz_and_thins_faster_robots() -> None:
    """Baxter's ~100 Hz joint_states with jitter and bunching pass whole; a robot set to
    1000 Hz is thinned to ARM_STATE_MAX_HZ (times injected: no clock)."""
    rng = np.random.default_rng(17)
    limit = _RateLimit(ARM_STATE_MAX_HZ, ARM_STATE_BURST)
    t = 0.01 * np.arange(1000) + rng.uniform(-0.003, 0.003, 1000)  # Baxter's clock
    t[1::50] = t[0::50] + 1e-4  # now and then two in one bunch
    assert all(limit.allow(float(x)) for x in np.sort(t))
    limit = _RateLimit(ARM_STATE_MAX_HZ, ARM_STATE_BURST)
    passed = sum(limit.allow(k / 1000.0) for k in range(2000))  # 2 s at 1 kHz
    assert passed <= ARM_STATE_MAX_HZ * 2.0 + ARM_STATE_BURST
    assert passed >= ARM_STATE_MAX_HZ * 2.0 - 1
