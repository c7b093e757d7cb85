"""``baxter-pour doctor --robot cell.toml``: what a lab checks before a session on the robot.

One check after another, each a :class:`Check` (pass, fail, warn or skip; the reason, and
on a failure the fix), printed as a table and written by ``--json FILE``:

- ``bridge``: a zenoh-bridge-ros1 answers on its discovery beacons
  (:func:`drivers.baxter.discovery.discover_bridge`): its key format and namespace, as the
  TOML's ``[baxter]`` pins them, and a namespace the command side may use (never ``*``);
- ``rsdk``: every topic the cell uses is bridged, each with an md5 of a vendored message
  definition (:func:`drivers.baxter.ros1.resolve`: RSDK 1.0/1.1 or 1.2 ``AssemblyState``);
- ``robot``: ``robot/state`` says enabled, not stopped, no error, e-stop released, ready;
- ``joint_states``: ``robot/joint_states`` arrives at :data:`MIN_JOINT_RATE_HZ` or more
  with every joint of the cell's arm;
- ``clock``: the joint states' header stamps (Baxter's clock) against this host's clock,
  within :data:`MAX_CLOCK_SKEW_S` (the median of receive time − stamp: transport latency
  included, which is small on a lab network);
- ``move`` (``--move`` only, after a yes on the terminal or ``--yes``): :data:`MOVE_JOINT`
  out by :data:`MOVE_RAD` and back through the cell's own watchdog and streaming loop,
  and the joint states follow;
- ``scale``: the ``[scale]`` transmitter answers SDO reads of its device type (0x1000, as
  its EDS says) and identity (0x1018); without it the other scale checks are skipped;
- ``scale_nmt``: its NMT state, from its heartbeat or else node guarding;
- ``scale_frames``: its readings through the driver, their state and rate;
- ``scale_mapping``: TPDO1 read back over SDO: the weight and status mapped, the frame
  counter only if asked, the event timer the configured period;
- ``scale_tare`` (``--tare`` only, after a yes or ``--yes``): a tare confirmed by a fresh
  stable reading at net zero (it changes the transmitter's tare);
- ``turntable``: with a ``[turntable]`` drive configured, the drive itself (found over
  SDO, a CiA 402 device, its TPDO mapping, NMT state, frame rate; watched only: no NMT
  start); then ``pour/<cell>/turntable/state``: present (the robot cell refuses every pour
  without it), fresh (younger than ``[turntable] max_age_s``), at its rate and turning at
  the geometry's speed.

The robot's checks are skipped when the bridge is not seen (only ``bridge`` fails then).
The doctor only reads, except for ``--move`` and ``--tare``; it never disables the robot.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import logging
import math
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from baxter_pour import jsonio, options
from baxter_pour.errors import CellError, ExitCode
from drivers.errors import DriverError
from drivers.link.session import LinkSession, free_port, loopback_endpoint

if TYPE_CHECKING:
    from baxter_pour.cell.robot import RobotCellConfig
    from drivers.baxter.arm import BaxterConfig
    from drivers.baxter.discovery import BridgeInfo
    from drivers.baxter.ros1 import RosType

log = logging.getLogger(__name__)

__all__ = ["CHECKS", "Check", "Status", "register", "run_doctor"]


class Status(enum.StrEnum):
    PASS = "pass"
    FAIL = "FAIL"
    WARN = "warn"
    SKIP = "skip"


@dataclass(frozen=True)
class Check:
    """One check's outcome: ``reason`` says what was seen, ``fix`` what to do about it."""

    name: str
    status: Status
    reason: str
    fix: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status.value.lower(), "reason": self.reason,
                "fix": self.fix, "data": self.data}


#: The checks, in the order they run and print.
#: The scale's checks, in their order (``scale``, the device found, gates the others).
SCALE_CHECKS = ("scale", "scale_nmt", "scale_frames", "scale_mapping", "scale_tare")
CHECKS = ("bridge", "rsdk", "robot", "joint_states", "clock", "move", *SCALE_CHECKS,
          "turntable")

#: Default lowest joint_states rate, Hz: half of Baxter's default publish rate (100 Hz,
#: ``robot/joint_state_publish_rate``; the SDK's joint trajectory action sets it).
MIN_JOINT_RATE_HZ = 50.0
#: Default largest |median(receive time − header stamp)| of the joint states, s.
MAX_CLOCK_SKEW_S = 0.05
#: The ``--move`` joint (the wrist roll: it turns the bottle about its own axis, so a
#: small turn spills nothing) and how far it goes, rad, out and back in MOVE_TIME_S.
MOVE_JOINT = "w2"
MOVE_RAD = 0.05
MOVE_TIME_S = 2.0
#: Joint states at least this close to the set point count as having followed, rad.
MOVE_TOLERANCE_RAD = 0.01
#: After the motion, the joint states have this long to settle back, s.
MOVE_SETTLE_S = 1.0
#: A stream at less than this fraction of its nominal rate fails (the scale's 1/period_s).
MIN_RATE_FRACTION = 0.5
#: The turntable's nominal state rate, Hz (the link's design: >= 50 Hz).
TURNTABLE_RATE_HZ = 50.0
#: A turntable turning this much faster or slower than the geometry says fails (fraction).
TURNTABLE_SPEED_TOLERANCE = 0.1
#: The longest wait for one SDO answer of the scale, s (``--timeout`` if shorter).
SCALE_SDO_TIMEOUT_S = 0.5
#: The longest wait for a node-guarding answer, s.
SCALE_GUARD_TIMEOUT_S = 0.5
#: Where the runbook says how to fix each check.
RUNBOOK = "docs/lab-robot.md"


def _topics(limb: str) -> dict[str, Any]:
    """The bridged topics the cell uses → the ROS type it expects there."""
    from drivers.baxter import ros1

    side = f"robot/limb/{limb}"
    return {"robot/joint_states": ros1.JOINT_STATE, "robot/state": ros1.ASSEMBLY_STATE,
            "robot/set_super_enable": ros1.BOOL, f"{side}/joint_command": ros1.JOINT_COMMAND,
            f"{side}/joint_command_timeout": ros1.FLOAT64,
            f"{side}/set_speed_ratio": ros1.FLOAT64}


class _Samples:
    """Every sample of one key: (receive time ns, payload), gathered from Zenoh's thread."""

    def __init__(self) -> None:
        self.got: list[tuple[int, bytes]] = []
        self.first = threading.Event()

    def on_sample(self, sample: Any) -> None:
        self.got.append((time.time_ns(), bytes(sample.payload.to_bytes())))
        self.first.set()


def _rate_hz(times_ns: list[int]) -> float:
    if len(times_ns) < 2 or times_ns[-1] == times_ns[0]:
        return 0.0
    return (len(times_ns) - 1) / ((times_ns[-1] - times_ns[0]) / 1e9)


class _ScaleProbe:
    """A ``canopen`` master of its own on the scale's bus (the doctor's SDO client): reads
    objects, the NMT state from heartbeats or a node-guarding request."""

    def __init__(self, can_kwargs: dict[str, Any], node_id: int, eds: Path,
                 sdo_timeout_s: float) -> None:
        import canopen

        from drivers.errors import ScaleError
        from drivers.scale.eds import check_eds

        check_eds(eds)
        self.node_id, self.eds = node_id, eds
        self.network = canopen.Network()
        try:
            self.network.connect(**can_kwargs)
        except Exception as exc:  # python-can raises whatever its interface met
            raise ScaleError(f"cannot open CAN bus {can_kwargs!r}: {exc}") from exc
        self.node = self.network.add_node(node_id, str(eds))
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
        self.node.sdo.MAX_RETRIES = 1  # one request, no retry (canopen counts the first)
        self._beats: list[int] = []
        self._beat = threading.Event()
        self.node.nmt.add_heartbeat_callback(self._on_beat)

    def _on_beat(self, state: int) -> None:
        self._beats.append(state)
        self._beat.set()

    def __enter__(self) -> _ScaleProbe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.network.disconnect()

    def od_default(self, index: int, sub: int = 0) -> Any:
        var = self.node.object_dictionary.get_variable(index, sub)
        return None if var is None else var.default

    def read(self, index: int, sub: int = 0, *, default: Any = ...) -> Any:
        """An SDO read; ``default``: returned on an abort (else a ScaleError)."""
        import canopen

        from drivers.errors import ScaleError

        var = self.node.object_dictionary.get_variable(index, sub)
        try:
            raw = self.node.sdo.upload(index, sub)
            return var.decode_raw(raw) if var is not None else int.from_bytes(raw, "little")
        except canopen.SdoAbortedError as exc:
            if default is not ...:
                return default
            raise ScaleError(f"SDO read of 0x{index:04X}sub{sub} aborted: {exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise ScaleError(f"no SDO answer to a read of 0x{index:04X}sub{sub} ({exc})"
                             ) from exc

    def tpdo1_mapping(self) -> list[int]:
        from drivers.cia301.cob import TPDO_MAP_INDEX

        n = self.read(TPDO_MAP_INDEX, 0)
        return [self.read(TPDO_MAP_INDEX, sub) for sub in range(1, n + 1)]

    def describe(self, entry: int) -> str:
        index, sub = entry >> 16, (entry >> 8) & 0xFF
        var = self.node.object_dictionary.get_variable(index, sub)
        name = var.name if var is not None else "?"
        return f"0x{index:04X} {name} ({entry & 0xFF} bits)"

    def guard(self) -> str | None:
        """A node-guarding request (CiA 301: a remote frame on 0x700 + node): the state
        of the answer, or None."""
        from canopen.nmt import NMT_STATES

        self._beat.clear()
        self.network.send_message(0x700 + self.node_id, b"", remote=True)
        if not self._beat.wait(SCALE_GUARD_TIMEOUT_S):
            return None
        return NMT_STATES.get(self._beats[-1] & 0x7F, f"0x{self._beats[-1]:02X}")

    def nmt_state(self, window_s: float) -> tuple[str | None, str]:
        """The NMT state: from a heartbeat within ``window_s``, else node guarding."""
        from canopen.nmt import NMT_STATES

        if self._beats or self._beat.wait(window_s):
            state = self._beats[-1]
            return NMT_STATES.get(state, f"0x{state:02X}"), "heartbeat"
        return self.guard(), "node guarding"


class Doctor:
    """The checks of one robot cell (``args``: the parsed ``doctor`` options)."""

    def __init__(self, args: argparse.Namespace, session: LinkSession, rc: RobotCellConfig,
                 baxter: BaxterConfig, confirm: Callable[[str], bool]) -> None:
        self.args, self.session, self.rc, self.baxter = args, session, rc, baxter
        self.confirm = confirm
        self.results: list[Check] = []
        self.bridge: BridgeInfo | None = None
        self.types: dict[str, RosType] = {}
        self.robot_ok = False
        self.unreachable = False
        """No bridge answered (exit 3)."""

    def add(self, check: Check) -> Check:
        level = logging.ERROR if check.status is Status.FAIL else logging.INFO
        log.log(level, "doctor %s: %s %s%s", self.rc.name, check.name, check.status.value,
                f": {check.reason}" if check.reason else "")
        self.results.append(check)
        return check

    def skip(self, name: str, why: str) -> None:
        self.add(Check(name, Status.SKIP, why))

    def run(self) -> list[Check]:
        bridge = self.check_bridge()
        if bridge and self.check_rsdk():
            self.check_robot_streams()
            self.check_move()
        else:
            why = "needs the bridge" if not bridge else "needs known message definitions"
            for name in ("rsdk", "robot", "joint_states", "clock", "move"):
                if name not in {c.name for c in self.results}:
                    self.skip(name, why if name != "move" or self.args.move
                              else "not asked (--move)")
        self.check_scale()
        self.check_turntable()
        return self.results

    # -- bridge and message versions ---------------------------------------------------
    def check_bridge(self) -> bool:
        from drivers.baxter import ros1
        from drivers.baxter.discovery import BridgeNotFound, discover_bridge

        cfg = self.baxter
        connect = ", ".join(self.session.config.connect) or "none"
        try:
            info = discover_bridge(self.session, self.args.timeout, namespace=cfg.namespace,
                                   topics=tuple(_topics(cfg.limb)))
        except BridgeNotFound as exc:
            self.unreachable = True
            self.add(Check("bridge", Status.FAIL, str(exc), data={"connect": connect},
                           fix=f"start zenoh-bridge-ros1 ({RUNBOOK} section 2) and check the "
                               f"TOML's [zenoh] connect ({connect}) and credentials"))
            return False
        except DriverError as exc:
            self.add(Check("bridge", Status.FAIL, str(exc),
                           fix="set [baxter] namespace to the bridge's bridge_namespace"))
            return False
        data = {"format": info.format.value, "namespace": info.namespace,
                "topics": len(info.topics)}
        if cfg.format is not None and info.format is not cfg.format:
            self.add(Check("bridge", Status.FAIL, data=data,
                           reason=f"the bridge speaks {info.format.value} keys "
                                  f"({info.format.layout}); the TOML says {cfg.format.value}",
                           fix=f"set [baxter] bridge_format = {info.format.value!r}, or run "
                               "the other bridge"))
            return False
        if info.namespace is not None:
            try:
                ros1.check_command_namespace(info.namespace)
            except DriverError as exc:
                self.add(Check("bridge", Status.FAIL, str(exc), data=data,
                               fix="start the bridge with --bridge_namespace NAME (one per "
                                   "robot) and set [baxter] namespace = NAME"))
                return False
        self.bridge = info
        self.add(Check("bridge", Status.PASS, info.describe(), data=data))
        return True

    @property
    def found(self) -> BridgeInfo:
        """The bridge :meth:`check_bridge` found (it passed)."""
        if self.bridge is None:
            raise RuntimeError("doctor: no bridge found yet (check_bridge first)")
        return self.bridge

    def check_rsdk(self) -> bool:
        from drivers.baxter import ros1

        info, wanted = self.found, _topics(self.baxter.limb)
        missing = [t for t in wanted if info.md5(t) is None]
        if missing:
            self.add(Check("rsdk", Status.FAIL, f"the bridge does not bridge {missing}",
                           data={"missing": missing},
                           fix="bridge them (the bridging modes of "
                               "docs/examples/zenoh-bridge-ros1.json5); check ROS_IP"))
            return False
        md5s = {t: info.md5(t) for t in wanted}
        try:
            self.types = {t: ros1.resolve(expected, md5s[t], t)
                          for t, expected in wanted.items()}
        except DriverError as exc:
            self.add(Check("rsdk", Status.FAIL, str(exc), data={"md5": md5s},
                           fix="a robot software version the project does not know: vendor "
                               "its message definitions (drivers/baxter/msg)"))
            return False
        state = self.types["robot/state"]
        self.add(Check("rsdk", Status.PASS, data={"md5": md5s, "release": state.release},
                       reason=f"{state.release}: {state.name} md5 {state.md5}; "
                              f"{len(wanted)} topics bridged with known md5s"))
        return True

    def _key(self, topic: str) -> str:
        from drivers.baxter import ros1

        info = self.found
        return str(ros1.bridge_key(self.types[topic], topic, info.format, info.namespace))

    @contextmanager
    def _gather(self, key: str) -> Iterator[_Samples]:
        samples = _Samples()
        sub = self.session.subscribe(key, samples.on_sample)
        try:
            yield samples
        finally:
            self.session.undeclare(sub)

    # -- robot/state, joint_states, clock ----------------------------------------------
    def check_robot_streams(self) -> None:
        from drivers.baxter import ros1

        window, timeout = self.args.window, self.args.timeout
        with self._gather(self._key("robot/state")) as state, \
                self._gather(self._key("robot/joint_states")) as joints:
            joints.first.wait(timeout)
            stop = threading.Event()
            stop.wait(window)  # measure the rate over the window
            state.first.wait(max(0.0, timeout - window))
            got_state, got_joints = list(state.got), list(joints.got)
        # robot/state
        if not got_state:
            self.add(Check("robot", Status.FAIL, f"no robot/state within {timeout} s",
                           fix="the bridge's publisher bridging of /robot/state; ROS_IP"))
        else:
            msg = ros1.deserialize(self.types["robot/state"], got_state[-1][1])
            self.add(self._robot_check(msg))
        # joint_states
        names = list(self.baxter.joint_names)
        if not got_joints:
            self.add(Check("joint_states", Status.FAIL,
                           f"no robot/joint_states within {timeout} s",
                           fix="the bridge's publisher bridging of /robot/joint_states; "
                               "Baxter's TCPROS connection to the bridge host (ROS_IP)"))
            self.skip("clock", "needs joint states")
            return
        js_type = self.types["robot/joint_states"]
        # The robot also puts one-joint gripper states on this topic: only whole-robot ones
        # (those with the arm's joints) count.
        every = [(t, ros1.deserialize(js_type, b)) for t, b in got_joints]
        msgs = [(t, m) for t, m in every if set(names) <= set(m.name)]
        rate = _rate_hz([t for t, _ in msgs])
        data = {"rate_hz": rate, "samples": len(msgs)}
        if not msgs:
            lacking = sorted(set(names) - set(every[-1][1].name))
            self.add(Check("joint_states", Status.FAIL, f"joint states without {lacking}",
                           data=data, fix="the robot's joint names; the cell's [baxter] limb"))
            self.skip("clock", "needs the arm's joint states")
            return
        self.verdict("joint_states", rate >= self.args.min_joint_rate_hz, data,
                     passed=f"{rate:.1f} Hz, {len(msgs[-1][1].name)} joints",
                     failed=f"robot/joint_states at {rate:.1f} Hz (< "
                            f"{self.args.min_joint_rate_hz:g} Hz)",
                     fix="robot/joint_state_publish_rate (the cell sets 100 Hz when it "
                         "connects); the bridge host's load and network")
        skew = statistics.median(
            (t - (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)) / 1e9
            for t, m in msgs)
        self.verdict("clock", abs(skew) <= self.args.max_skew_s, {"skew_s": skew},
                     passed=f"joint_states stamps {skew * 1e3:+.1f} ms from this host",
                     failed=f"joint_states stamps are {skew * 1e3:+.1f} ms from this "
                            f"host's clock (> {self.args.max_skew_s * 1e3:g} ms)",
                     fix="synchronise Baxter's and this host's clocks (NTP or chrony "
                         "against the same server)")

    def verdict(self, name: str, ok: bool, data: dict[str, Any], *, passed: str,
                failed: str, fix: str) -> None:
        """Check ``name`` passes (reason ``passed``) if ``ok``, else fails with ``fix``."""
        self.add(Check(name, Status.PASS, passed, data=data) if ok
                 else Check(name, Status.FAIL, failed, fix, data))

    def _robot_check(self, msg: Any) -> Check:
        """The robot's ``robot/state`` judged by the arm driver's own reading of it
        (:func:`~drivers.baxter.arm.assembly_status`), with the fix for each state."""
        from drivers.baxter.arm import ESTOP_BUTTON_PRESSED, assembly_status
        from drivers.link.messages import ArmStatus

        ready = getattr(msg, "ready", None)  # RSDK 1.2 only
        data = {"enabled": bool(msg.enabled), "stopped": bool(msg.stopped),
                "error": bool(msg.error), "estop_button": int(msg.estop_button),
                "estop_source": int(msg.estop_source), "ready": ready}
        reset_enable = ("release the e-stop, reset (rosrun baxter_tools enable_robot.py -r), "
                        f"then enable ({RUNBOOK} section 9)")
        status, _ = assembly_status(msg)
        if status is None:
            self.robot_ok = True
            return Check("robot", Status.PASS, "enabled, not stopped, no error" + (
                ", ready" if ready else ""), data=data)
        if status in (ArmStatus.ESTOP, ArmStatus.STOPPED):
            reason = ("e-stop pressed" if msg.estop_button == ESTOP_BUTTON_PRESSED else
                      f"stopped (e-stop source {msg.estop_source}, button {msg.estop_button})")
            return Check("robot", Status.FAIL, reason, reset_enable, data)
        reason, fix = {
            ArmStatus.ERROR: ("the robot reports an error",
                              "check the robot's log, then reset and enable"),
            ArmStatus.DISABLED: ("disabled", "enable it (rosrun baxter_tools enable_robot.py "
                                             "-e; the cell enables it when it starts)"),
            ArmStatus.NOT_READY: ("enabled but not ready (homing?)",
                                  "wait for the robot to finish homing, then run doctor "
                                  "again"),
        }[status]
        return Check("robot", Status.FAIL, reason, fix, data)

    # -- a tiny motion -----------------------------------------------------------------
    def check_move(self) -> None:
        if not self.args.move:
            self.skip("move", "not asked (--move)")
            return
        if not self.robot_ok:
            self.skip("move", "needs an enabled robot")
            return
        joint = f"{self.baxter.limb}_{MOVE_JOINT}"
        question = (f"move {joint} by {MOVE_RAD} rad and back on robot {self.rc.name}? "
                    "[y/N] ")
        if not (self.args.yes or self.confirm(question)):
            self.add(Check("move", Status.FAIL, "not confirmed",
                           "answer y on the terminal, or pass --yes"))
            return
        try:
            self._move(joint)
        except DriverError as exc:
            self.add(Check("move", Status.FAIL, f"the motion stopped: {exc}",
                           "the reason above; the robot's state and the cell's [watchdog]"))

    def _move(self, joint: str) -> None:
        from drivers.arm.guarded import GuardedArm
        from drivers.arm.stream import stream_joint_trajectory
        from drivers.baxter.arm import BaxterArm
        from drivers.clock import WallClock
        from drivers.limits import baxter_left_arm_limits

        clock = WallClock()
        arm = BaxterArm(self.baxter, self.session)
        limits = baxter_left_arm_limits()
        guarded = GuardedArm(arm, limits, self.rc.watchdog_config())
        with guarded:
            guarded.connect()
            guarded.enable()
            j = list(arm.joint_names).index(joint)
            q0 = list(guarded.read_state().positions_rad)
            hi = float(limits.upper_rad[j]) - limits.position_margin_rad
            sign = -1.0 if q0[j] + MOVE_RAD > hi else 1.0
            rate_hz = 100.0
            n = int(MOVE_TIME_S * rate_hz)
            t_s = [k / rate_hz for k in range(n + 1)]
            w = 2 * math.pi / MOVE_TIME_S
            q, qd = [], []
            for t in t_s:  # out and back: A/2 (1 - cos wt), zero speed at both ends
                row, vel = list(q0), [0.0] * len(q0)
                row[j] += sign * MOVE_RAD / 2 * (1 - math.cos(w * t))
                vel[j] = sign * MOVE_RAD / 2 * w * math.sin(w * t)
                q.append(row)
                qd.append(vel)
            peak = [0.0]

            def follow(_k: int, st: Any) -> None:
                peak[0] = max(peak[0], abs(st.positions_rad[j] - q0[j]))

            stream_joint_trajectory(guarded, clock, t_s, q, qd, t_start_s=clock.now_s(),
                                    period_s=1.0 / rate_hz, after_send=follow)
            end = clock.now_s() + MOVE_SETTLE_S
            back = math.inf
            while clock.now_s() < end:
                st = guarded.read_state()
                peak[0] = max(peak[0], abs(st.positions_rad[j] - q0[j]))
                back = abs(st.positions_rad[j] - q0[j])
                if back <= MOVE_TOLERANCE_RAD and peak[0] >= MOVE_RAD - MOVE_TOLERANCE_RAD:
                    break
                clock.sleep_until(clock.now_s() + 1.0 / rate_hz)
        self.verdict("move", peak[0] >= MOVE_RAD - MOVE_TOLERANCE_RAD
                     and back <= MOVE_TOLERANCE_RAD,
                     {"joint": joint, "peak_rad": peak[0], "back_rad": back},
                     passed=f"{joint} out {peak[0]:.4f} rad and back (within {back:.4f} rad)",
                     failed=f"{joint} reached {peak[0]:.4f} of {MOVE_RAD} rad and ended "
                            f"{back:.4f} rad from its start",
                     fix="the robot did not follow: speed_ratio, the command timeout, "
                         "Baxter's command mode")

    # -- scale and turntable ------------------------------------------------------------
    def check_scale(self) -> None:
        """The transmitter: found over SDO, its NMT state, its frames (through the
        driver), its mapping read back, and with ``--tare`` a tare round trip. Without
        the device the rest is skipped; each other check fails alone."""
        cfg = self.rc.scale_config()
        where = f"{cfg.interface or 'python-can default'}:{cfg.channel or ''}"
        eds = Path(cfg.eds)
        try:
            probe = _ScaleProbe(cfg.can_kwargs(), cfg.profile.node_id, eds,
                                min(self.args.timeout, SCALE_SDO_TIMEOUT_S))
        except DriverError as exc:
            self.add(Check("scale", Status.FAIL, str(exc), data={"bus": where},
                           fix="bring the interface up (sudo ip link set can0 up type can "
                               f"bitrate 250000; {RUNBOOK} section 4), check [scale]"))
            self._skip_scale("needs the transmitter")
            return
        with probe:
            if not self.check_scale_device(probe, where):
                self._skip_scale("needs the transmitter")
                return
            self.check_scale_nmt(probe)
            self.check_scale_frames(cfg, where)
            self.check_scale_mapping(probe, cfg)
        self.check_scale_tare(cfg)

    def _skip_scale(self, why: str) -> None:
        for name in SCALE_CHECKS[1:]:
            self.skip(name, why)

    def check_scale_device(self, probe: _ScaleProbe, where: str) -> bool:
        """``scale``: the node answers SDO reads of its device type and identity, and the
        device type is the EDS's."""
        from drivers.cia301.cob import DEVICE_TYPE_INDEX, IDENTITY_INDEX

        node = probe.node_id
        try:
            device_type = probe.read(DEVICE_TYPE_INDEX)
        except DriverError as exc:
            state = probe.guard()
            why = (f"; it answers node guarding as {state.lower()}"
                   + (" (SDO is off while stopped)" if state == "STOPPED" else "")
                   if state else "")
            self.add(Check("scale", Status.FAIL, f"node {node} does not answer on {where}: "
                           f"{exc}{why}", data={"bus": where, "node_id": node},
                           fix="the transmitter's power, wiring, termination, bitrate (sudo "
                               "ip link set can0 up type can bitrate 250000) and node id "
                               f"([scale] node_id; candump can0); {RUNBOOK} section 4"))
            return False
        ident = {name: probe.read(IDENTITY_INDEX, sub, default=None)
                 for sub, name in enumerate(("vendor_id", "product_code", "revision",
                                             "serial"), start=1)}
        data = {"bus": where, "node_id": node, "device_type": f"0x{device_type:08X}",
                "eds": str(probe.eds), **{k: None if v is None else f"0x{v:08X}"
                                          for k, v in ident.items()}}
        want = probe.od_default(DEVICE_TYPE_INDEX)
        shown = ", ".join(f"{k} {v}" for k, v in data.items()
                          if k in ident and v is not None)
        self.verdict("scale", device_type == want, data,
                     passed=f"node {node}: device type 0x{device_type:08X}"
                            f" (CiA {device_type & 0xFFFF}), {shown}",
                     failed=f"node {node} is device type 0x{device_type:08X}, its EDS "
                            f"{probe.eds.name} says 0x{want:08X}",
                     fix="[scale] eds: the EDS of this transmitter (or the node id of the "
                         f"scale, not of another device); {RUNBOOK} section 4")
        return True

    def check_scale_nmt(self, probe: _ScaleProbe) -> None:
        """``scale_nmt``: the node's NMT state from its heartbeat, else node guarding."""
        state, how = probe.nmt_state(self.args.window)
        data = {"state": state, "via": how}
        if state is None:
            self.add(Check("scale_nmt", Status.FAIL, data=data,
                           reason=f"no heartbeat in {self.args.window:g} s and no answer to "
                                  "node guarding",
                           fix="a heartbeat producer time (0x1017, [scale] heartbeat_ms) or "
                               "node guarding on the transmitter"))
        elif state == "STOPPED":
            self.add(Check("scale_nmt", Status.FAIL, data=data,
                           reason=f"NMT stopped ({how}): it sends no weight frames",
                           fix="the scale node starts it at connect; power-cycle it if "
                               "another master stopped it"))
        else:
            note = (" (the scale node starts it)" if state == "PRE-OPERATIONAL" else "")
            self.add(Check("scale_nmt", Status.PASS, f"{state.lower()}{note}, seen by "
                           f"{how}", data=data))

    def check_scale_frames(self, cfg: Any, where: str) -> None:
        """``scale_frames``: the driver's readings: fresh, not faulted, at the rate the
        configured period says."""
        from drivers.link.messages import ScaleState
        from drivers.scale.driver import ScaleDriver

        readings: list[Any] = []
        try:
            with ScaleDriver(cfg, on_reading=readings.append):
                threading.Event().wait(self.args.window)
                got = list(readings)
        except DriverError as exc:
            self.add(Check("scale_frames", Status.FAIL, str(exc), data={"bus": where},
                           fix="the reason above; [scale] in the cell's TOML"))
            return
        fresh = [r for r in got if r.state != ScaleState.STALE]
        nominal = 1.0 / cfg.period_s
        rate = _rate_hz([r.stamp_ns for r in fresh])
        data = {"bus": where, "readings": len(fresh), "rate_hz": rate,
                "state": fresh[-1].state if fresh else None}
        if not fresh:
            self.add(Check("scale_frames", Status.FAIL, data=data,
                           reason=f"no weight frames on {where} in {self.args.window} s",
                           fix="the transmitter's TPDO1 (its COB-ID and mapping) and NMT "
                               "state (scale_nmt)"))
        elif fresh[-1].state not in (ScaleState.OK, ScaleState.UNSTABLE):
            last = fresh[-1]
            self.add(Check("scale_frames", Status.FAIL, data=data,
                           reason=f"scale {last.state}" + (f" ({last.detail})"
                                                           if last.detail else ""),
                           fix="the transmitter (load, overload, its error bits and EMCY)"))
        elif rate < MIN_RATE_FRACTION * nominal:
            self.add(Check("scale_frames", Status.FAIL, data=data,
                           reason=f"{rate:.1f} readings/s (the transmitter's period says "
                                  f"{nominal:g})",
                           fix="the transmitter's event timer (0x1800 sub 5) and [scale] "
                               "period_s"))
        else:
            last = fresh[-1]
            status = Status.PASS if last.state == ScaleState.OK else Status.WARN
            self.add(Check("scale_frames", status, data=data,
                           reason=f"{last.grams:.1f} g, {last.state}, {rate:.1f} readings/s"))

    def check_scale_mapping(self, probe: _ScaleProbe, cfg: Any) -> None:
        """``scale_mapping``: TPDO1 read back over SDO (after the driver configured it):
        valid, the weight object and the status mapped, the frame counter only if asked,
        the event timer the configured period."""
        from drivers.cia301.cob import COB_ID_INVALID, TPDO_COMM_INDEX

        try:
            mapping = probe.tpdo1_mapping()
            cob = probe.read(TPDO_COMM_INDEX, 1)
            transmission = probe.read(TPDO_COMM_INDEX, 2)
            timer_ms = probe.read(TPDO_COMM_INDEX, 5, default=None)
        except DriverError as exc:
            self.add(Check("scale_mapping", Status.FAIL, f"reading TPDO1 back: {exc}",
                           fix="the transmitter's SDO server (scale check)"))
            return
        objects = [entry >> 16 for entry in mapping]
        obj = cfg.profile.objects  # what the transmitter's objects mean (one place)
        weight_obj = obj.net_real32 if cfg.weight == "real32" else obj.net_counts
        counter = cfg.frame_counter
        period_ms = round(cfg.period_s * 1000.0)
        data = {"mapping": [f"0x{e:08X}" for e in mapping], "cob_id": f"0x{cob:08X}",
                "transmission_type": transmission, "event_timer_ms": timer_ms}
        problems = []
        if cob & COB_ID_INVALID:
            problems.append(f"TPDO1 is disabled (COB-ID 0x{cob:08X})")
        if weight_obj not in objects:
            problems.append(f"the weight 0x{weight_obj:04X} is not mapped")
        if obj.status not in objects:
            problems.append(f"the status 0x{obj.status:04X} is not mapped")
        if (obj.frame_counter in objects) != counter:
            problems.append(f"the frame counter 0x{obj.frame_counter:04X} is "
                            + ("not mapped" if counter else
                            "mapped, [scale] does not ask for it"))
        if transmission >= 0xFE and timer_ms is not None and timer_ms != period_ms:
            problems.append(f"event timer {timer_ms} ms, [scale] period_s says {period_ms} ms")
        shown = ", ".join(probe.describe(e) for e in mapping)
        self.verdict("scale_mapping", not problems, data,
                     passed=f"TPDO1 0x{cob & 0x7FF:03X}: {shown}; "
                            + (f"every {timer_ms} ms" if transmission >= 0xFE
                               else f"every {transmission} SYNC"),
                     failed="; ".join(problems) + f" (TPDO1: {shown})",
                     fix="[scale] in the cell's TOML (the scale node configures the "
                         "transmitter at connect) or the transmitter's own settings")

    def check_scale_tare(self, cfg: Any) -> None:
        """``scale_tare`` (``--tare`` only, after a yes or ``--yes``): a tare through the
        driver, confirmed by a fresh stable reading at net zero. It changes the
        transmitter's tare, so it is asked for like ``--move``."""
        from drivers.scale.driver import ScaleDriver

        if not self.args.tare:
            self.skip("scale_tare", "not asked (--tare)")
            return
        question = f"tare the scale of cell {self.rc.name} (its tare changes)? [y/N] "
        if not (self.args.yes or self.confirm(question)):
            self.add(Check("scale_tare", Status.FAIL, "not confirmed",
                           "answer y on the terminal, or pass --yes"))
            return
        t0 = time.monotonic()
        try:
            with ScaleDriver(cfg) as driver:
                if driver.wait_reading(lambda r: r.usable, self.args.timeout) is None:
                    last = driver.latest()
                    self.add(Check("scale_tare", Status.FAIL,
                                   "no usable reading to tare in "
                                   f"{self.args.timeout:g} s (last: "
                                   f"{last.state if last else 'none'})",
                                   fix="the scale_frames check"))
                    return
                reading = driver.tare(self.args.timeout)
        except DriverError as exc:
            self.add(Check("scale_tare", Status.FAIL, f"the tare failed: {exc}",
                           fix="an empty, still platform; the transmitter's command channel "
                               "and its tare acknowledge (TPDO3)"))
            return
        took = time.monotonic() - t0
        self.add(Check("scale_tare", Status.PASS,
                       f"tared: {reading.grams:.2f} g net, confirmed in {took:.2f} s",
                       data={"grams": reading.grams, "took_s": took}))

    def check_turntable(self) -> None:
        from drivers.link import keys
        from drivers.link.messages import TurntableState, decode

        geometry = self.rc.geometry
        tcfg = self.rc.turntable_config()
        drive: dict[str, Any] = {}
        if tcfg.source == "cia402" and {"interface", "channel"} & set(self.rc.turntable):
            drive = self._probe_drive(tcfg)
            if not drive["ok"]:
                self.add(Check("turntable", Status.FAIL, drive["reason"], drive["fix"],
                               data={k: v for k, v in drive.items() if k not in ("ok", "fix")}))
                return
        key = keys.turntable_state(self.rc.name)
        with self._gather(key) as samples:
            threading.Event().wait(self.args.window)
            got = list(samples.got)
        fix_node = f"start `baxter-pour turntable --config {self.args.robot}` beside the cell"
        if not got:
            self.add(Check("turntable", Status.FAIL,
                           f"no {key} in {self.args.window} s: the robot cell refuses every "
                           "pour without a current turntable state", fix_node,
                           data={"drive": drive.get("reason")}))
            return
        states = [decode(b, TurntableState) for _, b in got]
        rate = _rate_hz([t for t, _ in got])
        last = states[-1]
        age_s = got[-1][0] / 1e9 - last.stamp_ns / 1e9
        data = {"rate_hz": rate, "angle_rad": last.angle_rad, "speed_rad_s": last.speed_rad_s,
                "age_s": age_s, "drive": drive.get("reason")}
        want = geometry.turntable_speed_rad_s
        if not -tcfg.max_age_s <= age_s <= tcfg.max_age_s:
            self.add(Check("turntable", Status.FAIL, data=data,
                           reason=f"the state was {age_s:.3f} s old on arrival (stamp vs this "
                                  f"host; [turntable] max_age_s = {tcfg.max_age_s:g} s): the "
                                  "cell would refuse every pour",
                           fix="the clocks of the turntable node's host and this one (NTP), "
                               "or the link's latency"))
        elif rate < MIN_RATE_FRACTION * TURNTABLE_RATE_HZ:
            self.add(Check("turntable", Status.FAIL, data=data,
                           reason=f"turntable state at {rate:.1f} Hz (< "
                                  f"{MIN_RATE_FRACTION * TURNTABLE_RATE_HZ:g} Hz)",
                           fix="the turntable node"))
        elif abs(last.speed_rad_s - want) > TURNTABLE_SPEED_TOLERANCE * max(abs(want), 1e-3):
            self.add(Check("turntable", Status.FAIL, data=data,
                           reason=f"turning at {last.speed_rad_s:.3f} rad/s, the geometry "
                                  f"says {want:.3f}",
                           fix="set turntable_speed_rad_s in the cell's geometry TOML"))
        else:
            self.add(Check("turntable", Status.PASS, data=data,
                           reason=f"{last.angle_rad:.3f} rad, {last.speed_rad_s:.3f} rad/s, "
                                  f"{rate:.1f} Hz" + (f"; {drive['reason']}" if drive else "")))

    def _probe_drive(self, tcfg: Any) -> dict[str, Any]:
        """The ``[turntable]`` drive, watched for the window (no NMT start): found, its
        NMT state and TPDO rate; ``ok`` False with the reason and the fix if not."""
        from drivers.turntable.drive import Cia402Drive

        settings = dataclasses.replace(tcfg.drive_settings(), send_nmt_start=False)
        src = Cia402Drive(settings)
        try:
            with src:
                frames0 = src.frames
                threading.Event().wait(self.args.window)
                frames, stale = src.frames - frames0, src.stale_reason()
        except DriverError as exc:
            return {"ok": False, "reason": str(exc), "bus": settings.where,
                    "fix": "the drive's power, wiring, node id ([turntable] node_id) and EDS "
                           f"([turntable] eds); candump can0 ({RUNBOOK}, the turntable)"}
        assert src.layout is not None
        rate = frames / self.args.window
        nominal = 1000.0 / src.layout.event_timer_ms
        found = {"bus": settings.where, "nmt": src.nmt_state, "tpdo_hz": rate,
                 "tpdo_cob_id": src.layout.cob_id}
        if src.nmt_state not in ("operational", "unknown") or stale:
            return {"ok": False, **found,
                    "reason": f"turntable drive {settings.where}: {stale or src.nmt_state}",
                    "fix": "start `baxter-pour turntable` (it starts the drive) or clear the "
                           "drive's fault"}
        if rate < MIN_RATE_FRACTION * nominal:
            return {"ok": False, **found,
                    "reason": f"turntable drive: {rate:.1f} TPDOs/s (its event timer says "
                              f"{nominal:g})",
                    "fix": "the drive's TPDO1 event timer (0x1800 sub 5), the bus load"}
        return {"ok": True, **found,
                "reason": f"drive {src.nmt_state}, TPDO1 0x{src.layout.cob_id:03X} at "
                          f"{rate:.0f} Hz"}


# -- the command -------------------------------------------------------------------------

def _ask(question: str) -> bool:
    """A yes on the terminal (never from a pipe: a script passes --yes)."""
    if not sys.stdin.isatty():
        return False
    return input(question).strip().lower() in ("y", "yes")


def format_checks(results: list[Check]) -> str:
    """The table: check, result, reason; then a fix line for each failure and warning."""
    rows = [("check", "result", "reason"), *((c.name, c.status.value, c.reason)
                                            for c in results)]
    widths = [max(len(r[i]) for r in rows) for i in range(2)]
    lines = [f"{a:<{widths[0]}}  {b:<{widths[1]}}  {c}" for a, b, c in rows]
    fixes = [f"  {c.name}: {c.fix}" for c in results
             if c.fix and c.status in (Status.FAIL, Status.WARN)]
    if fixes:
        lines += ["", "to fix:", *fixes]
    return "\n".join(lines)


def run_doctor(args: argparse.Namespace) -> int:
    from baxter_pour.cell.robot import RobotCellConfig
    from drivers.baxter.arm import BaxterConfig

    for flag, value in (("--timeout", args.timeout), ("--window", args.window),
                        ("--min-joint-rate-hz", args.min_joint_rate_hz),
                        ("--max-skew-s", args.max_skew_s)):
        if not value > 0:
            raise CellError(f"{flag} {value}: must be > 0")
    rc = RobotCellConfig.from_toml(args.robot)
    try:
        baxter = BaxterConfig(**rc.baxter)
    except (TypeError, DriverError) as exc:
        raise CellError(f"{args.robot}: [baxter] section: {exc}") from exc
    # Its own loopback port: the cell's listen endpoint is the running cell's.
    scfg = options.route(dataclasses.replace(
        rc.session_config(), listen=tuple(args.listen or [loopback_endpoint(free_port())]),
        connect=tuple(args.connect or rc.connect),
        zenoh_config=args.zenoh_config or rc.zenoh_config), args)
    with LinkSession(scfg, cell=rc.name, node=f"doctor-{os.getpid()}") as session:
        doctor = Doctor(args, session, rc, baxter, _ask)
        results = doctor.run()
    print(f"doctor: robot cell {rc.name} ({args.robot})")
    print(format_checks(results))
    failed = [c.name for c in results if c.status is Status.FAIL]
    counts = {s: sum(c.status is s for c in results) for s in Status}
    print(f"doctor: {counts[Status.PASS]} passed, {counts[Status.FAIL]} failed, "
          f"{counts[Status.WARN]} warning(s), {counts[Status.SKIP]} skipped")
    if args.json is not None:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        jsonio.write_json(path, {"cell": rc.name, "config": str(args.robot),
                                 "ok": not failed, "checks": [c.to_json() for c in results]})
    if not failed:
        return int(ExitCode.OK)
    log.error("doctor %s: failed: %s", rc.name, ", ".join(failed))
    return int(ExitCode.UNREACHABLE if doctor.unreachable else ExitCode.FAILED)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "doctor", help="check the robot, the bridge, the scale and the clocks before a session",
        description="Reads the robot cell's TOML and checks, one after another: the bridge "
                    "(discovery, key format, namespace), the robot's message versions (RSDK, "
                    "by md5), robot/state (enabled, e-stop, ready), the joint_states rate, "
                    "the clock skew, with --move a tiny motion, the CANopen scale (found, "
                    "NMT state, frames, mapping, with --tare a tare) and the turntable. "
                    "Each check prints pass or FAIL with the reason and the fix "
                    f"(see {RUNBOOK}).",
        epilog=f"exit codes: {ExitCode.OK:d} every check passed (warnings allowed), "
               f"{ExitCode.FAILED:d} a check failed, {ExitCode.USAGE:d} a bad TOML or option, "
               f"{ExitCode.UNREACHABLE:d} no bridge answered")
    p.add_argument("--robot", type=Path, required=True, metavar="FILE",
                   help="the robot cell's TOML (as for cell --robot --config)")
    p.add_argument("--move", action="store_true",
                   help=f"also move the wrist ({MOVE_JOINT}) {MOVE_RAD} rad and back, after a "
                        "yes on the terminal")
    p.add_argument("--tare", action="store_true",
                   help="also tare the scale (it changes the transmitter's tare), after a yes "
                        "on the terminal")
    p.add_argument("--yes", action="store_true", help="--move and --tare without asking")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="also write the results to this JSON file")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the bridge and for each stream's first message")
    p.add_argument("--window", type=float, default=1.0, metavar="S",
                   help="seconds over which rates are measured")
    p.add_argument("--min-joint-rate-hz", type=float, default=MIN_JOINT_RATE_HZ, metavar="HZ",
                   help="lowest joint_states rate that passes")
    p.add_argument("--max-skew-s", type=float, default=MAX_CLOCK_SKEW_S, metavar="S",
                   help="largest clock skew (joint_states stamps vs this host) that passes")
    options.add_session_arguments(
        p, listen_help="this command's Zenoh listen endpoint (default: a free loopback port)",
        connect_help="Zenoh endpoint of the bridge (default: the TOML's [zenoh] connect)")
    p.set_defaults(func=run_doctor)
