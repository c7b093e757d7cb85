"""Real Zenoh sessions on loopback: config, pub/sub with QoS, liveliness, auth + ACL
(arm commands, and tare requests, for controllers only)."""

from __future__ import annotations

import queue
from pathlib import Path

import pytest
import zenoh

from drivers.link import SessionError, keys
from drivers.link.messages import JointCommand, decode, encode
from drivers.link.session import (
    COMMAND_QOS,
    AccessControl,
    Credentials,
    LinkSession,
    SessionConfig,
    free_port,
    lab_profile,
    loopback_endpoint,
    wait_matching,
)
from drivers.resources import open_resources

CELL = "test"


def _cfg(listen: int, *connect: int) -> SessionConfig:
    return SessionConfig(
        listen=(loopback_endpoint(listen),), connect=tuple(loopback_endpoint(p) for p in connect)
    )


def test_default_config_is_loopback_peer_without_multicast() -> None:
    cfg = SessionConfig()
    z = cfg.to_zenoh()
    assert '"peer"' in z.get_json("mode")
    assert "127.0.0.1" in z.get_json("listen/endpoints")
    assert z.get_json("scouting/multicast/enabled") == "false"
    with pytest.raises(SessionError, match="not on loopback"):
        SessionConfig(listen=("tcp/0.0.0.0:7447",))
    with pytest.raises(SessionError, match="needs a usrpwd dictionary_file"):
        SessionConfig(access_control=AccessControl())


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: SessionConfig(listen=("tcp/0.0.0.0:7447",)), "'tcp/0.0.0.0:7447' is not on"),
        (lambda: SessionConfig(connect=("tcp/192.168.1.5:7447",)), "192.168.1.5"),
        (lambda: SessionConfig(listen=("tcp/[::]:7447",)), "'tcp/[::]:7447' is not on"),
        (lambda: SessionConfig(multicast_scouting=True), "multicast scouting"),
        (lambda: SessionConfig(listen=()), "listen on every interface"),
        # the effective config counts: ``extra`` cannot sneak past the profile
        (lambda: SessionConfig(extra={"scouting/multicast/enabled": True}).to_zenoh(),
         "multicast scouting"),
        (lambda: SessionConfig(extra={"listen/endpoints": ["tcp/0.0.0.0:7447"]}).to_zenoh(),
         "'tcp/0.0.0.0:7447' is not on"),
    ],
)
def test_the_default_profile_refuses_what_leaves_the_host(make: object, needle: str) -> None:
    with pytest.raises(SessionError) as info:
        make()  # type: ignore[operator]
    assert needle in str(info.value)


def test_only_an_explicit_choice_allows_other_hosts() -> None:
    cfg = SessionConfig(listen=("tcp/0.0.0.0:7447",), loopback_only=False)
    assert "0.0.0.0" in cfg.to_zenoh().get_json("listen/endpoints")
    assert SessionConfig(mode="client", listen=()).listen == ()  # a client listens nowhere


def test_session_is_tracked_and_closed() -> None:
    s = LinkSession(_cfg(free_port()), cell=CELL, node="n1")
    assert not open_resources()  # no side effect in the constructor
    with s:
        assert any(r.kind == "zenoh-session" for r in open_resources())
    assert not s.is_open
    assert not open_resources()
    with pytest.raises(SessionError, match="not open"):
        _ = s.raw


def test_commands_flow_between_two_sessions_with_command_qos() -> None:
    port = free_port()
    got: queue.Queue[zenoh.Sample] = queue.Queue()
    key = keys.arm_command(CELL, "left")
    with LinkSession(_cfg(port), cell=CELL, node="arm") as arm, LinkSession(
        _cfg(free_port(), port), cell=CELL, node="controller"
    ) as ctrl:
        arm.subscribe(key, got.put)
        pub = ctrl.publisher(key, COMMAND_QOS)
        assert wait_matching(pub, 5.0)
        cmd = JointCommand(1, 2, ["left_s0"], [0.25])
        pub.put(encode(cmd))
        sample = got.get(timeout=5.0)
        assert decode(sample.payload.to_bytes(), JointCommand) == cmd
        assert sample.priority == zenoh.Priority.REAL_TIME
        assert sample.congestion_control == zenoh.CongestionControl.DROP
        assert sample.express


def test_liveliness_lists_nodes_and_reports_a_vanished_one() -> None:
    port = free_port()
    events: queue.Queue[tuple[str, bool]] = queue.Queue()
    with LinkSession(_cfg(port), cell=CELL, node="arm") as arm:
        arm.watch_liveliness(keys.alive(CELL, "controller"), lambda k, a: events.put((k, a)))
        ctrl = LinkSession(_cfg(free_port(), port), cell=CELL, node="controller").open()
        try:
            assert events.get(timeout=5.0) == ("pour/test/alive/controller", True)
            assert arm.live_nodes(CELL) == ["arm", "controller"]
        finally:
            ctrl.close()
        assert events.get(timeout=5.0) == ("pour/test/alive/controller", False)
        assert arm.live_nodes(CELL) == ["arm"]


@pytest.fixture
def dictionary(tmp_path: Path) -> Path:
    path = tmp_path / "zenoh-users.txt"
    path.write_text("controller:ctrl-pw\narm:arm-pw\nobserver:obs-pw\n")
    return path


def _lab(port: int, user: str, pw: str, dictionary: Path, *connect: int) -> SessionConfig:
    """The arm (no ``connect``) enforces the ACL; the others connect with credentials."""
    enforce = not connect
    return lab_profile(
        listen=(loopback_endpoint(port),),
        connect=tuple(loopback_endpoint(p) for p in connect),
        credentials=Credentials(user, pw),
        dictionary_file=dictionary if enforce else None,
        access_control=AccessControl(controller_users=("controller",),
                                     node_users=("arm", "observer")) if enforce else None,
    )


def test_only_the_controller_identity_can_command_the_arm(dictionary: Path) -> None:
    port = free_port()
    key = keys.arm_command(CELL, "left")
    got: queue.Queue[bytes] = queue.Queue()

    def on_command(sample: zenoh.Sample) -> None:
        got.put(bytes(sample.payload.to_bytes()))

    alive: queue.Queue[tuple[str, bool]] = queue.Queue()
    with LinkSession(_lab(port, "arm", "arm-pw", dictionary), cell=CELL, node="arm") as arm:
        arm.subscribe(key, on_command)
        arm.watch_liveliness(keys.alive_all(CELL), lambda k, a: alive.put((k, a)))
        # No credentials at all: the arm refuses the connection.
        anon = LinkSession(_cfg(free_port(), port), cell=CELL, node="anon").open()
        # Valid credentials, but not the controller's identity: connected, denied commands.
        obs = LinkSession(
            _lab(free_port(), "observer", "obs-pw", dictionary, port), cell=CELL, node="observer"
        ).open()
        # Wrong password for the controller's name: refused too.
        fake = LinkSession(
            _lab(free_port(), "controller", "guess", dictionary, port), cell=CELL, node="fake"
        ).open()
        ctrl = LinkSession(
            _lab(free_port(), "controller", "ctrl-pw", dictionary, port), cell=CELL,
            node="controller",
        ).open()
        try:
            assert str(anon.raw.zid()) not in {str(z) for z in arm.raw.info.peers_zid()}
            assert str(fake.raw.zid()) not in {str(z) for z in arm.raw.info.peers_zid()}
            seen = set()
            while not {"controller", "observer"} <= seen:
                seen.add(keys.node_of_alive(alive.get(timeout=5.0)[0]))
            assert arm.live_nodes(CELL) == ["arm", "controller", "observer"]
            for who in (anon, obs, fake):
                who.raw.put(key, who.node.encode())
            # The controller's put goes last on its own connection; once it is in, the
            # others' (sent first) would have been delivered already had they been allowed.
            ctrl_pub = ctrl.publisher(key, COMMAND_QOS)
            assert wait_matching(ctrl_pub, 5.0)
            ctrl_pub.put(b"controller")
            assert got.get(timeout=5.0) == b"controller"
            # a sentinel from the observer on an allowed key proves its link is up
            sentinel: queue.Queue[bytes] = queue.Queue()
            arm.subscribe(keys.scale_weight(CELL), lambda s: sentinel.put(s.payload.to_bytes()))
            obs_pub = obs.publisher(keys.scale_weight(CELL))
            assert wait_matching(obs_pub, 5.0)
            obs.raw.put(key, b"observer-again", priority=zenoh.Priority.INTERACTIVE_HIGH,
                        express=True)
            obs_pub.put(b"weight")
            assert sentinel.get(timeout=5.0) == b"weight"
            assert got.empty(), f"arm accepted a command from {got.get_nowait()!r}"
        finally:
            for s in (ctrl, fake, obs, anon):
                s.close()


def test_the_lab_acl_gives_the_tare_to_controllers_only(dictionary: Path) -> None:
    port, cell = free_port(), CELL
    asked: queue.Queue[tuple[str, bytes]] = queue.Queue()

    def answer(query: zenoh.Query) -> None:
        payload = query.payload
        asked.put((str(query.key_expr), bytes(payload.to_bytes()) if payload else b""))
        query.reply(query.key_expr, b"yes")

    tare = keys.scale_tare(cell)
    with LinkSession(_lab(port, "arm", "arm-pw", dictionary), cell=cell, node="arm") as srv:
        srv.queryable(tare, answer)
        srv.queryable(keys.trial(cell), answer)
        obs = LinkSession(_lab(free_port(), "observer", "obs-pw", dictionary, port),
                          cell=cell, node="observer").open()
        ctrl = LinkSession(_lab(free_port(), "controller", "ctrl-pw", dictionary, port),
                           cell=cell, node="controller").open()
        try:
            # The observer's link is up and it may query what nodes may query...
            assert _query_retrying(obs, keys.trial(cell), b"observer") == b"yes"
            # ...but not the tare: the cell never sees the query.
            with pytest.raises(SessionError, match="no reply"):
                obs.query(tare, b"observer", timeout_s=1.0)
            assert _query_retrying(ctrl, tare, b"controller") == b"yes"
            seen = [asked.get_nowait() for _ in range(asked.qsize())]
            assert (tare, b"controller") in seen
            assert (tare, b"observer") not in seen, seen
        finally:
            ctrl.close()
            obs.close()


def _query_retrying(session: LinkSession, key: str, payload: bytes,
                    attempts: int = 10) -> bytes:
    """A query's reply, asked again while the freshly opened link comes up."""
    for _ in range(attempts - 1):
        try:
            return session.query(key, payload, timeout_s=1.0)
        except SessionError:
            continue
    return session.query(key, payload, timeout_s=1.0)
