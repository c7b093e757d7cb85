"""``baxter-pour router`` and ``--router``: a Zenoh router as its own process, cells and
clients in client mode reaching each other through it (info, trials, liveliness), two
sites' routers connected, a port in use, and the lab profile (usrpwd + access control)
enforced at the router.

Routers run as real subprocesses (``python -m baxter_pour router``), waited on through
the line they print once they listen; the cells are in-process (a SimCell and a
CellController on a client-mode session) except for one ``cell --sim --router``
process, the way the fleet starts them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import select
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from baxter_pour import options
from baxter_pour.cell import CellController, SimCell
from baxter_pour.cell.client import request_trial, wait_for_info
from baxter_pour.cli import main
from baxter_pour.errors import CommandError
from drivers import resources
from drivers.link import SessionError, keys
from drivers.link.messages import TrialRequest
from drivers.link.session import (
    COMMAND_QOS,
    AccessControl,
    Credentials,
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
    open_router,
    wait_matching,
)

ROOT = Path(__file__).resolve().parents[1]
#: A pour of about 400 g in the default cell.
_TILT = [1.88, 0.97, 0.34, 1.77, 0.98]
#: Seconds a subprocess may take to print its line (imports; mujoco for a cell).
_STARTUP_S = 60.0
_USERS = {"controller": "ctrl-pw", "node": "node-pw"}


def _wait_line(proc: subprocess.Popen[bytes], prefix: str, timeout_s: float,
               err_path: Path) -> str:
    """The first stdout line of ``proc`` that starts with ``prefix``, waited on (select on
    the pipe) up to ``timeout_s``; fails with the process's stderr if it exits first."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout_s
    while True:
        for line in buf.split(b"\n")[:-1]:
            if line.decode().startswith(prefix):
                return line.decode()
        left = deadline - time.monotonic()
        if left <= 0:
            pytest.fail(f"no line {prefix!r} within {timeout_s} s; got {buf!r}")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                proc.wait(timeout=10.0)
                pytest.fail(f"exited ({proc.returncode}) before printing {prefix!r}: "
                            f"{err_path.read_text()}")
            buf += chunk


def _stop(proc: subprocess.Popen[bytes]) -> int:
    """SIGTERM, then SIGKILL after 15 s; the exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
    return proc.returncode


@contextlib.contextmanager
def _process(argv: list[str], prefix: str, tmp_path: Path) -> Iterator[
        tuple[subprocess.Popen[bytes], str]]:
    """``python -m baxter_pour *argv`` until it printed ``prefix``; stopped on exit."""
    err_path = tmp_path / f"{argv[0]}-{uuid.uuid4().hex[:8]}.stderr"
    with err_path.open("wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "baxter_pour", *argv], cwd=ROOT,
                                env=dict(os.environ), stdout=subprocess.PIPE, stderr=err)
    try:
        yield proc, _wait_line(proc, prefix, _STARTUP_S, err_path)
    finally:
        _stop(proc)


@contextlib.contextmanager
def _router(tmp_path: Path, *extra: str, port: int | None = None) -> Iterator[
        tuple[subprocess.Popen[bytes], str]]:
    """A ``baxter-pour router`` process on a free loopback port: (process, endpoint)."""
    ep = loopback_endpoint(port or free_port())
    with _process(["router", "--listen", ep, *extra], "router listening on",
                  tmp_path) as (proc, line):
        assert line == f"router listening on {ep}"
        yield proc, ep


def _client(*routers: str, user: str | None = None, password: str | None = None
            ) -> SessionConfig:
    creds = Credentials(user, password or _USERS[user]) if user else None
    return SessionConfig(mode="client", listen=(), connect=routers, credentials=creds)


@contextlib.contextmanager
def _cell(config: SessionConfig, name: str) -> Iterator[SimCell]:
    """A simulated cell served through ``config``'s session (its controller node)."""
    with LinkSession(config, cell=name, node="controller") as session, \
            SimCell(name, session=session) as sim, CellController(sim, session):
        yield sim


def _ns(**kw: object) -> argparse.Namespace:
    base: dict[str, object] = {"listen": None, "connect": None, "router": None,
                               "zenoh_config": None}
    base.update(kw)
    return argparse.Namespace(**base)


# -- the options (no session opened) ---------------------------------------------------

def test_router_option_makes_every_node_a_client_listening_on_nothing() -> None:
    ep = options.ROUTER_EXAMPLE
    parser = options.Parser()
    options.add_client_session_arguments(parser)
    args = parser.parse_args(["--router", ep, "--router", "tcp/127.0.0.1:7450"])
    for cfg in (options.client_session_config(args),
                options.server_session_config(args, options.DEFAULT_CELL_PORT)):
        assert (cfg.mode, cfg.listen, cfg.connect) == ("client", (),
                                                       (ep, "tcp/127.0.0.1:7450"))
    with pytest.raises(CommandError, match=r"--listen tcp/127\.0\.0\.1:1 with --router"):
        options.client_session_config(_ns(router=[ep], listen=["tcp/127.0.0.1:1"]))
    with pytest.raises(CommandError, match=r"--connect tcp/127\.0\.0\.1:1 with --router"):
        options.client_session_config(_ns(router=[ep], connect=["tcp/127.0.0.1:1"]))
    with pytest.raises(CommandError, match=r"--router tcp/10\.0\.0\.5:7447 is not on this host"):
        options.client_session_config(_ns(router=["tcp/10.0.0.5:7447"]))


def test_a_zenoh_config_in_client_mode_is_followed_and_a_contradiction_refused(
        tmp_path: Path) -> None:
    client = tmp_path / "client.json5"
    client.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7451"] } }')
    cfg = options.server_session_config(_ns(zenoh_config=client), options.DEFAULT_CELL_PORT)
    assert (cfg.mode, cfg.listen, cfg.connect) == ("client", (), ("tcp/127.0.0.1:7451",))
    assert cfg.to_zenoh().get_json("listen/endpoints") == "[]"
    cfg = options.client_session_config(_ns(zenoh_config=client, router=["tcp/127.0.0.1:9"]))
    assert cfg.connect == ("tcp/127.0.0.1:9",)  # --router's endpoints win
    with pytest.raises(CommandError, match="listens on nothing"):
        options.client_session_config(_ns(zenoh_config=client, listen=["tcp/127.0.0.1:1"]))
    peer = tmp_path / "peer.json5"
    peer.write_text('{ mode: "peer" }')
    with pytest.raises(CommandError, match=r"sets mode 'peer'.*drop --router"):
        options.client_session_config(_ns(zenoh_config=peer, router=["tcp/127.0.0.1:9"]))
    with pytest.raises(CommandError, match="sets mode 'peer' but this node runs as 'router'"):
        options.router_session_config(_ns(zenoh_config=peer))


def test_the_router_session_listens_on_loopback_unless_its_file_authenticates(
        tmp_path: Path) -> None:
    cfg = options.router_session_config(_ns())
    assert (cfg.mode, cfg.listen, cfg.connect) == ("router", (options.ROUTER_EXAMPLE,), ())
    with pytest.raises(CommandError, match=r"--listen tcp/0\.0\.0\.0:7447 is not on this host"):
        options.router_session_config(_ns(listen=["tcp/0.0.0.0:7447"]))
    users = tmp_path / "users.txt"
    users.write_text("controller:ctrl-pw\n")
    lab = tmp_path / "lab.json5"
    lab.write_text(json.dumps({"transport": {"auth": {"usrpwd": {
        "dictionary_file": str(users)}}}}))
    cfg = options.router_session_config(_ns(listen=["tcp/0.0.0.0:7447"], zenoh_config=lab))
    assert cfg.listen == ("tcp/0.0.0.0:7447",)
    assert not cfg.loopback_only


def test_a_node_with_its_own_access_control_is_refused_behind_a_router(
        tmp_path: Path) -> None:
    own = SessionConfig(access_control=AccessControl(), dictionary_file=Path("users.txt"))
    with pytest.raises(CommandError, match="the router enforces it"):
        options.route(own, _ns(router=[options.ROUTER_EXAMPLE]))
    in_file = tmp_path / "acl.json5"
    in_file.write_text('{ access_control: { enabled: true, default_permission: "deny" } }')
    with pytest.raises(CommandError, match="the router enforces it"):
        options.route(SessionConfig(zenoh_config=in_file),
                      _ns(router=[options.ROUTER_EXAMPLE]))
    plain = SessionConfig()
    assert options.route(plain, _ns()) is plain
    assert options.route(plain, _ns(router=[options.ROUTER_EXAMPLE])).mode == "client"


def test_open_router_is_tracked_audited_and_only_a_router() -> None:
    ep = loopback_endpoint(free_port())
    with pytest.raises(SessionError, match="needs mode 'router', not 'peer'"), \
            open_router(SessionConfig(listen=(ep,))):
        pass
    audited = len(resources.opened())
    with open_router(SessionConfig(mode="router", listen=(ep,)), name="here"):
        assert resources.OpenResource("zenoh-session", "router/here") in (
            resources.open_resources())
    assert resources.OpenResource("zenoh-session", "router/here") not in (
        resources.open_resources())
    (record,) = resources.opened()[audited:]
    assert record.settings["mode"] == "router"
    assert record.settings["listen/endpoints"] == [ep]
    assert record.settings["scouting/multicast/enabled"] is False


# -- through a router process ----------------------------------------------------------

def test_info_trial_and_liveliness_go_through_the_router(tmp_path: Path) -> None:
    cell = "rt-cell"
    seen: queue.Queue[tuple[str, bool]] = queue.Queue()
    with _router(tmp_path) as (proc, ep), \
            LinkSession(_client(ep), cell=cell, node="probe") as probe:
        probe.watch_liveliness(keys.alive(cell, "controller"), lambda k, a: seen.put((k, a)))
        with _cell(_client(ep), cell):
            assert seen.get(timeout=10.0) == (keys.alive(cell, "controller"), True)
            info = wait_for_info(probe, cell, timeout_s=10.0)
            assert (info.name, info.simulated, info.state, info.pid) == (
                cell, True, "idle", os.getpid())
            result = request_trial(probe, cell, TrialRequest(
                trial_id="rt-1", tilt=_TILT, target_g=0.0), timeout_s=120.0)
            assert result.status == "ok", result.detail
            assert result.measured_g > 50.0
            assert result.started_wall_ns > 0
        assert seen.get(timeout=10.0) == (keys.alive(cell, "controller"), False)
        assert _stop(proc) == 0  # SIGTERM: a clean exit


def test_two_sites_routers_connected_carry_a_cell_on_one_to_a_client_on_the_other(
        tmp_path: Path) -> None:
    cell = "rt-site-a"
    with _router(tmp_path) as (_, site_a), \
            _router(tmp_path, "--connect", site_a) as (_, site_b), \
            _cell(_client(site_a), cell), \
            LinkSession(_client(site_b), cell=cell, node="probe") as probe:
        info = wait_for_info(probe, cell, timeout_s=15.0)
        assert info.name == cell
        assert probe.live_nodes(cell, timeout_s=2.0) == ["controller", "probe"]


def test_a_router_port_in_use_exits_2_in_one_line(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with _router(tmp_path) as (_, ep):
        port = int(ep.rsplit(":", 1)[1])
        assert main(["router", "--listen", ep]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"baxter-pour router: error: port {port} on 127.0.0.1 is in use "
                   "(another router?): pass --listen tcp/127.0.0.1:PORT"]


def test_cell_sim_serves_through_the_router_as_a_process(tmp_path: Path) -> None:
    cell = "rt-proc"
    with _router(tmp_path) as (_, ep), \
            _process(["cell", "--sim", "--cell", cell, "--router", ep, "--no-record"],
                     f"cell {cell} (simulated) serving", tmp_path) as (cell_proc, line), \
            LinkSession(_client(ep), cell=cell, node="probe") as probe:
        assert line == f"cell {cell} (simulated) serving pour/{cell}/trial on router {ep}"
        info = wait_for_info(probe, cell, timeout_s=15.0)
        assert info.pid == cell_proc.pid
        assert _stop(cell_proc) == 0


def test_a_client_without_a_router_fails_to_open_naming_the_endpoint() -> None:
    ep = loopback_endpoint(free_port())
    with pytest.raises(SessionError, match=f"no Zenoh router accepted it at {ep}"):
        LinkSession(_client(ep), cell="rt-none", node="probe").open()


# -- the lab profile at the router -----------------------------------------------------

@pytest.fixture
def lab_router_config(tmp_path: Path) -> Path:
    """The router's Zenoh config (JSON5): a usrpwd dictionary and the lab's access
    control, ``controller`` a controller user, ``node`` a node user."""
    users = tmp_path / "zenoh-users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in _USERS.items()))
    acl = AccessControl(controller_users=("controller",), node_users=("node",)).to_json()
    path = tmp_path / "router.json5"
    path.write_text("// the lab router: who may connect, and what each may do\n" + json.dumps(
        {"transport": {"auth": {"usrpwd": {"dictionary_file": str(users)}}},
         "access_control": acl}, indent=2))
    return path


def test_the_router_admits_only_its_users(tmp_path: Path, lab_router_config: Path) -> None:
    cell = "rt-lab"
    with _router(tmp_path, "--zenoh-config", str(lab_router_config)) as (_, ep), \
            _cell(_client(ep, user="controller"), cell):
        with LinkSession(_client(ep, user="node"), cell=cell, node="probe") as probe:
            info = wait_for_info(probe, cell, timeout_s=10.0)
            assert info.name == cell
        for user, password in (("node", "guess"), ("controller", "guess"), (None, None)):
            with pytest.raises(SessionError, match="no Zenoh router accepted it"):
                LinkSession(_client(ep, user=user, password=password), cell=cell,
                            node="intruder").open()


def test_the_router_lets_only_the_controller_identity_command_the_arm(
        tmp_path: Path, lab_router_config: Path) -> None:
    cell = "rt-acl"
    command, state = keys.arm_command(cell, "left"), keys.arm_state(cell, "left")
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    with _router(tmp_path, "--zenoh-config", str(lab_router_config)) as (_, ep), \
            LinkSession(_client(ep, user="controller"), cell=cell, node="arm") as arm:
        for key in (keys.arm_command_all(cell), state):
            arm.subscribe(key, lambda s: got.put((str(s.key_expr), s.payload.to_bytes())))
        with LinkSession(_client(ep, user="node"), cell=cell, node="observer") as obs:
            # Same session, same priority: the state is delivered after the command would
            # have been, so its arrival proves the command was dropped, not late.
            cmd_pub, state_pub = (obs.publisher(k, COMMAND_QOS) for k in (command, state))
            assert wait_matching(state_pub, 10.0)
            cmd_pub.put(b"observer command")
            state_pub.put(b"observer state")
            assert got.get(timeout=10.0) == (state, b"observer state")
        with LinkSession(_client(ep, user="controller"), cell=cell, node="ctl") as ctl:
            pub = ctl.publisher(command, COMMAND_QOS)
            assert wait_matching(pub, 10.0)
            pub.put(b"controller command")
            assert got.get(timeout=10.0) == (command, b"controller command")
        assert got.empty()
