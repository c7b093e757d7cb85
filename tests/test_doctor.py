"""``baxter-pour doctor`` against the fake Baxter (drivers/baxter/fake.py, behind its fake
bridge) and an emulated transmitter on python-can's virtual bus, in process (the virtual
bus is per process): all checks pass against a healthy robot, and each injected fault
makes exactly its one check fail, with a non-zero exit status."""

from __future__ import annotations

import contextlib
import json
import re
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from baxter_pour.cli import main
from baxter_pour.errors import ExitCode
from drivers.baxter.fake import FakeBaxter
from drivers.link import keys
from drivers.link.messages import TurntableState, encode
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from drivers.scale.eds import TRANSMITTER_EDS
from drivers.scale.emulator import EmulatedTransmitter, TransmitterConfig
from trajectories.cell import CellGeometry

CELL = "lab1"
NAMESPACE = "baxter"


def _toml(tmp_path: Path, baxter_port: int, channel: str, baxter: str = "",
          turntable: str = "") -> Path:
    path = tmp_path / "lab1.toml"
    path.write_text(f"""name = "{CELL}"
[zenoh]
connect = ["{loopback_endpoint(baxter_port)}"]
listen = ["{loopback_endpoint(free_port())}"]
[baxter]
namespace = "{NAMESPACE}"
{baxter}
[scale]
interface = "virtual"
channel = "{channel}"
node_id = 1
period_s = 0.02
{turntable}
""")
    return path


def _transmitter(**overrides: Any) -> EmulatedTransmitter:
    """An emulated transmitter at 50 Hz with a steady load, on a virtual channel of its
    own, ticking in real time."""
    channel = f"doctor-{uuid.uuid4().hex[:8]}"
    device = EmulatedTransmitter(TransmitterConfig.exact(
        can_channel=channel, rate_hz=50.0, **overrides), real_time=True)
    device.set_load(212.0, stable=True)
    return device


@pytest.fixture
def device() -> Iterator[EmulatedTransmitter]:
    with _transmitter() as d:
        yield d


@pytest.fixture
def scale(device: EmulatedTransmitter) -> str:
    """The emulated transmitter's virtual channel."""
    return device.config.can_channel


@pytest.fixture
def turntable() -> Iterator[Callable[..., None]]:
    """Call with a port (and a speed, rad/s: default the geometry's; an age, s: how old
    each state's stamp is when sent) to publish pour/lab1/turntable/state at 100 Hz into
    it (``listen``: listening on the port instead, where no fake Baxter does)."""
    stop = threading.Event()
    threads: list[threading.Thread] = []

    def start(port: int, speed: float = CellGeometry().turntable_speed_rad_s,
              age_s: float = 0.0, listen: bool = False) -> None:
        config = (SessionConfig(listen=(loopback_endpoint(port),)) if listen else
                  SessionConfig(listen=(loopback_endpoint(free_port()),),
                                connect=(loopback_endpoint(port),)))
        ready = threading.Event()

        def run() -> None:
            with LinkSession(config, cell=CELL, node="turntable") as s:
                ready.set()
                pub = s.publisher(keys.turntable_state(CELL))
                k = 0
                while not stop.wait(0.01):  # the publisher's own pace, not a sync
                    k += 1
                    pub.put(encode(TurntableState(
                        seq=k, stamp_ns=time.time_ns() - round(age_s * 1e9),
                        angle_rad=0.01 * k % 3.0, speed_rad_s=speed)))

        t = threading.Thread(target=run, name="test-turntable")
        t.start()
        threads.append(t)
        if listen:  # the doctor connects to it: listening before the doctor starts
            assert ready.wait(10.0)

    yield start
    stop.set()
    for t in threads:
        t.join()


def _doctor(toml: Path, *extra: str, capsys: pytest.CaptureFixture[str]
            ) -> tuple[int, str, dict[str, str]]:
    code = main(["doctor", "--robot", str(toml), "--timeout", "5", "--window", "0.5", *extra])
    out = capsys.readouterr().out
    rows = dict(re.findall(r"^(\w+)\s+(pass|FAIL|warn|skip)\s", out, flags=re.M))
    return code, out, rows


def _as_is(fake: FakeBaxter) -> None:
    """No fault: the fake as it starts."""


@pytest.mark.slow
def test_a_healthy_robot_passes_every_check_and_the_tiny_move(
        tmp_path: Path, scale: str, turntable: Callable[..., None],
        capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    home = CellGeometry().home_q_rad
    with FakeBaxter(port, namespace=NAMESPACE, home_rad=home, enabled=True) as fake:
        turntable(port)
        out_json = tmp_path / "out" / "doctor.json"
        code, out, rows = _doctor(_toml(tmp_path, port, scale), "--move", "--tare", "--yes",
                                  "--json", str(out_json), capsys=capsys)
        moved = [c for c in fake.commands if c.names]
    assert code == ExitCode.OK, out
    assert rows == dict.fromkeys(("bridge", "rsdk", "robot", "joint_states", "clock", "move",
                                  "scale", "scale_nmt", "scale_frames", "scale_mapping",
                                  "scale_tare", "turntable"), "pass"), out
    assert "namespaced bridge" in out
    assert "RSDK 1.2" in out
    assert "device type 0x00040191 (CiA 401)" in out
    assert "pre-operational" in out or "operational" in out
    assert "12 passed, 0 failed" in out
    # The move went out and back through the real driver.
    assert moved, "no JointCommand reached the robot"
    w2 = list(moved[0].names).index("left_w2")
    peak = max(abs(c.command[w2] - home[6]) for c in moved)
    assert peak == pytest.approx(0.05, abs=1e-3)
    assert fake.enabled  # the doctor never disables
    report = json.loads(out_json.read_text())
    assert report["ok"] is True
    assert [c["name"] for c in report["checks"]][:2] == ["bridge", "rsdk"]
    assert {c["status"] for c in report["checks"]} == {"pass"}


def test_an_rsdk_1_1_robot_is_recognised_by_its_md5(
        tmp_path: Path, scale: str, turntable: Callable[..., None],
        capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()
    with FakeBaxter(port, namespace=NAMESPACE, rsdk="1.1", enabled=True):
        turntable(port)
        code, out, rows = _doctor(_toml(tmp_path, port, scale), capsys=capsys)
    assert rows["rsdk"] == "pass", out
    assert "RSDK 1.0/1.1" in out
    assert rows["robot"] == "pass", out  # no `ready` in 1.1: enabled is enough
    assert rows["turntable"] == "pass"  # (no turntable node: FAIL, see FAULTS)
    assert rows["move"] == "skip"
    assert rows["scale_tare"] == "skip"  # not asked: the doctor leaves the tare alone
    assert code == ExitCode.OK, out


class _SkewedBaxter(FakeBaxter):
    """A robot whose clock is 2 s behind this host's."""

    def _header(self, seq: int) -> Any:
        h = super()._header(seq)
        ts = self._types.types
        return ts["std_msgs/msg/Header"](seq=h.seq, frame_id=h.frame_id, stamp=ts[
            "builtin_interfaces/msg/Time"](sec=h.stamp.sec - 2, nanosec=h.stamp.nanosec))


@dataclass(frozen=True)
class Fault:
    """One injected fault: the fake (class, options, what to do to it), the TOML's
    ``[baxter]`` lines, the one check that must fail, its reason, the exit status."""

    check: str
    reason: str
    exit_code: ExitCode = ExitCode.FAILED
    options: dict[str, Any] = field(default_factory=lambda: {"enabled": True})
    inject: Callable[[FakeBaxter], object] = _as_is
    baxter: str = ""
    cls: type[FakeBaxter] = FakeBaxter
    bridge: bool = True
    scale: bool = True
    turntable_speed_rad_s: float | None = None
    turntable: bool = True
    turntable_age_s: float = 0.0
    turntable_toml: str = ""
    #: The emulated transmitter's settings (another device) and what to do to it.
    transmitter: Callable[[Path], dict[str, Any]] | None = None
    device: Callable[[EmulatedTransmitter], object] = lambda d: None
    extra: tuple[str, ...] = ()


def _other_device_type_eds(tmp: Path) -> Path:
    """The transmitter's EDS with another device type (a CiA 402 drive's 0x00020192)."""
    path = tmp / "other-device.eds"
    path.write_text(TRANSMITTER_EDS.read_text().replace("DefaultValue=0x00040191",
                                                        "DefaultValue=0x00020192"))
    return path


def _no_error_control(d: EmulatedTransmitter) -> None:
    d.node_guarding = False


def _broken_wire(d: EmulatedTransmitter) -> None:
    d.invalid = True


def _drops_commands(d: EmulatedTransmitter) -> None:
    d.drop_commands = True


FAULTS = {
    "no bridge": Fault("bridge", r"no zenoh-bridge-ros1 discovery beacon", ExitCode.UNREACHABLE,
                       bridge=False),
    "other format": Fault("bridge", r"legacy",
                          options={"bridge_format": "legacy", "enabled": True},
                          baxter='bridge_format = "namespaced"'),
    "other robot": Fault("bridge", r"no zenoh-bridge-ros1 of namespace 'baxter' answers",
                         options={"namespace": "robot2", "enabled": True}),
    "RSDK unknown": Fault("rsdk", r"the robot uses md5 0123456789abcdef0123456789abcdef for "
                                  r"baxter_core_msgs/AssemblyState",
                          options={"enabled": True, "md5_override": {
                              "baxter_core_msgs/AssemblyState":
                                  "0123456789abcdef0123456789abcdef"}}),
    "topics not bridged": Fault("rsdk", r"does not bridge \['robot/limb/left/joint_command'",
                                options={"limb": "right", "enabled": True}),
    "e-stop": Fault("robot", r"e-stop pressed", inject=FakeBaxter.press_estop),
    "disabled": Fault("robot", r"disabled", options={}),
    "not ready": Fault("robot", r"not ready", inject=lambda fake: fake.set_ready(False)),
    "low joint_states rate": Fault("joint_states",
                                   r"robot/joint_states at \d+\.\d Hz \(< 50 Hz\)",
                                   options={"rate_hz": 10.0, "enabled": True}),
    "clock skew": Fault("clock", r"stamps are \+2\d{3}\.\d ms from this host", cls=_SkewedBaxter),
    "no scale": Fault("scale", r"node 1 does not answer", scale=False),
    "scale of another type": Fault(
        "scale", r"node 1 is device type 0x00020192, its EDS baxter-pour-transmitter.eds "
                 r"says 0x00040191",
        transmitter=lambda tmp: {"eds": _other_device_type_eds(tmp)}),
    "scale without error control": Fault("scale_nmt", r"no heartbeat in 0\.5 s and no "
                                                      r"answer to node guarding",
                                         device=_no_error_control),
    "scale broken wire": Fault("scale_frames", r"scale invalid", device=_broken_wire),
    "scale drops the tare": Fault("scale_tare", r"the tare failed", device=_drops_commands,
                                  extra=("--tare", "--yes", "--timeout", "2")),
    "turntable speed": Fault("turntable", r"turning at 1\.000 rad/s, the geometry says",
                             turntable_speed_rad_s=1.0),
    # The robot cell refuses every pour without a current turntable state.
    "no turntable": Fault("turntable", r"the robot cell refuses every pour", turntable=False),
    "stale turntable": Fault("turntable", r"s old on arrival", turntable_age_s=1.0),
    "no drive": Fault("turntable", r"node 5: no SDO answer",
                      turntable_toml='[turntable]\ninterface = "virtual"\n'
                                     'channel = "no-drive-here"'),
}


@pytest.mark.slow
@pytest.mark.parametrize("fault", list(FAULTS))
def test_each_fault_fails_its_one_check(fault: str, tmp_path: Path, scale: str,
                                        device: EmulatedTransmitter,
                                        turntable: Callable[..., None],
                                        capsys: pytest.CaptureFixture[str]) -> None:
    f = FAULTS[fault]
    port = free_port()
    with contextlib.ExitStack() as stack:
        if f.transmitter is not None:
            other = _transmitter(**f.transmitter(tmp_path))
            scale = stack.enter_context(other).config.can_channel
        f.device(device)
        channel = scale if f.scale else f"nothing-{uuid.uuid4().hex[:8]}"
        toml = _toml(tmp_path, port, channel, f.baxter, f.turntable_toml)
        if not f.bridge:
            turntable(port, listen=True)
            code, out, rows = _doctor(toml, "--timeout", "1", *f.extra, capsys=capsys)
        else:
            with f.cls(port, **{"namespace": NAMESPACE, **f.options}) as fake:
                f.inject(fake)
                if f.turntable:
                    turntable(port, f.turntable_speed_rad_s
                              or CellGeometry().turntable_speed_rad_s, f.turntable_age_s)
                code, out, rows = _doctor(toml, *f.extra, capsys=capsys)
    failed = [name for name, status in rows.items() if status == "FAIL"]
    assert failed == [f.check], out
    assert re.search(rf"^{f.check}\s+FAIL\s+.*{f.reason}", out, flags=re.M), out
    assert re.search(rf"^  {f.check}: \S", out, flags=re.M), "no fix printed"
    assert code == f.exit_code, out


def test_a_missing_toml_is_a_usage_error(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["doctor", "--robot", str(tmp_path / "lab1.toml")])
    assert code == ExitCode.USAGE
    assert "lab1.toml" in capsys.readouterr().err


def test_a_configured_drive_is_watched_and_reported(
        tmp_path: Path, scale: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A [turntable] drive (the emulated one) and its node: the check passes naming the
    drive's NMT state and TPDO rate; the doctor only watches (no NMT start of its own)."""
    from drivers.link.session import LinkSession as Session
    from drivers.turntable.emulator import DriveModel, EmulatedDrive
    from drivers.turntable.node import TurntableConfig, TurntableNode

    port, channel = free_port(), f"doctor-drive-{uuid.uuid4().hex[:8]}"
    toml = _toml(tmp_path, port, scale,
                 turntable=f'[turntable]\ninterface = "virtual"\nchannel = "{channel}"')
    with FakeBaxter(port, namespace=NAMESPACE, enabled=True), \
            EmulatedDrive(DriveModel(channel=channel)), \
            Session(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                  connect=(loopback_endpoint(port),)), cell=CELL,
                    node="turntable") as s, \
            TurntableNode(TurntableConfig(interface="virtual", channel=channel), s, CELL):
        code, out, rows = _doctor(toml, capsys=capsys)
    assert rows["turntable"] == "pass", out
    assert re.search(r"^turntable\s+pass\s+.*drive operational, TPDO1 0x185 at \d+ Hz", out,
                     flags=re.M), out
    assert code == ExitCode.OK, out


@pytest.mark.parametrize(
    ("asked", "reason"),
    [
        ({"weight": "real32"}, r"the weight 0x6403 is not mapped"),
        ({"period_s": 0.05}, r"event timer 20 ms, \[scale\] period_s says 50 ms"),
        ({"frame_counter": True}, r"the frame counter 0x2106 is not mapped"),
        ({}, None),
    ],
)
def test_the_mapping_check_reads_tpdo1_back(asked: dict[str, Any], reason: str | None) -> None:
    """``scale_mapping`` against what the lab asks (the driver's settings), read back over
    SDO from a transmitter with the default mapping at 50 Hz."""
    from types import SimpleNamespace

    from baxter_pour.commands.doctor import Doctor, Status, _ScaleProbe
    from drivers.scale.profile import ScaleProfile

    cfg = SimpleNamespace(**{"weight": "counts", "frame_counter": False, "period_s": 0.02,
                             "profile": ScaleProfile(),
                             **asked})
    args = SimpleNamespace(window=0.5, timeout=2.0, tare=False, yes=False)
    doctor = Doctor(args, None, SimpleNamespace(name=CELL), None,  # type: ignore[arg-type]
                    confirm=lambda q: False)
    with _transmitter(frame_counter=False) as d, \
            _ScaleProbe({"interface": "virtual", "channel": d.config.can_channel}, 1,
                        TRANSMITTER_EDS, 0.5) as probe:
        doctor.check_scale_mapping(probe, cfg)
    (check,) = doctor.results
    assert check.name == "scale_mapping"
    if reason is None:
        assert check.status is Status.PASS, check
        assert "0x2100 Net weight (counts) (32 bits)" in check.reason
        assert "every 20 ms" in check.reason
    else:
        assert check.status is Status.FAIL, check
        assert re.search(reason, check.reason), check
        assert check.fix
