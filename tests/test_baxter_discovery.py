"""zenoh-bridge-ros1's two key formats and its discovery beacons, against a fake bridge
built from the bridge's source (drivers/baxter/fake.py), and the driver meeting each."""

from __future__ import annotations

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


def test_no_beacon_is_bridge_not_found(port: int) -> None:
    with _session(port) as s, pytest.raises(BridgeNotFound, match="no zenoh-bridge-ros1"):
        discover_bridge(s, 0.3)
    assert issubclass(BridgeNotFound, ArmError)


def test_the_driver_meets_a_legacy_bridge_and_its_state_arrives(port: int) -> None:
    with FakeBaxter(port, bridge_format="legacy", home_rad=HOME), _session(port) as s:
        arm = BaxterArm(BaxterConfig(), s)
        with arm:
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
