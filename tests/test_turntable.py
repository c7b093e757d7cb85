"""The turntable's sources end to end on python-can's virtual bus: the CiA 402 drive source
against the emulated drive (mapping read back, angle and speed, reboot, heartbeat loss,
EMCY, a mapping without velocity, devices it must refuse), the index-pulse source, the
turntable node on the link and the follower the robot cell plans from."""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.errors import TurntableConfigError, TurntableError, TurntableStale
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from drivers.turntable.cia402 import EMULATED_DRIVE_EDS
from drivers.turntable.drive import Cia402Drive, DriveSettings
from drivers.turntable.emulator import DriveModel, EmulatedDrive
from drivers.turntable.follower import LinkTurntable
from drivers.turntable.node import TurntableConfig, TurntableNode
from drivers.turntable.source import IndexPulseSource

#: Angles agree within this (the position's resolution is 2π / 40960 ≈ 1.5e-4 rad and the
#: table turns during the frame's delivery), rad.
ANGLE_TOL_RAD = 2e-3


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Wait for a condition another thread makes true (True), at most ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        threading.Event().wait(0.005)
    return True


@pytest.fixture
def channel() -> str:
    return f"turntable-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def drive(channel: str) -> Iterator[EmulatedDrive]:
    with EmulatedDrive(DriveModel(channel=channel, phase_rad=1.0, speed_rad_s=0.3)) as d:
        yield d


def _source(channel: str, **kw: object) -> Cia402Drive:
    return Cia402Drive(DriveSettings(interface="virtual", channel=channel, **kw))  # type: ignore[arg-type]


def _eds(tmp_path: Path, old: str, new: str) -> Path:
    text = EMULATED_DRIVE_EDS.read_text()
    assert old in text
    path = tmp_path / "drive.eds"
    path.write_text(text.replace(old, new))
    return path


def test_the_drive_source_reads_the_emulated_drive_angle_and_speed(
        drive: EmulatedDrive, channel: str) -> None:
    src = _source(channel)
    with src:
        assert src.layout is not None
        assert src.layout.cob_id == 0x185
        assert (src.layout.position_at, src.layout.velocity_at) == (0, 1)
        assert src.increments_per_rev == 40960
        assert wait_until(lambda: src.frames >= 3 and src.stale_reason() == "")
        r = src.latest()
        assert r is not None
        assert wait_until(lambda: src.nmt_state == "operational")  # its next heartbeat
        assert math.remainder(r.angle_rad - drive.angle_rad(r.t_s), 2 * math.pi) == \
            pytest.approx(0.0, abs=ANGLE_TOL_RAD)
        assert r.speed_rad_s == pytest.approx(0.3, abs=1e-3)
        assert -math.pi <= r.angle_rad <= math.pi
        # The prediction from the latest reading is the drive's angle later on.
        later = r.t_s + 0.5
        assert math.remainder(src.phase_at(later) - drive.angle_rad(later), 2 * math.pi) == \
            pytest.approx(0.0, abs=ANGLE_TOL_RAD)


def test_a_rebooted_drive_is_restarted_and_readings_resume(drive: EmulatedDrive,
                                                           channel: str) -> None:
    with _source(channel) as src:
        assert wait_until(lambda: src.stale_reason() == "")
        before = src.frames
        drive.reboot()
        assert wait_until(lambda: src.boot_ups == 1)
        # Started again by the source (NMT start on its boot-up): operational, frames again.
        assert wait_until(lambda: drive.nmt_state == "OPERATIONAL")
        assert wait_until(lambda: src.frames > before + 3 and src.stale_reason() == "")
        assert wait_until(lambda: src.nmt_state == "operational")  # its next heartbeat


def test_a_silent_drive_is_stale_with_its_reason_then_current_again(
        drive: EmulatedDrive, channel: str) -> None:
    with _source(channel) as src:
        assert wait_until(lambda: src.stale_reason() == "")
        drive.go_silent()
        assert wait_until(lambda: "heartbeat lost" in src.stale_reason())
        with pytest.raises(TurntableStale, match="heartbeat lost") as info:
            src.phase_at(time.time())
        assert info.value.age_s > 0
        drive.go_silent(False)
        assert wait_until(lambda: src.stale_reason() == "")


def test_an_emcy_makes_the_drive_stale_until_its_error_reset(drive: EmulatedDrive,
                                                             channel: str) -> None:
    with _source(channel) as src:
        assert wait_until(lambda: src.stale_reason() == "")
        drive.send_emcy(0x7305)  # CiA 402: incremental sensor 1 fault
        assert wait_until(lambda: "EMCY 0x7305" in src.stale_reason())
        drive.send_emcy(0x0000, 0)
        assert wait_until(lambda: src.stale_reason() == "")


def test_a_mapping_without_velocity_takes_the_speed_from_positions(
        tmp_path: Path, channel: str) -> None:
    eds = _eds(tmp_path, "[1A00sub0]\nParameterName=Number of mapped objects\nObjectType=0x7\n"
                         "DataType=0x0005\nAccessType=rw\nDefaultValue=2",
               "[1A00sub0]\nParameterName=Number of mapped objects\nObjectType=0x7\n"
               "DataType=0x0005\nAccessType=rw\nDefaultValue=1")
    with EmulatedDrive(DriveModel(channel=channel, eds=eds, speed_rad_s=-0.5)), \
            _source(channel, eds=eds) as src:
        assert src.layout is not None
        assert src.layout.velocity_at is None
        assert src.layout.codec.size == 4
        assert wait_until(lambda: src.frames >= 10)
        r = src.latest()
        assert r is not None
        assert r.speed_rad_s == pytest.approx(-0.5, rel=0.5)


def test_devices_the_source_refuses_say_why(tmp_path: Path, channel: str) -> None:
    not_402 = _eds(tmp_path, "DefaultValue=0x00020192", "DefaultValue=0x00040191")
    with EmulatedDrive(DriveModel(channel=channel, eds=not_402)), \
            pytest.raises(TurntableError, match=r"0x00040191 is not a CiA 402 drive"):
        _source(channel, eds=not_402).connect()
    no_position = _eds(tmp_path, "DefaultValue=0x60640020", "DefaultValue=0x60410010")
    with EmulatedDrive(DriveModel(channel=channel, eds=no_position)), \
            pytest.raises(TurntableError, match=r"does not map the position actual value"):
        _source(channel, eds=no_position).connect()
    # Nobody at node 9: the SDO read times out, naming the node.
    with EmulatedDrive(DriveModel(channel=channel)), \
            pytest.raises(TurntableError, match=r"node 9: no SDO answer"):
        _source(channel, node_id=9, sdo_timeout_s=0.05).connect()


def test_settings_out_of_range_are_refused() -> None:
    with pytest.raises(TurntableConfigError, match="node_id=0"):
        DriveSettings(node_id=0)
    with pytest.raises(TurntableConfigError, match="no such file"):
        DriveSettings(eds=Path("/nonexistent.eds"))
    with pytest.raises(TurntableConfigError, match="source='belt'"):
        TurntableConfig(source="belt")
    with pytest.raises(TurntableConfigError, match="needs speed_rad_s"):
        TurntableConfig(source="index")
    with pytest.raises(TurntableConfigError, match=r"\[turntable\]: unknown keys \['nodeid'\]"):
        TurntableConfig.from_dict({"nodeid": 5})
    with pytest.raises(TurntableConfigError, match="max_age_s=0"):
        TurntableConfig(max_age_s=0)


def test_the_index_pulse_source_extrapolates_and_goes_stale_without_pulses() -> None:
    now = [100.0]
    src = IndexPulseSource(0.5, index_angle_rad=0.25, clock=lambda: now[0])
    assert src.latest() is None
    with pytest.raises(TurntableStale, match="no turntable state yet"):
        src.phase_at(now[0])
    src.on_frame(0x123)  # not its frame (no index_can_id)
    assert src.pulses == 0
    src.on_index()
    now[0] += 2.0
    assert src.phase_at(now[0]) == pytest.approx(0.25 + 0.5 * 2.0)
    revolution_s = 2 * math.pi / 0.5
    now[0] = 100.0 + 1.6 * revolution_s  # more than 1.5 revolutions without a pulse
    assert "s old" in src.stale_reason()
    with pytest.raises(TurntableConfigError, match="must turn"):
        IndexPulseSource(0.0)


def test_the_index_pulse_source_hears_its_can_frame(channel: str) -> None:
    import can

    src = IndexPulseSource(0.3, index_can_id=0x190,
                           can_kwargs={"interface": "virtual", "channel": channel})
    with src, can.Bus(interface="virtual", channel=channel) as bus:
        bus.send(can.Message(arbitration_id=0x191, data=b"", is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x190, data=b"", is_extended_id=False))
        assert wait_until(lambda: src.pulses == 1)
        assert src.stale_reason() == ""


def test_the_node_publishes_while_current_and_the_follower_predicts_from_it(
        drive: EmulatedDrive, channel: str) -> None:
    port = free_port()
    node_session = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell="t1",
                               node="turntable")
    cell_session = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                             connect=(loopback_endpoint(port),)),
                               cell="t1", node="controller")
    config = TurntableConfig(interface="virtual", channel=channel, publish_rate_hz=100.0,
                             max_age_s=0.25)
    with node_session, cell_session, TurntableNode(config, node_session, "t1") as node, \
            LinkTurntable(cell_session, "t1", stale_after_s=config.max_age_s) as follower:
        assert follower.wait_fresh(5.0)
        assert wait_until(lambda: follower.received >= 5)
        r = follower.latest()
        assert r is not None
        # The follower's time line is this process's monotonic clock.
        t_wall = time.time() + 0.3
        predicted = follower.phase_at(time.monotonic() + 0.3)
        assert math.remainder(predicted - drive.angle_rad(t_wall), 2 * math.pi) == \
            pytest.approx(0.0, abs=0.02)
        drive.go_silent()
        assert wait_until(lambda: "heartbeat lost" in node.stale_reason)
        published = node.published
        assert not follower.wait_fresh(0.0) or wait_until(
            lambda: follower.stale_reason() != "")
        assert node.published == published  # nothing published while stale
        with pytest.raises(TurntableStale, match=r"s old \(> stale_after_s = 0.25 s\)"):
            follower.phase_at(time.monotonic())
