"""zenoh-bridge-ros1's two key formats and its discovery beacons, against a fake bridge
built from the bridge's source (drivers/baxter/fake.py), and the driver meeting each."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.baxter import ros1
from drivers.baxter.arm import BaxterArm, BaxterConfig
from drivers.baxter.discovery import BridgeFormat, BridgeInfo, BridgeNotFound, discover_bridge
from drivers.baxter.fake import FakeBaxter
from drivers.errors import ArmError
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

HOME = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
JC_HEX = "6261787465725f636f72655f6d7367732f4a6f696e74436f6d6d616e64"
JC_MD5 = "19bfec8434dd568ab3c633d187c36f2e"


def _session(port: int) -> LinkSession:
    return LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                     connect=(loopback_endpoint(port),)),
                       cell="bx", node="arm")


@pytest.fixture
def port() -> int:
    return free_port()


# -- keys: the bridge's ros_mapping_format (topic_utilities.rs) in each format ------------
def test_keys_in_each_format_equal_the_bridge_source_formula() -> None:
    # main since 3d90897: "${data_type:*}/${md5:*}/${bridge_ns:*}/${topic:**}"
    assert ros1.bridge_key(ros1.JOINT_COMMAND, "/robot/limb/left/joint_command",
                           BridgeFormat.NAMESPACED, "lab1") == (
        f"{JC_HEX}/{JC_MD5}/lab1/robot/limb/left/joint_command")
    # 0.11.x / 1.0.0-rc: "${data_type:*}/${md5:*}/${topic:**}"
    assert ros1.bridge_key(ros1.JOINT_COMMAND, "/robot/limb/left/joint_command",
                           BridgeFormat.LEGACY) == (
        f"{JC_HEX}/{JC_MD5}/robot/limb/left/joint_command")
    with pytest.raises(ArmError, match="has no namespace"):
        ros1.bridge_key(ros1.JOINT_COMMAND, "robot/state", BridgeFormat.LEGACY, "lab1")
    with pytest.raises(ArmError, match="needs the bridge's namespace"):
        ros1.bridge_key(ros1.JOINT_COMMAND, "robot/state", BridgeFormat.NAMESPACED)


def test_a_wildcard_namespace_is_refused_on_the_command_side() -> None:
    with pytest.raises(ArmError, match="reach every zenoh-bridge-ros1"):
        BaxterConfig(namespace="*")
    with pytest.raises(ArmError, match="reach every zenoh-bridge-ros1"):
        ros1.check_command_namespace("lab*")
    with pytest.raises(ArmError, match="not one key chunk"):
        BaxterConfig(namespace="a/b")
    with pytest.raises(ArmError, match="bridge_format 'bogus' is not one of"):
        BaxterConfig(bridge_format="bogus")
    with pytest.raises(ArmError, match="released bridge has no namespace"):
        BaxterConfig(bridge_format="legacy", namespace="lab1")


# -- discovery ------------------------------------------------------------------------------
@pytest.mark.parametrize(("fmt", "ns"), [("namespaced", "lab1"), ("legacy", None),
                                         ("namespaced", "*")])
def test_discovery_tells_format_namespace_and_md5s(port: int, fmt: str, ns: str | None) -> None:
    with FakeBaxter(port, bridge_format=fmt, namespace=ns or "unused"), _session(port) as s:
        info = discover_bridge(s, 5.0, topics=("robot/state", "robot/set_super_enable"))
    assert isinstance(info, BridgeInfo)
    assert info.format is BridgeFormat(fmt)
    assert info.namespace == ns
    assert info.topics["robot/state"] == ("baxter_core_msgs/AssemblyState",
                                          ros1.ASSEMBLY_STATE.md5)
    assert info.topics["robot/limb/left/joint_command"] == ("baxter_core_msgs/JointCommand",
                                                            JC_MD5)
    assert {"robot/state", "robot/joint_states"} <= info.publishers
    assert "robot/set_super_enable" in info.subscribers
    assert info.rsdk() == "RSDK 1.2"


def test_no_beacon_is_bridge_not_found(port: int) -> None:
    with _session(port) as s, pytest.raises(BridgeNotFound, match="no zenoh-bridge-ros1"):
        discover_bridge(s, 0.3)
    assert issubclass(BridgeNotFound, ArmError)


def test_the_driver_meets_a_legacy_bridge_and_its_state_arrives(
        port: int, caplog: pytest.LogCaptureFixture) -> None:
    with FakeBaxter(port, bridge_format="legacy", home_rad=HOME), _session(port) as s:
        arm = BaxterArm(BaxterConfig(), s)
        with arm:
            assert "every legacy zenoh-bridge-ros1 on this Zenoh network" in caplog.text
            assert arm.bridge is not None
            assert arm.bridge.format is BridgeFormat.LEGACY
            arm.enable(timeout_s=5.0)
            assert arm.read_state(timeout_s=5.0).positions_rad == pytest.approx(HOME)


@pytest.mark.parametrize(("fake_fmt", "configured", "namespace", "says"), [
    ("legacy", "namespaced", "lab1", "the one that does is a legacy bridge"),
    ("namespaced", "legacy", None, "the bridge speaks namespaced keys"),
])
def test_a_bridge_of_the_other_format_is_an_error_naming_its_format(
        port: int, fake_fmt: str, configured: str, namespace: str | None, says: str) -> None:
    with FakeBaxter(port, bridge_format=fake_fmt, namespace="lab1"), _session(port) as s:
        arm = BaxterArm(BaxterConfig(bridge_format=configured, namespace=namespace), s)
        with pytest.raises(ArmError, match=says):
            arm.connect()
        arm.close()


def test_a_discovered_wildcard_namespace_is_refused(port: int) -> None:
    with FakeBaxter(port, namespace="*"), _session(port) as s:
        arm = BaxterArm(BaxterConfig(), s)
        with pytest.raises(ArmError, match="is a wildcard"):
            arm.connect()
        arm.close()


# -- RSDK versions: the md5 the robot uses picks the definition ---------------------------
def test_an_rsdk_1_1_robot_state_arrives_and_enable_is_confirmed(port: int) -> None:
    with FakeBaxter(port, rsdk="1.1", home_rad=HOME) as fake, _session(port) as s:
        arm = BaxterArm(BaxterConfig(), s)
        with arm:
            assert arm.bridge is not None
            assert arm.bridge.md5("robot/state") == ros1.ASSEMBLY_STATE_RSDK_1_1.md5
            assert arm.bridge.rsdk() == "RSDK 1.0/1.1"
            assert ros1.ASSEMBLY_STATE_RSDK_1_1.md5 != ros1.ASSEMBLY_STATE.md5
            arm.enable(timeout_s=5.0)
            assert fake.enabled
    msg = ros1.deserialize(ros1.ASSEMBLY_STATE_RSDK_1_1, ros1.serialize(
        ros1.ASSEMBLY_STATE_RSDK_1_1, fake.assembly_state()))
    assert ros1.assembly_ready(msg) is None  # RSDK 1.1 has no ready field


def test_an_unknown_md5_is_an_error_naming_both_sums(port: int) -> None:
    odd = "0123456789abcdef0123456789abcdef"
    with FakeBaxter(port, md5_override={"baxter_core_msgs/AssemblyState": odd}), \
            _session(port) as s:
        arm = BaxterArm(BaxterConfig(), s)
        with pytest.raises(ros1.UnknownMd5) as err:
            arm.connect()
        arm.close()
    message = str(err.value)
    assert odd in message
    assert ros1.ASSEMBLY_STATE.md5 in message
    assert ros1.ASSEMBLY_STATE_RSDK_1_1.md5 in message
    assert "robot/state" in message


def test_the_fake_drops_the_first_enable_and_the_re_send_gets_through(port: int) -> None:
    with FakeBaxter(port) as fake, _session(port) as s:  # drop_first=1: the robot's way
        with BaxterArm(BaxterConfig(resend_period_s=0.05), s) as arm:
            arm.enable(timeout_s=5.0)
        assert fake.dropped["robot/set_super_enable"] == 1
        assert fake.enabled


def test_a_bridge_without_beacons_is_not_found_by_the_driver(port: int) -> None:
    with FakeBaxter(port, beacons=False), _session(port) as s:
        arm = BaxterArm(BaxterConfig(discovery_timeout_s=0.3), s)
        with pytest.raises(BridgeNotFound, match=r"within 0\.3 s"):
            arm.connect()
        arm.close()


def test_discovery_can_be_off_with_the_format_configured(port: int) -> None:
    with FakeBaxter(port, beacons=False, bridge_format="legacy") as fake, _session(port) as s:
        with BaxterArm(BaxterConfig(discover=False, bridge_format="legacy"), s) as arm:
            assert arm.bridge is None
            arm.enable(timeout_s=5.0)
        assert fake.enabled
    with pytest.raises(ArmError, match="discover = false needs bridge_format"):
        BaxterConfig(discover=False)


def test_two_bridges_need_the_namespace_and_it_picks_one() -> None:
    port_a, port_b = free_port(), free_port()
    with FakeBaxter(port_a, namespace="robot_a"), FakeBaxter(port_b, namespace="robot_b"):
        session = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                            connect=(loopback_endpoint(port_a),
                                                     loopback_endpoint(port_b))),
                              cell="bx", node="arm")
        with session:
            info = discover_bridge(session, 5.0, namespace="robot_b", topics=("robot/state",))
            assert discover_bridge(session, 5.0, namespace="robot_a").namespace == "robot_a"
            # both are connected now: without a namespace, both answer within the window
            with pytest.raises(ArmError, match=r"namespaces seen: \['robot_a', 'robot_b'\]"):
                discover_bridge(session, 5.0, topics=("robot/state",))
    assert (info.format, info.namespace) == (BridgeFormat.NAMESPACED, "robot_b")


def test_the_fake_cell_takes_driver_options() -> None:
    from drivers.baxter.fake import fake_baxter_cell

    with fake_baxter_cell(cell="bx-legacy", home_rad=HOME, bridge_format="legacy",
                          baxter={"bridge_format": "legacy"}) as (_port, fake):
        assert fake.format.value == "legacy"  # the endpoint's arm connected to it
    with pytest.raises(ArmError, match="the bridge speaks legacy keys"), fake_baxter_cell(
            cell="bx-legacy", home_rad=HOME, bridge_format="legacy",
            baxter={"bridge_format": "namespaced"}):
        pass


def test_a_cell_toml_with_a_wildcard_namespace_is_refused_by_the_cli(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from baxter_pour.cli import main

    cfg = tmp_path / "robot.toml"
    cfg.write_text(f'name = "lab1"\n[baxter]\nnamespace = "*"\n[zenoh]\n'
                   f'listen = ["{loopback_endpoint(free_port())}"]\n')
    assert main(["cell", "--robot", "--config", str(cfg), "--duration", "0"]) == 2
    err = capsys.readouterr().err
    assert "bridge namespace '*' is a wildcard" in err
    assert "--bridge_namespace" in err
