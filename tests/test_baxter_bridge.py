"""The real-Baxter bridge against a fake Baxter speaking zenoh-bridge-ros1's bytes."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from drivers.baxter import ros1
from drivers.baxter.arm import POSITION_MODE, BaxterArm, BaxterConfig
from drivers.baxter.fake import FakeBaxter
from drivers.errors import ArmError, NotConnected
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

HOME = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
NS = "baxter"
"""The fake bridge's namespace, configured as a lab would (no waiting for other bridges)."""


def test_joint_command_key_has_the_hex_type_and_md5() -> None:
    assert ros1.JOINT_COMMAND.hex == "6261787465725f636f72655f6d7367732f4a6f696e74436f6d6d616e64"
    assert ros1.JOINT_COMMAND.md5 == "19bfec8434dd568ab3c633d187c36f2e"
    assert ros1.bridge_key(ros1.JOINT_COMMAND, "/robot/limb/left/joint_command",
                           ros1.BridgeFormat.NAMESPACED, "*") == (
        "6261787465725f636f72655f6d7367732f4a6f696e74436f6d6d616e64/"
        "19bfec8434dd568ab3c633d187c36f2e/*/robot/limb/left/joint_command"
    )
    # standard ROS1 md5s (rosmsg md5)
    assert ros1.JOINT_STATE.md5 == "3066dcd76a6cfaef579bd0f34173e9fd"
    assert ros1.BOOL.md5 == "8b94c1b53db61fb6aed406028ad6332a"
    assert ros1.FLOAT64.md5 == "fdb28210bfa9d7c91146260178d9a584"


def test_joint_command_ros1_bytes_golden() -> None:
    msg = ros1.JOINT_COMMAND.cls()(mode=1, command=np.array([0.1, 0.2]), names=["a", "b"])
    wire = ros1.serialize(ros1.JOINT_COMMAND, msg)
    assert wire.hex() == (
        "01000000" "02000000" "9a9999999999b93f" "9a9999999999c93f"
        "02000000" "01000000" "61" "01000000" "62"
    )
    assert list(ros1.deserialize(ros1.JOINT_COMMAND, wire).names) == ["a", "b"]
    with pytest.raises(ArmError, match="not a ROS1 baxter_core_msgs/JointCommand"):
        ros1.deserialize(ros1.JOINT_COMMAND, wire[:7])


def test_vendored_definitions_include_the_license() -> None:
    assert (ros1.MSG_DIR / "baxter_core_msgs" / "LICENSE").read_text().startswith("Copyright")
    assert ros1.ASSEMBLY_STATE.cls()(ready=True, enabled=True, stopped=False, error=False,
                                     estop_button=0, estop_source=0).ESTOP_SOURCE_BRAIN == 4


def test_connect_sets_timeout_and_speed_enable_is_confirmed_and_commands_arrive() -> None:
    port = free_port()
    with FakeBaxter(port, home_rad=HOME) as fake:
        session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),),
                          connect=(loopback_endpoint(port),)),
            cell="bx", node="arm",
        )
        arm = BaxterArm(BaxterConfig(namespace=NS, command_timeout_s=0.25, speed_ratio=0.8),
                        session)
        with session, arm:
            arm.enable(timeout_s=5.0)  # re-sends the settings the fake lost at first
            assert fake.enabled
            assert fake.got_timeout.wait(5.0)
            assert fake.got_speed_ratio.wait(5.0)
            assert fake.command_timeout_s == pytest.approx(0.25)
            assert fake.speed_ratio == pytest.approx(0.8)
            state = arm.read_state(timeout_s=5.0)
            assert state.names == list(arm.joint_names)
            assert state.positions_rad == pytest.approx(HOME)
            q = list(HOME)
            q[0] = 0.3
            for _ in range(200):  # streamed, as the executor does; each read waits for the
                arm.send(q)      # fake's next joint_states
                state = arm.read_state(timeout_s=1.0)
                if state.positions_rad[0] == pytest.approx(0.3):
                    break
            else:
                pytest.fail(f"the arm never reached the command; last state {state}")
            cmd = fake.commands[-1]
            assert cmd.mode == POSITION_MODE
            assert list(cmd.names) == list(arm.joint_names)
            arm.disable()


def test_enable_without_confirmation_is_an_arm_error() -> None:
    port = free_port()
    with FakeBaxter(port) as fake:
        session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),),
                          connect=(loopback_endpoint(port),)),
            cell="bx", node="arm",
        )
        arm = BaxterArm(BaxterConfig(namespace=NS), session)
        with pytest.raises(NotConnected):
            arm.send(HOME)
        with session, arm:
            fake.press_estop()
            with pytest.raises(ArmError, match="did not confirm enabled=True"):
                arm.enable(timeout_s=0.3)


def test_an_unconfirmed_enable_is_re_sent_until_confirmed(
        caplog: pytest.LogCaptureFixture) -> None:
    """The bridge's publishers are not latched: the first enables may be lost; the arm
    re-sends (with the one-shot settings) until robot/state confirms, logging each retry."""
    port = free_port()
    with FakeBaxter(port) as fake:
        fake.drop_first = 2
        session = LinkSession(
            SessionConfig(listen=(loopback_endpoint(free_port()),),
                          connect=(loopback_endpoint(port),)),
            cell="bx", node="arm",
        )
        arm = BaxterArm(BaxterConfig(namespace=NS, resend_period_s=0.05), session)
        with session, arm, caplog.at_level(logging.INFO, logger="drivers.baxter.arm"):
            arm.enable(timeout_s=5.0)
            assert fake.enabled
            assert fake.dropped["robot/set_super_enable"] == 2  # the first two were lost
            assert fake.enable_requests >= 1
    retries = [r for r in caplog.records if "re-sending" in r.getMessage()]
    assert len(retries) >= 2
    assert "enabled=True not confirmed after 1 send(s)" in retries[0].getMessage()


def test_a_garbled_bridged_message_is_dropped_and_logged_once(
        caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    monkeypatch.setattr(ros1, "_garbled", set())
    sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: b"\x01\x02"),
                             key_expr="bx/robot/state")
    with caplog.at_level(logging.DEBUG, logger="drivers.baxter.ros1"):
        assert ros1.from_sample(ros1.ASSEMBLY_STATE, sample) is None  # type: ignore[arg-type]
        assert ros1.from_sample(ros1.ASSEMBLY_STATE, sample) is None  # type: ignore[arg-type]
    levels = [r.levelno for r in caplog.records]
    assert levels == [logging.WARNING, logging.DEBUG]
    assert "not a ROS1 baxter_core_msgs/AssemblyState" in caplog.records[0].getMessage()
