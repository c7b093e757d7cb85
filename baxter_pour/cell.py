"""The cell controller node: serves ``pour/<cell>/trial`` (JSON
:class:`~drivers.link.messages.TrialRequest` → :class:`~.messages.TrialResult`).

Two kinds of cell behind one :class:`Cell` interface:

- :class:`SimCell`: the MuJoCo cell in this process. The arm is a
  :class:`~sim.arm.SimArm` in ``SIM_TIME`` mode behind the endpoints' watchdog on sim
  time (:class:`~drivers.arm.guarded.GuardedArm`), and the executor's clock steps the
  physics, so a simulated trial runs as fast as the simulation; the emulated scale sends
  its CAN frames on a python-can ``virtual`` bus that the real
  :class:`~drivers.scale.driver.ScaleDriver` reads (the CAN path is exercised), and after
  each step the clock waits until the driver has seen the sim's latest frame, so readings
  are in step with sim time. Each trial after the first starts by resetting the sim in
  place (bottle refilled, cup emptied, arm at home).
- :class:`RobotCell`: Baxter through zenoh-bridge-ros1
  (:class:`~drivers.baxter.arm.BaxterArm`) and the CAN scale, paced by the wall clock,
  configured by a TOML file (:class:`RobotCellConfig`).

:class:`CellController` runs one trial at a time on a worker thread (never on a Zenoh
callback thread), answers each query with the result, records every trial in an optional
:class:`~baxter_pour.store.TrialStore` (``started`` before anything moves), and holds the
liveliness token ``pour/<cell>/alive/controller`` through its session.
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import json
import queue
import threading
import tomllib
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import zenoh

from baxter_pour.trial import (
    Clock,
    ExecutorConfig,
    TrialError,
    TrialExecutor,
    TrialOutcome,
    TrialStatus,
    WallClock,
)
from drivers import resources
from drivers.arm.guarded import IN_PROCESS_WATCHDOG, GuardedArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.errors import ScaleError
from drivers.limits import baxter_left_arm_limits
from drivers.link import MessageError, keys
from drivers.link.messages import (
    ScaleState,
    TrialRequest,
    TrialResult,
    WeightReading,
    decode_json,
    encode_json,
)
from drivers.link.session import LinkSession, SessionConfig
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.node import ScaleNode
from trajectories.cell import CellGeometry

__all__ = [
    "Cell",
    "CellController",
    "CellError",
    "DriverScaleReader",
    "RobotCell",
    "RobotCellConfig",
    "SimCell",
    "describe_cell",
    "outcome_from_result",
    "request_trial",
]

class CellError(TrialError):
    """A cell that cannot be built or served (bad config, not started, sync lost)."""


class DriverScaleReader:
    """The executor's view of a :class:`ScaleDriver`: the latest reading (fed by the
    driver's receive thread through :meth:`on_reading`) and a tare that lets a simulated
    clock run while the driver waits for the transmitter's confirmation."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._latest: WeightReading | None = None
        self.driver: ScaleDriver | None = None

    def on_reading(self, reading: WeightReading) -> None:
        with self._cond:
            self._latest = reading
            self._cond.notify_all()

    def latest(self) -> WeightReading | None:
        with self._cond:
            return self._latest

    def wait_for(self, pred: Callable[[WeightReading], bool], timeout_s: float) -> bool:
        """True once the latest reading satisfies ``pred`` (checked at once), else False
        after ``timeout_s`` wall seconds."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._latest is not None and pred(self._latest), timeout_s)

    def tare(self, clock: Clock, timeout_s: float) -> WeightReading:
        driver = self.driver
        if driver is None:
            raise ScaleError("scale reader has no driver (the cell is not started)")
        if isinstance(clock, WallClock):
            return driver.tare(timeout_s)
        # A simulated transmitter answers only as its sim advances: let the driver wait
        # for the confirmation on a helper thread while this one runs the clock.
        box: list[WeightReading | BaseException] = []
        done = threading.Event()

        def work() -> None:
            try:
                box.append(driver.tare(timeout_s))
            except BaseException as exc:  # handed to the caller below
                box.append(exc)
            finally:
                done.set()

        th = threading.Thread(target=work, name="scale-tare", daemon=True)
        th.start()
        deadline = clock.now_s() + timeout_s
        period = driver.config.period_s
        while not done.wait(0.001):
            if clock.now_s() < deadline:
                clock.sleep_until(clock.now_s() + period)
        th.join()
        result = box[0]
        if isinstance(result, BaseException):
            raise result
        return result


class Cell(abc.ABC):
    """A cell the controller can run trials on: ``with cell: cell.run_trial(tilt)``."""

    name: str
    simulated: bool
    geometry: CellGeometry

    @abc.abstractmethod
    def start(self) -> Self: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def run_trial(self, tilt: Any) -> TrialOutcome: ...

    def after_trial(self) -> None:
        """Called by the controller after a result was sent (e.g. reset a simulated cell)."""
        return None

    def describe(self) -> dict[str, Any]:
        """Cell and configuration, for the trial store."""
        return {"name": self.name, "simulated": self.simulated,
                "geometry": self.geometry.to_dict()}

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------- simulated


class _SyncedSimClock:
    """The sim's time; ``sleep_until`` steps the sim, then has the scale driver receive
    every frame the emulated scale sent meanwhile (in this thread: no handoff, readings
    exactly in step with sim time)."""

    simulated = True

    def __init__(self, cell: SimCell) -> None:
        self._cell = cell

    def now_s(self) -> float:
        return self._cell.arm.sim_time_s()

    def sleep_until(self, t_s: float) -> None:
        cell = self._cell
        cell.arm.advance_to(t_s)
        cell.sync_scale()


class SimCell(Cell):
    """The simulated cell in this process (see the module doc).

    ``session``: if given, the scale's readings are also published on the link
    (``pour/<cell>/scale/weight``, and its tare queryable) through a
    :class:`~drivers.scale.node.ScaleNode`. ``seed``: the sim's seed of the first
    trial; each later trial uses the next (trial-to-trial spread with a
    :class:`~sim.config.NoiseConfig`).
    """

    simulated = True

    def __init__(self, name: str = "sim", geometry: CellGeometry | None = None, *,
                 seed: int = 0, session: LinkSession | None = None,
                 executor_config: ExecutorConfig | None = None,
                 sim_config: Any = None,
                 watchdog: WatchdogConfig = IN_PROCESS_WATCHDOG) -> None:
        self.name = keys.validate_name(name, "cell")
        self.watchdog = watchdog
        self.geometry = geometry or CellGeometry()
        self.seed = seed
        self.session = session
        self.executor_config = executor_config or ExecutorConfig()
        self._sim_config_base = sim_config
        self.trials_run = 0
        self._sim: Any = None
        self._arm: Any = None
        self._guarded: GuardedArm | None = None
        self._stack: contextlib.ExitStack | None = None
        self.reader = DriverScaleReader()
        self.can_channel = ""
        self._dirty = False
        self._frames_polled = -1
        self.on_step: Callable[[int, Any], None] | None = None

    @property
    def arm(self) -> Any:
        if self._arm is None:
            raise CellError(f"sim cell {self.name!r} is not started")
        return self._arm

    @property
    def guarded(self) -> GuardedArm:
        """The arm as the executor drives it: the SimArm behind the endpoints' watchdog
        on sim time (joint limits and the step per command checked before anything moves;
        ``watchdog.timeout_s`` of silence → hold)."""
        if self._guarded is None:
            raise CellError(f"sim cell {self.name!r} is not started")
        return self._guarded

    @property
    def sim(self) -> Any:
        if self._sim is None:
            raise CellError(f"sim cell {self.name!r} is not started")
        return self._sim

    def sim_config(self) -> Any:
        from sim.config import ScaleConfig as SimScaleConfig
        from sim.config import SimConfig

        cfg = SimConfig.for_cell(self.geometry, self._sim_config_base)
        return dataclasses.replace(cfg, scale=dataclasses.replace(
            cfg.scale if self._sim_config_base is not None else SimScaleConfig(),
            interface="virtual", can_channel=self.can_channel))

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["sim_seed"] = self.seed + self.trials_run
        return d

    def start(self) -> Self:
        if self._stack is not None:
            return self
        from sim.arm import ClockMode, SimArm
        from sim.pour import PourSim

        # A channel of our own: other cells in this process must not hear our frames.
        self.can_channel = f"baxter-pour-{self.name}-{uuid.uuid4().hex[:8]}"
        cfg = self.sim_config()
        stack = contextlib.ExitStack()
        try:
            self._sim = stack.enter_context(PourSim(cfg, seed=self.seed))
            self._arm = SimArm(self._sim, ClockMode.SIM_TIME)
            stack.enter_context(self._arm)
            self._arm.enable()
            self._guarded = GuardedArm(self._arm, baxter_left_arm_limits(), self.watchdog,
                                       clock=self._arm.sim_time_s)
            period = 1.0 / cfg.scale.rate_hz
            # No receive thread: the clock polls the driver after each step, and the
            # executor judges staleness on sim time.
            scfg = ScaleConfig(interface="virtual", channel=self.can_channel,
                               period_s=period)
            if self.session is not None:
                node = ScaleNode(scfg, self.session, self.name,
                                 on_reading=self.reader.on_reading, receive_thread=False)
                stack.enter_context(node)
                self.reader.driver = node.driver
            else:
                driver = ScaleDriver(scfg, on_reading=self.reader.on_reading,
                                     receive_thread=False)
                stack.enter_context(driver)
                self.reader.driver = driver
            self._stack = stack
            resources.track(self, "sim-cell", self.name)
            self._clock = _SyncedSimClock(self)
            # The sim's first frames went out before the driver listened: run it a few
            # frame periods so that the driver has a current reading.
            self._clock.sleep_until(self._arm.sim_time_s() + 3 * period)
        except BaseException:
            stack.close()
            self._stack = None
            self._sim = self._arm = self._guarded = None
            raise
        return self

    def close(self) -> None:
        stack, self._stack = self._stack, None
        try:
            if stack is not None:
                stack.close()
        finally:
            self._sim = self._arm = self._guarded = None
            self.reader.driver = None
            resources.untrack(self)

    def sync_scale(self, force: bool = False) -> None:
        """Have the scale driver receive every frame waiting on the CAN bus.

        The emulated scale is the only sender of weight frames on the cell's own channel,
        so when it has sent nothing since the last poll there is nothing to receive: the
        poll is skipped (most physics steps end between two frames), and otherwise it
        stops after the frames sent (no final empty receive). ``force``: poll until the
        bus is empty (after the sim was reset and its frame count restarted)."""
        driver = self.reader.driver
        if driver is None:
            raise CellError(f"sim cell {self.name!r} is not started")
        sent = self.sim.scale_frames_sent
        if force or sent < self._frames_polled:
            self._frames_polled = sent
            driver.poll()
        elif sent != self._frames_polled:
            new, self._frames_polled = sent - self._frames_polled, sent
            driver.poll(max_frames=new)

    def reset(self) -> None:
        """A fresh pour: bottle refilled, cup emptied and tared, arm at home (the sim is
        reset in place with the next seed: what a newly opened sim of that seed does,
        without rebuilding the model)."""
        sim = self.sim
        with self.arm.locked():
            sim.reset(seed=self.seed + self.trials_run)
            # A new sim restarts its clock: the watchdog's last command is from the old
            # time line. Hold (reference = the measured pose) until the next stream.
            self.guarded.hold()
        self.sync_scale(force=True)
        self._dirty = False

    def executor(self) -> TrialExecutor:
        def phase(t_s: float) -> float:
            st = self.arm.sim_state()
            return float(st.turntable_angle_rad
                         + self.geometry.turntable_speed_rad_s * (t_s - st.t_s))

        return TrialExecutor(self.guarded, self.reader, self._clock, self.geometry,
                             config=self.executor_config, turntable_phase=phase,
                             simulated=True, on_step=self.on_step)

    def run_trial(self, tilt: Any) -> TrialOutcome:
        """One pour; a cell that has poured before is reset first (as a technician
        refills the bottle and empties the cup before the next pour), so that between
        trials the sim shows how the last one ended."""
        if self._dirty:
            self.reset()
        self.trials_run += 1
        self._dirty = True
        return self.executor().run(tilt)


# ---------------------------------------------------------------------------- robot


_ROBOT_SECTIONS = ("name", "geometry", "zenoh", "baxter", "scale", "executor", "watchdog")
_ZENOH_KEYS = ("connect", "listen", "loopback_only")


@dataclass(frozen=True)
class RobotCellConfig:
    """A real cell, from TOML (``baxter_pour/examples/robot-cell.toml`` is a commented sample)::

        name = "lab1"
        geometry = "cell.toml"          # optional: trajectories' CellGeometry file
        [zenoh]
        connect = ["tcp/127.0.0.1:7447"]  # zenoh-bridge-ros1 (and the other nodes)
        listen = ["tcp/127.0.0.1:7460"]
        loopback_only = true            # false: endpoints on other hosts allowed
        [baxter]                        # any BaxterConfig field
        namespace = "*"
        speed_ratio = 1.0
        [scale]                         # any ScaleConfig field, plus the profile's node_id
        interface = "socketcan"
        channel = "can0"
        node_id = 1
        period_s = 0.02
        [executor]                      # optional: any ExecutorConfig field
        tracking_error_max_rad = 0.15
        [watchdog]                      # optional: WatchdogConfig's max_step_rad, timeout_s
        max_step_rad = 0.05
    """

    name: str
    geometry: CellGeometry
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    baxter: dict[str, Any]
    scale: dict[str, Any]
    executor: dict[str, Any]
    watchdog: dict[str, Any] = dataclasses.field(default_factory=dict)
    loopback_only: bool = True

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
        z = data.get("zenoh", {})
        unknown = set(z) - set(_ZENOH_KEYS)
        if unknown:
            raise CellError(f"{p}: [zenoh] section: unknown keys {sorted(unknown)}; known: "
                            f"{list(_ZENOH_KEYS)}")
        loopback_only = z.get("loopback_only", True)
        if not isinstance(loopback_only, bool):
            raise CellError(f"{p}: [zenoh] loopback_only must be true or false, got "
                            f"{loopback_only!r}")
        return cls(
            name=keys.validate_name(str(data["name"]), "cell"),
            geometry=geometry,
            connect=tuple(z.get("connect", ())),
            listen=tuple(z.get("listen", ("tcp/127.0.0.1:7450",))),
            baxter=dict(data.get("baxter", {})),
            scale=dict(data.get("scale", {})),
            executor=dict(data.get("executor", {})),
            watchdog=dict(data.get("watchdog", {})),
            loopback_only=loopback_only,
        )

    def session_config(self) -> SessionConfig:
        """The controller's Zenoh session of this cell."""
        return SessionConfig(listen=self.listen, connect=self.connect,
                             loopback_only=self.loopback_only)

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


class RobotCell(Cell):
    """Baxter over zenoh-bridge-ros1 + the CAN scale, paced by the wall clock.

    The controller talks to the bridge directly (no :class:`~drivers.arm.endpoint.
    ArmEndpoint` in between), so the arm is wrapped in the endpoints' watchdog
    (:class:`~drivers.arm.guarded.GuardedArm`, wall clock): a set point outside the joint
    limits or stepping more than ``max_step_rad`` never reaches Baxter.
    """

    simulated = False

    def __init__(self, config: RobotCellConfig, session: LinkSession) -> None:
        self.config = config
        self.name = config.name
        self.geometry = config.geometry
        self.session = session
        try:
            self.executor_config = ExecutorConfig(**config.executor)
        except TypeError as exc:
            raise CellError(f"[executor] section: {exc}") from exc
        self.watchdog = config.watchdog_config()
        self.reader = DriverScaleReader()
        self._stack: contextlib.ExitStack | None = None
        self._arm: GuardedArm | None = None
        self.on_step: Callable[[int, Any], None] | None = None

    def start(self) -> Self:
        if self._stack is not None:
            return self
        from drivers.baxter.arm import BaxterArm, BaxterConfig
        from drivers.scale.profile import ScaleProfile

        stack = contextlib.ExitStack()
        try:
            try:
                bcfg = BaxterConfig(**self.config.baxter)
            except TypeError as exc:
                raise CellError(f"[baxter] section: {exc}") from exc
            arm = BaxterArm(bcfg, self.session)
            stack.enter_context(arm)
            arm.enable()
            self._arm = GuardedArm(arm, baxter_left_arm_limits(), self.watchdog)
            s = dict(self.config.scale)
            profile = ScaleProfile(node_id=int(s.pop("node_id", 1)))
            try:
                scfg = ScaleConfig(profile=profile, **s)
            except TypeError as exc:
                raise CellError(f"[scale] section: {exc}") from exc
            node = ScaleNode(scfg, self.session, self.name, on_reading=self.reader.on_reading)
            stack.enter_context(node)
            self.reader.driver = node.driver
            self._stack = stack
            self._clock = WallClock()
        except BaseException:
            stack.close()
            raise
        return self

    def close(self) -> None:
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()
        self._arm = None
        self.reader.driver = None

    @property
    def arm(self) -> GuardedArm:
        """Baxter's arm behind the controller's watchdog."""
        if self._arm is None:
            raise CellError(f"robot cell {self.name!r} is not started")
        return self._arm

    def run_trial(self, tilt: Any) -> TrialOutcome:
        if self._arm is None:
            raise CellError(f"robot cell {self.name!r} is not started")
        # The first reading after start may take a frame period to arrive.
        self.reader.wait_for(lambda r: r.state != ScaleState.STALE, 1.0)
        ex = TrialExecutor(self._arm, self.reader, self._clock, self.geometry,
                           config=self.executor_config, simulated=False, on_step=self.on_step)
        return ex.run(tilt)


# ---------------------------------------------------------------------------- controller


class CellController:
    """Serve ``cell``'s trials on ``pour/<cell>/trial`` through ``session``.

    ``store``: a :class:`~baxter_pour.store.TrialStore` recording every trial served
    (``started`` before the motion, then completed). Trials run one at a time, in arrival
    order, on the controller's worker thread.
    """

    def __init__(self, cell: Cell, session: LinkSession, store: Any = None) -> None:
        self.cell = cell
        self.session = session
        self.store = store
        self._queue: queue.Queue[zenoh.Query | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._qbl: Any = None
        self.served = 0
        self.errors: list[BaseException] = []

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._work, name=f"cell-{self.cell.name}",
                                        daemon=True)
        resources.track(self, "cell-controller", self.cell.name)
        self._thread.start()
        self._qbl = self.session.queryable(keys.trial(self.cell.name), self._queue.put)
        self._info = self.session.queryable(keys.cell_info(self.cell.name), self._on_info)
        return self

    def _on_info(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.cell.describe()).encode())

    def close(self) -> None:
        if self._qbl is not None and self.session.is_open:
            self.session.undeclare(self._qbl)
            self.session.undeclare(self._info)
        self._qbl = None
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=60.0)
            self._thread = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _work(self) -> None:
        while True:
            query = self._queue.get()
            if query is None:
                return
            try:
                self._serve(query)
            except Exception as exc:  # reported to the client, kept for the operator
                self.errors.append(exc)
                with contextlib.suppress(zenoh.ZError):
                    query.reply_err(f"cell {self.cell.name}: {type(exc).__name__}: {exc}"
                                    .encode())
            finally:
                # Dropping the query sends its final response: a client consolidating the
                # replies (Zenoh's default for get) receives the result only then, so this
                # comes before anything else the cell does.
                del query
            try:
                # The next pour gets ready while the result travels.
                self.cell.after_trial()
            except Exception as exc:  # the next trial reports the cell as broken
                self.errors.append(exc)

    def _serve(self, query: zenoh.Query) -> None:
        payload = query.payload
        try:
            req = decode_json(payload.to_bytes() if payload is not None else b"", TrialRequest)
        except MessageError as exc:
            query.reply_err(f"not a trial request: {exc}".encode())
            return
        result = self.execute(req)
        query.reply(query.key_expr, encode_json(result))
        self.served += 1

    def execute(self, req: TrialRequest) -> TrialResult:
        """Run one requested trial (recorded in the store when there is one)."""
        row = None
        if self.store is not None:
            row = self.store.begin(
                trial_id=req.trial_id, params=req.tilt, target_g=req.target_g,
                cell=self.cell.describe(), simulated=self.cell.simulated,
                campaign=str(req.options.get("campaign", "")) or None,
                role=str(req.options.get("role", "teleop")),
            )
        try:
            outcome = self.cell.run_trial(req.tilt)
        except BaseException as exc:
            if row is not None:
                self.store.fail(row, f"cell error: {type(exc).__name__}: {exc}")
            raise
        if row is not None:
            self.store.complete(row, outcome)
        return outcome.to_result(req.trial_id)


def request_trial(session: LinkSession, cell: str, req: TrialRequest, *,
                  timeout_s: float = 120.0) -> TrialResult:
    """Ask ``cell`` for one trial over the link and wait for its result."""
    reply = session.query(keys.trial(cell), encode_json(req), timeout_s=timeout_s)
    return decode_json(reply, TrialResult)


def describe_cell(session: LinkSession, cell: str, *, timeout_s: float = 5.0) -> dict[str, Any]:
    """The description a running cell controller gives of itself."""
    reply = session.query(keys.cell_info(cell), timeout_s=timeout_s)
    try:
        info = json.loads(reply)
    except ValueError as exc:
        raise CellError(f"cell {cell!r} sent an undecodable description: {exc}") from exc
    if not isinstance(info, dict):
        raise CellError(f"cell {cell!r} sent a description that is not an object: {info!r}")
    return info


def outcome_from_result(result: TrialResult, params: Any) -> TrialOutcome:
    """The executor's :class:`TrialOutcome` as seen through the link."""
    return TrialOutcome(
        status=TrialStatus(result.status), reason=result.detail,
        params=tuple(float(v) for v in params), measured_g=result.measured_g,
        scale_state=result.scale_state,
        tracking_error_rad=(result.tracking_error_rad
                            if result.tracking_error_rad is not None else float("nan")),
        plan_digest=result.plan_digest,
        plan_duration_s=(result.plan_duration_s
                         if result.plan_duration_s is not None else float("nan")),
        started_ns=result.started_ns, finished_ns=result.finished_ns,
        timings_s=dict(result.timings_s), simulated=result.simulated,
    )
