"""The robot cell: Baxter over zenoh-bridge-ros1, the CAN scale and the turntable's state
(``pour/<cell>/turntable/state``, from ``baxter-pour turntable``), paced by the wall clock,
configured by a TOML file (:class:`RobotCellConfig`). It publishes its left arm's states
on ``pour/<cell>/arm/left/state`` (for the live view and ``status``), as a simulated cell
does."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self, TextIO

import zenoh

from baxter_pour.cell.interface import Cell, Tilt, log_outcome
from baxter_pour.cell.operator import OperatorDesk
from baxter_pour.cell.recordings import (
    RECORDING_SECTION,
    RecordingSection,
    parse_recording_section,
)
from baxter_pour.cell.scale_reader import DriverScaleReader
from baxter_pour.errors import CellError, TrialError
from baxter_pour.recording.observer import Observers, TrialObserver
from baxter_pour.trial import ExecutorConfig, TrialExecutor, TrialOutcome, TurntablePhase
from drivers.arm.guarded import IN_PROCESS_WATCHDOG, GuardedArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.clock import WallClock
from drivers.errors import DriverError, TurntableConfigError
from drivers.limits import baxter_left_arm_limits
from drivers.link import keys
from drivers.link.errors import SessionError
from drivers.link.messages import HARDWARE_STATES, JointState, ScaleState, encode
from drivers.link.session import (
    STATE_QOS,
    AccessControl,
    Credentials,
    LinkSession,
    SessionConfig,
    file_has_credentials,
    load_zenoh_config,
)
from drivers.scale.driver import ScaleConfig
from drivers.scale.node import ScaleNode
from drivers.turntable.follower import LinkTurntable
from drivers.turntable.node import TurntableConfig
from trajectories.cell import CellGeometry
from trajectories.errors import PlanningError

log = logging.getLogger(__name__)

__all__ = ["RobotCell", "RobotCellConfig"]

_ROBOT_SECTIONS = ("name", "geometry", "zenoh", "baxter", "scale", "turntable", "executor",
                   "watchdog", RECORDING_SECTION)
_ZENOH_KEYS = ("connect", "listen", "loopback_only", "config", "user", "password_file",
               "dictionary_file", "access_control")
_ACL_KEYS = ("controller_users", "node_users", "operator_users", "bridge_ids")

ARM_STATE_MAX_HZ = 100.0
"""The most left-arm states a second the robot cell publishes on ``pour/<cell>/arm/left/
state``: Baxter's ``robot/joint_states`` rate by default (``[baxter] joint_state_rate_hz``,
100 Hz; up to 1000 can be set), so a faster robot is thinned to it."""
ARM_STATE_BURST = 3.0
"""States the rate limit lets through back to back (a bridge delivers some in bunches):
over any span of ``t`` s at most ``ARM_STATE_MAX_HZ * t + ARM_STATE_BURST``."""


class _RateLimit:
    """A token bucket: :meth:`allow` at most ``rate_hz`` a second on average, ``burst``
    back to back; a stream at ``rate_hz`` with jitter passes whole."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        self.rate_hz, self.burst = rate_hz, burst
        self._tokens = burst
        self._t: float | None = None

    def allow(self, now_s: float) -> bool:
        if self._t is not None:
            self._tokens = min(self.burst, self._tokens + (now_s - self._t) * self.rate_hz)
        self._t = now_s
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


@dataclass(frozen=True)
class RobotCellConfig:
    """A real cell, from TOML (``baxter_pour/examples/robot-cell.toml`` is a commented sample)::

        name = "lab1"
        geometry = "cell.toml"          # optional: trajectories' CellGeometry file
        [zenoh]
        connect = ["tcp/127.0.0.1:7447"]  # zenoh-bridge-ros1 (and the other nodes)
        listen = ["tcp/127.0.0.1:7460"]
        loopback_only = true            # false: endpoints on other hosts allowed
        config = "zenoh.json5"          # optional: a Zenoh config file, relative to this one
        user = "controller"             # optional: usrpwd identity (with password_file)
        password_file = "controller.pw" # the password's file (one line), relative
        dictionary_file = "users.txt"   # optional: user:password lines accepted from peers
        [zenoh.access_control]          # optional: the lab ACL (needs dictionary_file)
        controller_users = ["controller"]
        node_users = ["learner"]        # ask for trials and info, read every stream
        operator_users = ["operator"]   # also confirm the operator step
        bridge_ids = ["ba47e401"]       # the bridge's Zenoh id (its config's id)
        [baxter]                        # any BaxterConfig field
        namespace = "baxter"            # the bridge's --bridge_namespace (never *)
        speed_ratio = 1.0
        [scale]                         # any ScaleConfig field, plus the profile's node_id
        interface = "socketcan"
        channel = "can0"
        node_id = 1
        period_s = 0.05                 # the transmitter's frame period (a PC6D: 20 Hz)
        [turntable]                     # any TurntableConfig field (drivers.turntable.node)
        node_id = 5                     # the drive (read by baxter-pour turntable, doctor)
        max_age_s = 0.25                # a pour is refused on an older turntable state
        [executor]                      # optional: any ExecutorConfig field
        tracking_error_max_rad = 0.15
        [watchdog]                      # optional: WatchdogConfig's max_step_rad, timeout_s
        max_step_rad = 0.05
        [recording]                     # optional (baxter_pour.cell.recordings)
        enabled = true                  # false: no MCAP recordings of the trials
        max_mb = 500                    # a trial's file stops growing past this, MB
        directory = "recordings"        # relative to this file (default: beside the
                                        # cell's --store, else ./recordings)
    """

    name: str
    geometry: CellGeometry
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    baxter: dict[str, Any]
    scale: dict[str, Any]
    executor: dict[str, Any]
    watchdog: dict[str, Any] = dataclasses.field(default_factory=dict)
    turntable: dict[str, Any] = dataclasses.field(default_factory=dict)
    loopback_only: bool = True
    zenoh_config: Path | None = None
    credentials: Credentials | None = None
    dictionary_file: Path | None = None
    access_control: AccessControl | None = None
    recording: RecordingSection = dataclasses.field(default_factory=RecordingSection)

    @classmethod
    def from_toml(cls, path: str | Path) -> RobotCellConfig:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise CellError(f"{p}: not valid TOML: {exc}") from exc
        unknown = set(data) - set(_ROBOT_SECTIONS)
        if unknown:
            raise CellError(f"{p}: unknown sections/keys {sorted(unknown)}; known: "
                            f"{list(_ROBOT_SECTIONS)}")
        if "name" not in data:
            raise CellError(f"{p}: needs name = \"<cell>\"")
        for section in _ROBOT_SECTIONS[2:]:
            if not isinstance(data.get(section, {}), dict):
                raise CellError(f"{p}: {section} must be a [{section}] table, got "
                                f"{data[section]!r}")
        geometry = CellGeometry()
        if "geometry" in data:
            gp = Path(data["geometry"])
            geometry = CellGeometry.from_toml(gp if gp.is_absolute() else p.parent / gp)
        z = _zenoh_section(p, data.get("zenoh", {}))
        config = cls(
            name=keys.validate_name(str(data["name"]), "cell"),
            geometry=geometry,
            baxter=dict(data.get("baxter", {})),
            scale=_eds_section(p, data.get("scale", {}), "scale"),
            executor=dict(data.get("executor", {})),
            watchdog=dict(data.get("watchdog", {})),
            turntable=_eds_section(p, data.get("turntable", {}), "turntable"),
            recording=parse_recording_section(p, data.get(RECORDING_SECTION, {})),
            **z,
        )
        try:
            config.turntable_config()
        except CellError as exc:
            raise CellError(f"{p}: {exc}") from None
        try:
            config.session_config()
        except SessionError as exc:
            raise CellError(f"{p}: [zenoh] {exc}") from None
        if not config.loopback_only and config.credentials is None and not (
                config.zenoh_config is not None
                and file_has_credentials(load_zenoh_config(config.zenoh_config))):
            log.warning("%s: [zenoh] loopback_only = false without credentials: any host "
                        "that reaches these endpoints joins the cell (a trusted, isolated "
                        "network only; see docs/lab-robot.md)", p)
        return config

    def session_config(self) -> SessionConfig:
        """The controller's Zenoh session of this cell (on top of its ``config`` file, with
        its credentials and access control)."""
        return SessionConfig(listen=self.listen, connect=self.connect,
                             loopback_only=self.loopback_only, zenoh_config=self.zenoh_config,
                             credentials=self.credentials,
                             dictionary_file=self.dictionary_file,
                             access_control=self.access_control)

    def scale_config(self) -> ScaleConfig:
        """The ``[scale]`` section: any ScaleConfig field (``eds`` relative to the TOML),
        plus the profile's node_id."""
        from drivers.scale.profile import ScaleProfile

        s = dict(self.scale)
        try:
            profile = ScaleProfile(node_id=s.pop("node_id", 1))
            return ScaleConfig(profile=profile, **s)
        except TypeError as exc:
            raise CellError(f"[scale] section: {exc}") from exc
        except (ValueError, DriverError) as exc:  # ScaleConfigError, FrameError: named
            raise CellError(f"[scale] section: {exc}") from exc

    def turntable_config(self) -> TurntableConfig:
        """The ``[turntable]`` section: the turntable node's device (``baxter-pour
        turntable --config``, doctor) and what the cell calls stale (``max_age_s``,
        ``wait_s``)."""
        try:
            return TurntableConfig.from_dict(self.turntable)
        except TurntableConfigError as exc:
            raise CellError(str(exc)) from None

    def watchdog_config(self) -> WatchdogConfig:
        """The in-process watchdog the controller puts in front of Baxter (no liveliness
        token in process)."""
        if "require_controller_token" in self.watchdog:
            raise CellError("[watchdog] section: require_controller_token does not apply "
                            "in process (the controller is the arm's only client)")
        try:
            return dataclasses.replace(IN_PROCESS_WATCHDOG, **self.watchdog)
        except TypeError as exc:
            raise CellError(f"[watchdog] section: {exc}") from exc
        except ValueError as exc:
            raise CellError(f"[watchdog] section: {exc}") from exc


def _eds_section(p: Path, section: dict[str, Any], table: str) -> dict[str, Any]:
    """The ``[table]`` (``scale``, ``turntable``) with its ``eds`` file relative to the
    TOML ``p`` (the cell's files live beside it), checked to exist."""
    section = dict(section)
    if "eds" in section:
        value = section["eds"]
        if not isinstance(value, str) or not value:
            raise CellError(f"{p}: [{table}] eds must be a file name, got {value!r}")
        f = Path(value) if Path(value).is_absolute() else p.parent / value
        if not f.is_file():
            raise CellError(f"{p}: [{table}] eds = {value!r}: no such file {f}")
        section["eds"] = f
    return section


def _zenoh_section(p: Path, z: dict[str, Any]) -> dict[str, Any]:
    """RobotCellConfig's session fields from the TOML's [zenoh] table (``p``: the TOML,
    which relative file names are relative to); each bad key or value a CellError naming
    it."""
    where = f"{p}: [zenoh]"
    unknown = set(z) - set(_ZENOH_KEYS)
    if unknown:
        raise CellError(f"{where} section: unknown keys {sorted(unknown)}; known: "
                        f"{list(_ZENOH_KEYS)}")
    loopback_only = z.get("loopback_only", True)
    if not isinstance(loopback_only, bool):
        raise CellError(f"{where} loopback_only must be true or false, got "
                        f"{loopback_only!r}")
    endpoints = {}
    for name, default in (("connect", ()), ("listen", ("tcp/127.0.0.1:7450",))):
        value = z.get(name, default)
        if not isinstance(value, list | tuple) or not all(isinstance(e, str) for e in value):
            raise CellError(f"{where} {name} must be a list of endpoints such as "
                            f"[\"tcp/127.0.0.1:7447\"], got {value!r}")
        endpoints[name] = tuple(value)

    def file(name: str) -> Path | None:
        value = z.get(name)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise CellError(f"{where} {name} must be a file name, got {value!r}")
        f = Path(value) if Path(value).is_absolute() else p.parent / value
        if not f.is_file():
            raise CellError(f"{where} {name} = {value!r}: no such file {f}")
        return f

    user, password_file = z.get("user"), file("password_file")
    if (user is None) != (password_file is None):
        raise CellError(f"{where} user and password_file go together (usrpwd), got "
                        f"user={user!r}, password_file={z.get('password_file')!r}")
    credentials = None
    if user is not None and password_file is not None:
        if not isinstance(user, str) or not user or ":" in user:
            raise CellError(f"{where} user must be a name without ':', got {user!r}")
        lines = password_file.read_text().splitlines()
        if not lines or not lines[0].strip():
            raise CellError(f"{where} password_file {password_file} is empty")
        credentials = Credentials(user, lines[0].strip())
    acl = z.get("access_control")
    access_control = None
    if acl is not None:
        if not isinstance(acl, dict) or set(acl) - set(_ACL_KEYS):
            raise CellError(f"{where}.access_control must be a table of "
                            f"{list(_ACL_KEYS)}, got {acl!r}")
        lists = {}
        for name in _ACL_KEYS:
            users = acl.get(name, ["controller"] if name == "controller_users" else [])
            if not isinstance(users, list) or not all(isinstance(u, str) and u
                                                      for u in users):
                raise CellError(f"{where}.access_control {name} must be a list of "
                                f"non-empty strings, got {users!r}")
            lists[name] = tuple(users)
        if not lists["bridge_ids"]:
            raise CellError(f"{where}.access_control needs bridge_ids = [\"<id>\"]: the Zenoh "
                            "id of zenoh-bridge-ros1 (the id in its config; usrpwd names only "
                            "the side that connects, so the controller's own link to the "
                            "bridge is denied without it)")
        try:
            access_control = AccessControl(**lists)
        except SessionError as exc:
            raise CellError(f"{where}.access_control: {exc}") from None
    return {"loopback_only": loopback_only, **endpoints, "zenoh_config": file("config"),
            "credentials": credentials, "dictionary_file": file("dictionary_file"),
            "access_control": access_control}


class RobotCell(Cell):
    """Baxter over zenoh-bridge-ros1 + the CAN scale, paced by the wall clock.

    The controller talks to the bridge directly (no :class:`~drivers.arm.endpoint.
    ArmEndpoint` in between), so the arm is wrapped in the endpoints' watchdog
    (:class:`~drivers.arm.guarded.GuardedArm`, wall clock): a set point outside the joint
    limits or stepping more than ``max_step_rad`` never reaches Baxter.

    Between pours (:meth:`prepare_next`, after every trial: from the trial service's
    ``after_trial`` once the result is sent, else at the start of the next trial): the arm
    moves home (a Ruckig move through the watchdog and the one streaming loop), then the
    cell waits for the operator to empty the cup and refill the bottle
    (:class:`~baxter_pour.cell.operator.OperatorDesk`: Enter on ``terminal``, or
    ``baxter-pour confirm`` over Zenoh). Before every trial the arm is enabled again
    (``enable`` re-sends Baxter's one-shot settings).

    The turntable: the cell follows ``pour/<cell>/turntable/state``
    (:class:`~drivers.turntable.follower.LinkTurntable`) and plans each pour with the
    phase predicted from the latest state for the stream's start; a trial is refused
    (failed, nothing moved, the reason naming the age of the last state) when that state
    is missing or older than ``[turntable] max_age_s``.

    The left arm's states: every :class:`JointState` Baxter's driver receives is published
    on ``pour/<cell>/arm/left/state`` (``STATE_QOS``, as a simulated cell's), from the Zenoh
    thread that received it, at most :data:`ARM_STATE_MAX_HZ` a second; the publisher is
    declared by :meth:`start` and undeclared by :meth:`close`.
    """

    simulated = False

    def __init__(self, config: RobotCellConfig, session: LinkSession, *,
                 terminal: TextIO | None = None) -> None:
        self.config = config
        self.name = config.name
        self.geometry = config.geometry
        self.session = session
        try:
            self.executor_config = ExecutorConfig(**config.executor)
        except TypeError as exc:
            raise CellError(f"[executor] section: {exc}") from exc
        self.watchdog = config.watchdog_config()
        self.turntable_config = config.turntable_config()
        self.turntable = LinkTurntable(session, self.name,
                                       stale_after_s=self.turntable_config.max_age_s)
        #: The executor's ``turntable_phase`` (None: the geometry's fixed phase, which
        #: misses a turning cup: only a test sets it, to show that it does).
        self.turntable_phase: TurntablePhase | None = self.turntable.phase_at
        self._seed_ignored = False  # a trial's noise seed was ignored (logged once)
        self.reader = DriverScaleReader()
        self._stack: contextlib.ExitStack | None = None
        self._arm: GuardedArm | None = None
        self.on_step: Callable[[int, JointState], None] | None = None
        self.operator = OperatorDesk(self.name, session, terminal=terminal)
        self.trials_run = 0
        self._pending = ""
        """Why the next pour must be prepared first ("" = ready: nothing poured yet)."""
        self._lock = threading.RLock()
        self._arm_state_lock = threading.Lock()
        self._arm_state_pub: zenoh.Publisher | None = None
        self._arm_state_limit = _RateLimit(ARM_STATE_MAX_HZ, ARM_STATE_BURST)
        self.arm_states_published = 0
        self.arm_states_dropped = 0
        """Left-arm states not published: over :data:`ARM_STATE_MAX_HZ`."""

    def start(self) -> Self:
        if self._stack is not None:
            return self
        from drivers.baxter.arm import BaxterArm, BaxterConfig

        stack = contextlib.ExitStack()
        try:
            try:
                bcfg = BaxterConfig(**self.config.baxter)
            except TypeError as exc:
                raise CellError(f"[baxter] section: {exc}") from exc
            arm = BaxterArm(bcfg, self.session)
            stack.enter_context(arm)
            self._arm_state_pub = self.session.publisher(keys.arm_state(self.name, bcfg.limb),
                                                         STATE_QOS)
            stack.callback(self._undeclare_arm_state)
            arm.on_state = self._publish_arm_state
            arm.enable()
            self._arm = GuardedArm(arm, baxter_left_arm_limits(), self.watchdog)
            scfg = self.config.scale_config()
            node = ScaleNode(scfg, self.session, self.name, on_reading=self.reader.on_reading)
            stack.enter_context(node)
            stack.enter_context(self.operator)
            stack.enter_context(self.turntable)
            self.reader.driver, self.reader.node = node.driver, node
            self._stack = stack
            self._clock = WallClock()
        except BaseException:
            stack.close()
            raise
        log.info("robot cell %s started (Baxter via zenoh-bridge-ros1, scale on %s, "
                 "turntable from %s)", self.name, scfg.channel,
                 keys.turntable_state(self.name))
        return self

    def close(self) -> None:
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()
        self._arm = None
        self.reader.driver = self.reader.node = None

    def _publish_arm_state(self, state: JointState) -> None:
        """BaxterArm's ``on_state`` (a Zenoh thread): the state on ``pour/<cell>/arm/left/
        state``, unless the cell is closing or the robot sends faster than
        :data:`ARM_STATE_MAX_HZ`."""
        now = time.monotonic()
        with self._arm_state_lock:
            pub = self._arm_state_pub
            if pub is None:
                return
            if not self._arm_state_limit.allow(now):
                self.arm_states_dropped += 1
                return
            self.arm_states_published += 1
            pub.put(encode(state))

    def _undeclare_arm_state(self) -> None:
        with self._arm_state_lock:  # a state being published finishes first
            pub, self._arm_state_pub = self._arm_state_pub, None
        if pub is not None and self.session.is_open:
            self.session.undeclare(pub)

    @property
    def arm(self) -> GuardedArm:
        """Baxter's arm behind the controller's watchdog."""
        if self._arm is None:
            raise CellError(f"robot cell {self.name!r} is not started")
        return self._arm

    def _executor(self) -> TrialExecutor:
        return TrialExecutor(self.arm, self.reader, self._clock, self.geometry,
                             config=self.executor_config, simulated=False,
                             turntable_phase=self.turntable_phase, on_step=self.on_step,
                             weigh_bottle=True)  # Baxter's efforts carry the payload

    def run_trial(self, tilt: Tilt, *, seed: int | None = None,
                  observer: TrialObserver | None = None) -> TrialOutcome:
        """One pour on the robot. ``seed`` (a simulated cell's noise seed) means nothing
        to a real cell: ignored, said once in the log. ``observer``: told the trial
        (:meth:`Cell.run_trial`): the executor's calls, and every scale reading and
        turntable state the cell receives while the executor runs (on their receiving
        threads)."""
        if seed is not None and not self._seed_ignored:
            self._seed_ignored = True
            log.info("robot cell %s: ignoring the trial's noise seed %r (a real cell's "
                     "noise is its own; said once)", self.name, seed)
        if self._arm is None:
            raise CellError(f"robot cell {self.name!r} is not started")
        with self._lock:
            if self._pending:
                try:
                    self.prepare_next(self._pending)
                except CellError as exc:  # nothing moved for this trial: say why
                    return log_outcome(self.name, TrialOutcome.failed(
                        tilt, f"the pour could not be prepared: {exc}", simulated=False))
            try:
                self._arm.enable()  # Baxter's one-shot settings again, before every trial
            except DriverError as exc:  # the executor refuses a disabled arm, saying so
                log.warning("robot cell %s: enable before the trial failed: %s", self.name,
                            exc)
            # The first reading after start may take a frame period to arrive.
            if not self.reader.wait_for(lambda r: r.state != ScaleState.STALE, 1.0):
                log.warning("robot cell %s: no current scale reading after 1 s; the "
                            "executor will refuse the trial if it stays stale", self.name)
            refused = self._turntable_refusal()
            if refused:
                return log_outcome(self.name, TrialOutcome.failed(tilt, refused,
                                                                  simulated=False))
            ex = self._executor()
            self.trials_run += 1
            # Only this trial's own tare reaches the scale while it runs.
            obs = None if observer is None else (
                observer if isinstance(observer, Observers) else Observers(observer))
            with self.reader.trial_running(f"a trial of robot cell {self.name}"):
                if obs is not None:
                    self.reader.observer = obs
                    self.turntable.on_state = obs.turntable
                try:
                    outcome = log_outcome(self.name, ex.run(tilt, observer=obs))
                finally:
                    self.reader.observer = None
                    self.turntable.on_state = None
            # Whatever happened, the next pour starts from home with a full bottle and an
            # empty cup; until then the cell is busy preparing it.
            self._pending = (f"after trial {self.trials_run} ({outcome.status.value}"
                             + (f": {outcome.reason}" if outcome.reason else "") + ")")
            self.operator.set_state("preparing")
            return outcome

    def _turntable_refusal(self) -> str:
        """Why the trial cannot start for the turntable ("" = it can): no current state
        within ``[turntable] wait_s`` (the executor checks again at the stream's start)."""
        if self.turntable_phase is None:
            return ""
        tt = self.turntable
        if tt.wait_fresh(self.turntable_config.wait_s):
            return ""
        reason = (f"turntable: {tt.stale_reason()} on {keys.turntable_state(self.name)}; "
                  "is baxter-pour turntable running, its drive operational?")
        log.warning("robot cell %s: trial refused: %s", self.name, reason)
        return reason

    def after_trial(self) -> None:
        """The trial service sent the result: prepare the next pour now (home, then the
        operator), while the client decides what to pour next."""
        with self._lock:
            if self._pending:
                self.prepare_next(self._pending)

    def busy(self) -> str:
        return self.operator.busy()

    def interrupt(self) -> None:
        self.operator.cancel()

    def prepare_next(self, reason: str) -> None:
        """Home (a Ruckig move through the watchdog), then the operator step: block until
        the operator confirms that the cup is empty and the bottle full. :class:`CellError`
        if the arm cannot go home (the next trial tries again)."""
        with self._lock:
            self.operator.set_state("preparing")
            try:
                log.info("robot cell %s: preparing the next pour (%s)", self.name, reason)
                self._move_home(reason)
                self.operator.wait_for_operator(reason)
                self._pending = ""
            finally:
                self.operator.set_state("ready")

    def home(self) -> str:
        with self._lock:
            return self._move_home("home requested")

    def _move_home(self, reason: str) -> str:
        arm = self.arm
        try:
            arm.enable()
            st = arm.read_state(timeout_s=self.executor_config.arm_state_timeout_s)
            if st.status in HARDWARE_STATES:
                raise CellError(f"robot cell {self.name}: cannot move home ({reason}): arm "
                                f"{st.status}" + (f" ({st.reason})" if st.reason else "")
                                + "; clear it on the robot, reset and enable")
            by_name = dict(zip(st.names, st.positions_rad, strict=True))
            off = max(abs(by_name[n] - h) for n, h in zip(arm.joint_names,
                                                         self.geometry.home_q_rad,
                                                         strict=True))
            if off <= self.executor_config.home_tolerance_rad:
                done = f"already home (within {off:.4f} rad)"
                log.info("robot cell %s: %s (%s)", self.name, done, reason)
                return done
            arm.hold()  # the move starts from the measured pose, at rest
            done = self._executor().move_to(st, self.geometry.home_q_rad, "home")
        except (DriverError, PlanningError, TrialError, KeyError) as exc:
            with contextlib.suppress(DriverError):
                arm.hold()
            log.error("robot cell %s: move home failed (%s): %s", self.name, reason, exc)
            raise CellError(f"robot cell {self.name}: move home failed ({reason}): {exc}") \
                from exc
        with contextlib.suppress(DriverError):
            arm.hold()
        log.info("robot cell %s: %s (%s)", self.name, done, reason)
        return done
