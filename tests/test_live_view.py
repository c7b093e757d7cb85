"""The live view (``--view``): a real WebSocket client speaking Foxglove's ws-protocol
(https://github.com/foxglove/ws-protocol, docs/spec.md) to the view of an embedded
simulated cell receives joint states and weights during a pour; without ``--view``
foxglove is never imported and nothing listens.

The protocol, as the spec has it: the client offers the subprotocols (the Foxglove app
offers ``foxglove.sdk.v1`` and the legacy ``foxglove.websocket.v1``; foxglove-sdk 0.30's
server accepts only the first, its handshake otherwise fails with HTTP 400); the server
sends ``serverInfo`` then ``advertise`` (text JSON,
``channels: [{id, topic, encoding, schemaName, schema, ...}]``); the client sends
``subscribe`` (``subscriptions: [{id, channelId}]``); the server sends binary "message
data" frames: opcode ``0x01``, u32 LE subscription id, u64 LE log time (ns), payload.
"""

from __future__ import annotations

import json
import logging
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.sync.client import ClientConnection, connect

from baxter_pour.campaign import embedded_sim_cell
from baxter_pour.cell.simulated import SIM_STREAM_RATE_HZ
from baxter_pour.errors import CommandError
from baxter_pour.view import ViewConfig, view_address, view_config_from_args
from baxter_pour.view.live import LiveView, geometry_of
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.limits import LEFT_ARM_JOINTS
from trajectories.tilt import TILT_PARAM_BOUNDS, TILT_PARAM_NAMES

ROOT = Path(__file__).resolve().parents[1]
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01
DEADLINE_S = 180.0
MESH_URI = "package://example-robot-data/robots/baxter_description/meshes/base/PEDESTAL.DAE"


def _recv(ws: ClientConnection, deadline: float) -> str | bytes:
    left = deadline - time.monotonic()
    if left <= 0:
        raise AssertionError("the live view sent nothing before the deadline")
    return ws.recv(timeout=left)


def _advertised(ws: ClientConnection, topics: set[str], deadline: float
                ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """serverInfo, then advertise messages until every topic of ``topics`` is there."""
    info = json.loads(_recv(ws, deadline))
    assert info["op"] == "serverInfo", info
    channels: dict[str, dict[str, Any]] = {}
    while not topics <= set(channels):
        msg = _recv(ws, deadline)
        if isinstance(msg, bytes):
            continue
        m = json.loads(msg)
        if m["op"] == "advertise":
            channels.update({c["topic"]: c for c in m["channels"]})
    return info, channels


def _frame(data: bytes) -> tuple[int, int, bytes]:
    """A message data frame: (subscription id, log time ns, payload)."""
    assert data[0] == MESSAGE_DATA, f"opcode {data[0]:#x}"
    sub_id, log_time_ns = struct.unpack_from("<IQ", data, 1)
    return sub_id, log_time_ns, data[13:]


def test_view_address_parses_host_and_port() -> None:
    assert view_address("9000") == ViewConfig(host="127.0.0.1", port=9000)
    assert view_address("0.0.0.0:9001") == ViewConfig(host="0.0.0.0", port=9001)
    assert view_address("[::1]:9002") == ViewConfig(host="::1", port=9002)
    assert not ViewConfig(host="0.0.0.0").loopback
    assert ViewConfig().loopback
    for bad in ("", "host:", "70000", "a:b:c"):
        with pytest.raises(Exception, match="not \\[HOST:\\]PORT"):
            view_address(bad)


def test_a_websocket_client_sees_joint_states_and_weights_during_a_simulated_pour() -> None:
    params = [float(v) for v in TILT_PARAM_BOUNDS.mean(axis=1)]
    with embedded_sim_cell("sim", stream_rate_hz=SIM_STREAM_RATE_HZ) as runner, \
            LiveView(runner.session, runner.cell, ViewConfig(port=0),
                     geometry=geometry_of(dict(runner.describe()))) as view, \
            connect(view.url, subprotocols=SUBPROTOCOLS,  # type: ignore[arg-type]
                    max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        deadline = time.monotonic() + DEADLINE_S
        joints_topic, weight_topic = "/arm/left/joint_states", "/scale/weight"
        info, channels = _advertised(ws, {joints_topic, weight_topic, "/tf", "/scene",
                                          "/robot_description", "/library"}, deadline)
        assert channels[joints_topic]["schemaName"] == "foxglove.JointStates"
        assert channels[joints_topic]["encoding"] == "json"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[topic]["id"]}
            for i, topic in enumerate((joints_topic, weight_topic, "/tf", "/library"), 1)]}))
        runner.on_outcome = view.pour_done  # as `learn --view` has it (the library)

        outcome: list[Any] = []
        failure: list[BaseException] = []

        def pour() -> None:
            try:
                outcome.append(runner.run("view-pour", params, 0.0, {}))
            except BaseException as exc:
                failure.append(exc)

        joints: list[tuple[int, dict[str, Any]]] = []
        grams: list[float] = []
        weights: list[dict[str, Any]] = []
        tf_frames = 0
        library: list[dict[str, Any]] = []
        pourer = threading.Thread(target=pour, name="test-view-pour")
        pourer.start()
        try:
            # until the pour came back and the library has it, with weights after it
            while pourer.is_alive() or not library or library[-1]["count"] < 1:
                msg = _recv(ws, deadline)
                if not isinstance(msg, bytes):
                    continue
                sub_id, log_time_ns, payload = _frame(msg)
                if sub_id == 1:
                    joints.append((log_time_ns, json.loads(payload)))
                elif sub_id == 2:
                    weights.append(json.loads(payload))
                    grams.append(weights[-1]["grams"])
                elif sub_id == 3:  # protobuf (the SDK's typed channel): the link names
                    tf_frames += b"left_gripper" in payload
                elif sub_id == 4:
                    library.append(json.loads(payload))
        finally:
            pourer.join(timeout=DEADLINE_S)
        assert not failure, failure
        result = outcome[0]
        assert result.ok, result.reason
        assert result.measured_g is not None
        assert result.measured_g > 10.0

        # the URDF's meshes, through the asset handler (ws-protocol fetchAsset: binary
        # reply opcode 0x04, u32 request id, u8 status 0 = success, ..., the bytes)
        ws.send(json.dumps({"op": "fetchAsset", "requestId": 7, "uri": MESH_URI}))
        while not isinstance(msg := _recv(ws, deadline), bytes) or msg[0] != 0x04:
            pass
        request_id, status = struct.unpack_from("<IB", msg, 1)
        assert (request_id, status) == (7, 0)
        assert len(msg) > 100_000  # the pedestal's DAE (MBs), not an error text

    pour_row = library[-1]["pours"][-1]
    assert pour_row["trial_id"] == "view-pour"
    assert pour_row["measured_g"] == pytest.approx(result.measured_g)
    assert [pour_row[n] for n in TILT_PARAM_NAMES] == pytest.approx(params)
    assert tf_frames > 0
    assert len(joints) > 10
    # every message is what its advertised schema says (what Foxglove reads them by)
    for topic, messages in ((joints_topic, [js for _, js in joints]),
                            (weight_topic, weights), ("/library", library)):
        schema = json.loads(channels[topic]["schema"])
        assert [bad for m in messages for bad in _conforms(m, schema)] == [], topic
    for log_time_ns, js in joints:
        assert [j["name"] for j in js["joints"]] == list(LEFT_ARM_JOINTS)
        assert all(np.isfinite(j["position"]) for j in js["joints"])
        # the frame's log time is the state's own stamp (the cell's time line)
        ts = js["timestamp"]
        assert log_time_ns == ts["sec"] * 1_000_000_000 + ts["nsec"]
    moved = np.ptp([[j["position"] for j in js["joints"]] for _, js in joints], axis=0)
    assert moved.max() > 0.1, f"the arm hardly moved in the view: {moved}"
    # grams rise during the pour: from the tared cup to about what the trial measured
    assert min(grams) < 0.2 * result.measured_g
    assert max(grams) > 0.8 * result.measured_g, (max(grams), result.measured_g)
    assert info["name"].startswith("baxter-pour")


_PROBE = r"""
import socket, sys
from baxter_pour.cli import build_parser
from baxter_pour.commands import common
args = build_parser().parse_args(["learn", "--target", "100", *sys.argv[2:]])
with common.runner(args, "learn") as runner:
    port = int(sys.argv[1])
    with socket.socket() as s:
        listening = s.connect_ex(("127.0.0.1", port)) == 0
    print("foxglove" in sys.modules, listening, runner.on_outcome is not None)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("view", [False, True])
def test_without_view_nothing_listens_and_foxglove_is_not_imported(view: bool) -> None:
    port = _free_port()
    extra = ["--view", f"127.0.0.1:{port}"] if view else []
    out = subprocess.run([sys.executable, "-c", _PROBE, str(port), *extra], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-3:] == [str(view)] * 3, out.stdout
    if view:
        assert f"ws://127.0.0.1:{port}" in out.stdout


def test_a_port_in_use_is_a_usage_error_naming_it() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        # the server fails before the view subscribes: a session that never opens will do
        session = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),)),
                              cell="sim", node="view-test")
        view = LiveView(session, "sim", ViewConfig(port=port))
        with pytest.raises(CommandError, match=f"--view 127.0.0.1:{port}: cannot listen"):
            view.start()
        view.close()


def test_a_view_off_loopback_is_warned(caplog: pytest.LogCaptureFixture) -> None:
    from baxter_pour.cli import build_parser

    args = build_parser().parse_args(["learn", "--target", "100", "--view", "0.0.0.0:9000"])
    with caplog.at_level(logging.WARNING, logger="baxter_pour.view"):
        config = view_config_from_args(args)
    assert config == ViewConfig(host="0.0.0.0", port=9000)
    assert "not on loopback" in caplog.text
    args = build_parser().parse_args(["learn", "--target", "100", "--view"])
    assert view_config_from_args(args) == ViewConfig()
    assert build_parser().parse_args(["learn", "--target", "100"]).view is None


_JSON_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool,
               "integer": int, "number": (int, float)}


def _conforms(value: Any, schema: dict[str, Any], where: str = "$") -> list[str]:
    """The places where ``value`` departs from ``schema`` (the JSON Schema subset the
    view's channels use: type, properties, required, items)."""
    kind = schema.get("type")
    if kind is not None and (not isinstance(value, _JSON_TYPES[kind])
                             or (kind in ("integer", "number") and isinstance(value, bool))):
        return [f"{where}: {value!r} is not {kind}"]
    bad = []
    if kind == "object":
        bad += [f"{where}.{k}: missing" for k in schema.get("required", []) if k not in value]
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                bad += _conforms(value[k], sub, f"{where}.{k}")
    if kind == "array" and "items" in schema:
        for i, item in enumerate(value):
            bad += _conforms(item, schema["items"], f"{where}[{i}]")
    return bad


def test_the_library_message_conforms_to_its_schema() -> None:
    from baxter_pour.view.channels import LIBRARY

    session = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),)),
                          cell="sim", node="view-test")
    view = LiveView(session, "sim")  # never started: the library is plain data
    assert _conforms(view.library(), dict(LIBRARY.schema)) == []
    view.add_pour("a", [1.0, 0.5, 1.0, 1.0, 0.5], 120.5, "ok", 1)
    view.add_pour("b", [1.0, 0.5, 1.0, 1.0, 0.5], None, "aborted", 2)
    view.add_pour("a", [1.1, 0.5, 1.0, 1.0, 0.5], 130.0, "ok", 3)  # replaces a
    msg = view.library()
    assert _conforms(msg, dict(LIBRARY.schema)) == []
    assert [(p["trial_id"], p.get("measured_g")) for p in msg["pours"]] == [
        ("b", None), ("a", 130.0)]
    assert msg["latest"]["trial_id"] == "a"
    assert _conforms({"count": 1.5}, dict(LIBRARY.schema))  # the checker can fail
