"""Bridge-side protection: zenoh-bridge-ros1's own config (docs/examples/zenoh-bridge-ros1.json5)
lets only the controller's user put a command the bridge would forward to Baxter.

A Zenoh session loaded from that very file stands in for the bridge (its ``plugins`` part
is the bridge's and is ignored by a plain session; usrpwd, access control, mode and
scouting are Zenoh's own and apply as they would in the bridge). Its subscription is the
one the bridge declares for Baxter's ``/robot/limb/left/joint_command`` subscriber; the
keys are written out from the bridge's formula (zenoh-plugin-ros1,
src/ros_to_zenoh_bridge/topic_utilities.rs: ``hex(type)/md5/bridge_ns/topic``), not taken
from the project's driver.
"""

from __future__ import annotations

import json
import queue
from pathlib import Path

import pytest
import zenoh

from baxter_pour.cell.robot import RobotCellConfig
from drivers.link.session import (
    COMMAND_QOS,
    Credentials,
    LinkSession,
    SessionConfig,
    free_port,
    load_zenoh_config,
    loopback_endpoint,
    wait_matching,
)
from tests.test_zenoh_config import lab_toml

ROOT = Path(__file__).resolve().parents[1]
BRIDGE_CONFIG = ROOT / "docs" / "examples" / "zenoh-bridge-ros1.json5"
NAMESPACE = "lab1"
#: baxter_core_msgs/JointCommand: hex of the type name, its md5 (DESIGN.md; the golden md5s
#: of tests/data/ros1 come from genmsg), the namespace, the topic without its leading "/".
JOINT_COMMAND_KEY = ("6261787465725f636f72655f6d7367732f4a6f696e74436f6d6d616e64/"
                     f"19bfec8434dd568ab3c633d187c36f2e/{NAMESPACE}/robot/limb/left/"
                     "joint_command")
#: sensor_msgs/JointState (md5 3066dcd7..., ROS's common_msgs) on robot/joint_states.
JOINT_STATES_KEY = (f"{b'sensor_msgs/JointState'.hex()}/3066dcd76a6cfaef579bd0f34173e9fd/"
                    f"{NAMESPACE}/robot/joint_states")
CELL = "lab1"

#: The SDK's topics the cell uses (RethinkRobotics/baxter_interface: limb.py,
#: robot_enable.py; joint_trajectory_action.py for joint_state_publish_rate).
BAXTER_SUBSCRIBES = {
    "/robot/limb/left/joint_command", "/robot/limb/left/joint_command_timeout",
    "/robot/limb/left/set_speed_ratio", "/robot/set_super_enable", "/robot/set_super_reset",
    "/robot/set_super_stop", "/robot/joint_state_publish_rate",
}
BAXTER_PUBLISHES = {"/robot/joint_states", "/robot/state"}


@pytest.fixture
def users(tmp_path: Path) -> Path:
    path = tmp_path / "users.txt"
    path.write_text("controller:ctrl-pw\nmonitor:mon-pw\n")
    return path


def _bridge(port: int, users: Path) -> SessionConfig:
    """The bridge's config file, on a loopback port, with the test's dictionary."""
    return SessionConfig(listen=(loopback_endpoint(port),), zenoh_config=BRIDGE_CONFIG,
                         extra={"transport/auth/usrpwd/dictionary_file": str(users)})


def _peer(port: int, user: str | None = None, password: str = "") -> SessionConfig:
    return SessionConfig(listen=(loopback_endpoint(free_port()),),
                         connect=(loopback_endpoint(port),),
                         credentials=Credentials(user, password) if user else None)


def test_only_the_controller_user_can_command_through_the_bridge(users: Path) -> None:
    port = free_port()
    forwarded: queue.Queue[bytes] = queue.Queue()
    with LinkSession(_bridge(port, users), cell=CELL, node="bridge") as bridge:
        bridge.subscribe(JOINT_COMMAND_KEY, lambda s: forwarded.put(s.payload.to_bytes()))
        states = bridge.publisher(JOINT_STATES_KEY)
        peers = {name: LinkSession(cfg, cell=CELL, node=name).open() for name, cfg in (
            ("anon", _peer(port)),
            ("impostor", _peer(port, "controller", "guess")),
            ("monitor", _peer(port, "monitor", "mon-pw")),
            ("controller", _peer(port, "controller", "ctrl-pw")),
        )}
        try:
            linked = {str(z) for z in bridge.raw.info.peers_zid()}
            assert str(peers["anon"].raw.zid()) not in linked  # cannot authenticate
            assert str(peers["impostor"].raw.zid()) not in linked  # wrong password
            # The monitor is connected and may read the robot's state...
            seen: queue.Queue[bytes] = queue.Queue()
            peers["monitor"].subscribe(JOINT_STATES_KEY, lambda s: seen.put(s.payload.to_bytes()))
            assert wait_matching(states, 5.0)
            states.put(b"state")
            assert seen.get(timeout=5.0) == b"state"
            # ...but nothing it (or the others) puts on the command key reaches the bridge.
            monitor_pub = peers["monitor"].publisher(JOINT_COMMAND_KEY, COMMAND_QOS)
            assert not wait_matching(monitor_pub, 0.5), "the monitor sees the bridge subscribe"
            for name in ("anon", "impostor", "monitor"):
                peers[name].raw.put(JOINT_COMMAND_KEY, name.encode(),
                                    priority=COMMAND_QOS.priority, express=True)
            # The controller's put goes last; had the others' been let in, they would be
            # delivered before it.
            ctrl_pub = peers["controller"].publisher(JOINT_COMMAND_KEY, COMMAND_QOS)
            assert wait_matching(ctrl_pub, 5.0)
            ctrl_pub.put(b"controller")
            assert forwarded.get(timeout=5.0) == b"controller"
            assert forwarded.empty(), f"the bridge forwarded {forwarded.get_nowait()!r}"
        finally:
            for s in peers.values():
                s.close()


def _json(cfg: zenoh.Config, path: str) -> dict:  # type: ignore[type-arg]
    return dict(json.loads(cfg.get_json(path)))


def test_the_bridge_config_bridges_only_the_cells_topics_and_guards_each_command() -> None:
    cfg = load_zenoh_config(BRIDGE_CONFIG)
    ros1 = _json(cfg, "plugins")["ros1"]
    # Nothing bridged by default; exactly the cell's topics, each in its direction.
    for kind in ("subscriber", "publisher", "service", "client"):
        assert ros1[f"{kind}_bridging_mode"] == "disabled"
    assert set(ros1["subscriber_topic_custom_bridging_mode"]) == BAXTER_SUBSCRIBES
    assert set(ros1["publisher_topic_custom_bridging_mode"]) == BAXTER_PUBLISHES
    assert set(ros1["subscriber_topic_custom_bridging_mode"].values()) == {"auto"}
    assert ros1["bridge_namespace"] == NAMESPACE
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    acl = _json(cfg, "access_control")
    assert acl["enabled"]
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    commands = {f"*/*/{NAMESPACE}{t}" for t in BAXTER_SUBSCRIBES}
    assert set(rules["baxter-commands"]["key_exprs"]) == commands
    assert rules["baxter-commands"]["messages"] == ["put"]
    # Only the controller's subject has a rule that lets a put in.
    puts_in = {r["id"] for r in acl["rules"]
               if "put" in r["messages"] and "ingress" in r["flows"]}
    assert puts_in == {"baxter-commands"}
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    for policy in acl["policies"]:
        if puts_in & set(policy["rules"]):
            assert [subjects[s] for s in policy["subjects"]] == [["controller"]]


def test_a_cell_under_its_own_acl_still_talks_to_the_protected_bridge(
        users: Path, tmp_path: Path) -> None:
    """Both access controls at once: the controller's session from a robot TOML with
    credentials and [zenoh.access_control] (the bridge named by its Zenoh id, since the
    link the controller opens carries no user name) against the bridge's own config:
    commands reach the bridge, the robot's state reaches the controller."""
    bridge_id = json.loads(load_zenoh_config(BRIDGE_CONFIG).get_json("id"))
    port = free_port()
    rc = RobotCellConfig.from_toml(lab_toml(
        tmp_path, f'connect = ["{loopback_endpoint(port)}"]\n'
                  f'listen = ["{loopback_endpoint(free_port())}"]',
        users=users.read_text(), acl=f'node_users = ["learner"]\nbridge_ids = ["{bridge_id}"]'))
    forwarded: queue.Queue[bytes] = queue.Queue()
    states: queue.Queue[bytes] = queue.Queue()
    with LinkSession(_bridge(port, users), cell=CELL, node="bridge") as bridge, \
            LinkSession(rc.session_config(), cell=CELL, node="controller") as ctrl:
        assert str(bridge.raw.zid()) == bridge_id
        bridge.subscribe(JOINT_COMMAND_KEY, lambda s: forwarded.put(s.payload.to_bytes()))
        ctrl.subscribe(JOINT_STATES_KEY, lambda s: states.put(s.payload.to_bytes()))
        command = ctrl.publisher(JOINT_COMMAND_KEY, COMMAND_QOS)
        state = bridge.publisher(JOINT_STATES_KEY)
        assert wait_matching(command, 5.0)
        assert wait_matching(state, 5.0)
        command.put(b"command")
        state.put(b"state")
        assert forwarded.get(timeout=5.0) == b"command"
        assert states.get(timeout=5.0) == b"state"
