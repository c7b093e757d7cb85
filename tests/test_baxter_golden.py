"""Our ROS1 md5 sums, bytes and bridge keys against ROS's own tools and the bridge's source
(tests/data/ros1/golden.json, made by make_golden.py with Debian's genmsg/genpy)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.baxter import ros1
from drivers.baxter.fake import MD5, FakeBaxter

GOLDEN = json.loads((Path(__file__).parent / "data" / "ros1" / "golden.json").read_text())
MESSAGES: dict[str, dict[str, Any]] = GOLDEN["messages"]
TYPES = {
    "JointCommand": ros1.JOINT_COMMAND,
    "JointState": ros1.JOINT_STATE,
    "AssemblyState-1.2": ros1.ASSEMBLY_STATE,
    "AssemblyState-1.1": ros1.ASSEMBLY_STATE_RSDK_1_1,
    "Bool": ros1.BOOL,
    "Float64": ros1.FLOAT64,
    "UInt16": ros1.UINT16,
    "Empty": ros1.EMPTY,
}


def test_every_message_type_the_driver_uses_has_golden_data() -> None:
    assert set(MESSAGES) == set(TYPES)
    assert GOLDEN["formats"]["legacy"] == "${data_type:*}/${md5:*}/${topic:**}"


def _build(t: ros1.RosType, values: dict[str, Any]) -> Any:
    store = ros1.typestore(t.variant).types
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        if name == "header":
            stamp = store["builtin_interfaces/msg/Time"](**value["stamp"])
            kwargs[name] = store["std_msgs/msg/Header"](
                seq=value["seq"], stamp=stamp, frame_id=value["frame_id"])
        elif isinstance(value, list) and name != "names" and name != "name":
            kwargs[name] = np.array(value, dtype=np.float64)
        else:
            kwargs[name] = value
    return t.cls()(**kwargs)


@pytest.mark.parametrize("label", sorted(TYPES))
def test_md5_and_bytes_equal_ros_own(label: str) -> None:
    golden, t = MESSAGES[label], TYPES[label]
    assert t.name == golden["type"]
    assert t.md5 == golden["md5"]
    wire = ros1.serialize(t, _build(t, golden["values"]))
    assert wire.hex() == golden["bytes"]
    assert ros1.serialize(t, ros1.deserialize(t, wire)) == wire


@pytest.mark.parametrize("label", sorted(TYPES))
def test_keys_equal_the_bridge_formula(label: str) -> None:
    golden, t = MESSAGES[label], TYPES[label]
    keys = golden["keys"]
    assert ros1.bridge_key(t, golden["topic"], ros1.BridgeFormat.NAMESPACED, "lab1") == (
        keys["namespaced"])
    assert ros1.bridge_key(t, "/" + golden["topic"], ros1.BridgeFormat.LEGACY) == keys["legacy"]


@pytest.mark.parametrize("label", sorted(TYPES))
def test_the_fake_bridge_keys_md5s_and_beacons_equal_the_golden_ones(label: str) -> None:
    golden = MESSAGES[label]
    rsdk = "1.1" if golden["variant"] == "rsdk-1.1" else "1.2"
    version = rsdk if golden["type"].startswith("baxter_core_msgs/AssemblyState") else (
        "1.2" if golden["type"].startswith("baxter_core_msgs/") else "")
    assert MD5[(golden["type"], version)] == golden["md5"]
    keys = golden["keys"]
    kind = "sub" if "/pub/" not in keys["beacon_legacy"] else "pub"
    namespaced = FakeBaxter(0, bridge_format="namespaced", namespace="lab1", rsdk=rsdk)
    legacy = FakeBaxter(0, bridge_format="legacy", rsdk=rsdk)
    assert namespaced.key(golden["type"], golden["topic"]) == keys["namespaced"]
    assert legacy.key(golden["type"], golden["topic"]) == keys["legacy"]
    assert namespaced.beacon_key(kind, golden["type"], golden["topic"]) == (
        keys["beacon_namespaced"])
    assert legacy.beacon_key(kind, golden["type"], golden["topic"]) == keys["beacon_legacy"]


@pytest.mark.parametrize("label", sorted(TYPES))
def test_discovery_parses_the_golden_beacon_keys(label: str) -> None:
    from drivers.baxter import discovery

    golden = MESSAGES[label]
    for key, namespace in (("beacon_namespaced", "lab1"), ("beacon_legacy", "*")):
        beacon = discovery._parse(golden["keys"][key])
        assert beacon is not None
        assert (beacon.type_name, beacon.md5, beacon.namespace, beacon.topic) == (
            golden["type"], golden["md5"], namespace, golden["topic"])
    assert discovery._parse("ros1_discovery_info/*/srv/00/md5/*/a") is None  # services
    assert discovery._parse("ros1_discovery_info/*/pub/zz/md5/*/a") is None  # not hex
