"""The simulated cell in this process.

The arm is a :class:`~sim.arm.SimArm` in ``SIM_TIME`` mode behind the endpoints' watchdog
on sim time (:class:`~drivers.arm.guarded.GuardedArm`), and the executor's clock steps the
physics, so a simulated trial runs as fast as the simulation; the emulated scale sends its
CAN frames on a python-can ``virtual`` bus that the real
:class:`~drivers.scale.driver.ScaleDriver` reads (the CAN path is exercised), and after
each step the clock waits until the driver has seen the sim's latest frame, so readings
are in step with sim time. Each trial after the first starts by resetting the sim in place
(bottle refilled, cup emptied, arm at home).

Served on the link (``baxter-pour cell --sim``: a :class:`~baxter_pour.cell.service.
CellController` over a SimCell with a session and ``stream_rate_hz``), the cell is a cell
like the real one to every other node: it publishes the left arm's state
(``pour/<cell>/arm/left/state``) and the turntable's (``pour/<cell>/turntable/state``)
every ``1 / stream_rate_hz`` of *sim* time, between trials and during them; the scale's
readings go out on ``pour/<cell>/scale/weight`` as the driver receives them, and its tare
queryable answers. Between trials the sim runs on in real time (the arm holding, the
turntable turning, the scale reading); during a trial the executor has the sim to itself
and runs it as fast as it can, so the streams come faster than real time then.

Stamps are on the sim's own time line (:class:`_TimeLine`): sim time placed on the wall
clock at the start of each trial (and kept on it between trials, where the sim runs in
real time), so within a trial the stamps of all three streams advance with sim time (a
7.7 s pour simulated in 0.6 s carries 7.7 s of stamps), and between trials they are the
wall clock, as a real cell's are. When the streams resume after a trial that ran faster
than real time, their stamps return to the wall clock (``seq`` keeps increasing).

The trial starts from a reset sim whatever ran between trials, so the results do not
depend on how long the cell idled. The arm's command key is not served: the cell's arm is
its controller's, as Baxter's is the robot cell's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
import time
import tomllib
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

import msgspec
import zenoh

from baxter_pour.cell.interface import Cell, Tilt, check_seed, log_outcome
from baxter_pour.cell.recordings import (
    RECORDING_SECTION,
    RecordingSection,
    parse_recording_section,
)
from baxter_pour.cell.scale_reader import DriverScaleReader
from baxter_pour.errors import CellError
from baxter_pour.recording.observer import Observers, TrialObserver
from baxter_pour.trial import ExecutorConfig, TrialExecutor, TrialOutcome
from drivers import resources
from drivers.arm.guarded import IN_PROCESS_WATCHDOG, GuardedArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.limits import baxter_left_arm_limits
from drivers.link import keys
from drivers.link.messages import JointState, TurntableState, encode
from drivers.link.session import STATE_QOS, LinkSession
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.node import ScaleNode
from drivers.turntable.source import TurntableReading, TurntableSource, wrap_rad
from trajectories.cell import CellGeometry

if TYPE_CHECKING:  # sim (MuJoCo) is imported when the cell starts
    from sim.arm import SimArm
    from sim.config import SimConfig
    from sim.pour import PourSim

log = logging.getLogger(__name__)

__all__ = ["NOISE_ENABLED_KEY", "SIM_CELL_SECTIONS", "SIM_STREAM_RATE_HZ", "SimCell",
           "load_sim_config", "load_sim_recording"]

#: ``baxter-pour cell --sim``'s rate of the arm and turntable states, Hz of sim time
#: (the turntable's ≥ 50 Hz of the link's design; Baxter's SDK publishes at 100 Hz).
SIM_STREAM_RATE_HZ = 50.0
#: At most this much sim time per tick between trials, s: after a stall (a trial just
#: ended, a slow machine) the sim does not jump ahead to catch up.
_IDLE_MAX_STEP_S = 0.1
#: A reset sim runs at most this many scale frame periods for a usable reading.
_WARM_UP_MAX_FRAMES = 5
#: Highest ``stream_rate_hz`` accepted, Hz.
_STREAM_RATE_MAX_HZ = 1000.0


#: The sections of a sim cell TOML (``--sim-config FILE``;
#: baxter_pour/examples/sim-cell.toml is a commented sample).
SIM_CELL_SECTIONS = ("noise", RECORDING_SECTION)
#: ``[noise] enabled = false``: every noise source off (exact repeats, for tests).
NOISE_ENABLED_KEY = "enabled"


def load_sim_config(path: str | Path) -> SimConfig:
    """The simulated cell's :class:`~sim.config.SimConfig` of a sim cell TOML::

        [noise]                 # optional; unset keys keep sim.config.CELL_NOISE's values
        enabled = true          # false: no noise at all (then no other key)
        fill_std_g = 3.0        # any NoiseConfig field, in its unit
        [recording]             # optional: see load_sim_recording

    :class:`~baxter_pour.errors.CellError` (exit 2) naming the file, the key and the value
    for anything else: an unknown section or key, a value that is not a number, a negative
    one (the ``[recording]`` section's too)."""
    from sim.config import CELL_NOISE, NoiseConfig, SimConfig
    from sim.errors import SimConfigError

    p = Path(path)
    data = _read_sim_toml(p)
    section = data.get("noise", {})
    if not isinstance(section, dict):
        raise CellError(f"{p}: noise = {section!r} must be a [noise] table")
    fields = [f.name for f in dataclasses.fields(NoiseConfig)]
    values = dict(section)
    enabled = values.pop(NOISE_ENABLED_KEY, True)
    if not isinstance(enabled, bool):
        raise CellError(f"{p}: [noise] {NOISE_ENABLED_KEY} = {enabled!r} must be true or false")
    for key, value in values.items():
        if key not in fields:
            raise CellError(f"{p}: [noise] unknown key {key!r}; known: "
                            f"{[NOISE_ENABLED_KEY, *fields]}")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise CellError(f"{p}: [noise] {key} = {value!r} must be a number")
    if not enabled:
        if values:
            raise CellError(f"{p}: [noise] {NOISE_ENABLED_KEY} = false turns every source "
                            f"off; remove {sorted(values)} or set it true")
        log.info("%s: the sim cell's noise is off (exact repeats)", p)
        return SimConfig(noise=NoiseConfig())
    try:
        noise = dataclasses.replace(CELL_NOISE, **{k: float(v) for k, v in values.items()})
    except SimConfigError as exc:
        raise CellError(f"{p}: [noise] {exc}") from None
    return SimConfig(noise=noise)


def _read_sim_toml(p: Path) -> dict[str, Any]:
    """A sim cell TOML's tables, its sections checked (the ``[recording]`` one parsed)."""
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise CellError(f"{p}: cannot read the sim cell's config: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CellError(f"{p}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(SIM_CELL_SECTIONS))
    if unknown:
        raise CellError(f"{p}: unknown sections/keys {unknown}; known: "
                        f"{list(SIM_CELL_SECTIONS)}")
    parse_recording_section(p, data.get(RECORDING_SECTION, {}))
    return data


def load_sim_recording(path: str | Path) -> RecordingSection:
    """The ``[recording]`` section of a sim cell TOML (defaults when it has none)::

        [recording]
        enabled = true          # false: record nothing
        max_mb = 200            # a trial's file stops growing past this, MB
        directory = "recs"      # relative to this file (default: see
                                # baxter_pour.cell.recordings)

    :class:`~baxter_pour.errors.CellError` naming the file, the key and the value."""
    p = Path(path)
    return parse_recording_section(p, _read_sim_toml(p).get(RECORDING_SECTION, {}))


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
        if cell._observer is not None:
            # An observed trial: at most 1 / SIM_STREAM_RATE_HZ of sim time per step, so
            # the observer gets the turntable at that rate and every scale reading stamped
            # within a step of its frame, however long the executor sleeps (a settle poll,
            # a weighing window). The physics takes the same steps either way (whole
            # timesteps; the pauses only decide where the scale is polled).
            step = 1.0 / SIM_STREAM_RATE_HZ
            t = cell.arm.sim_time_s() + step
            while t < t_s:
                cell.arm.advance_to(t)
                cell.sync_scale()
                cell.publish_due_states()
                t += step
        cell.arm.advance_to(t_s)
        cell.sync_scale()
        cell.publish_due_states()

    def stamp_ns(self, t_s: float) -> int:
        """Sim time ``t_s`` on the cell's time line (:class:`_TimeLine`)."""
        return self._cell._time.stamp_ns(t_s)


class _SimTable(TurntableSource):
    """The sim's turntable behind the turntable sources' interface, on sim time: its
    latest state is the sim's own at this instant (never stale while the cell runs)."""

    def __init__(self, cell: SimCell) -> None:
        super().__init__(stale_after_s=1.0, clock=lambda: cell.arm.sim_time_s())
        self._cell = cell
        self._seq = 0

    def latest(self) -> TurntableReading | None:
        cell = self._cell
        if cell._arm is None:
            return None
        st = cell._arm.sim_state()
        self._seq += 1
        return TurntableReading(self._seq, st.t_s, wrap_rad(st.turntable_angle_rad),
                                cell.geometry.turntable_speed_rad_s)


class _TimeLine:
    """The cell's stamps: sim time ``t_s`` placed on the wall clock by an origin,
    ``stamp_ns(t_s) = origin_ns + t_s`` (see the module doc)."""

    def __init__(self) -> None:
        self.origin_ns = time.time_ns()
        self.last_ns = 0
        """The latest stamp handed out."""

    def anchor(self, t_s: float, at_ns: int | None = None) -> None:
        """From now on sim time ``t_s`` is stamped ``at_ns`` (default: the wall clock now)."""
        self.origin_ns = (time.time_ns() if at_ns is None else at_ns) - round(t_s * 1e9)

    def anchor_onward(self, t_s: float) -> None:
        """Anchor ``t_s`` at the wall clock now, or at the latest stamp if that is later
        (the sim ran ahead of the wall clock, e.g. warming up its scale after a reset):
        the stamps of one trial, reset included, never go back."""
        self.anchor(t_s, max(time.time_ns(), self.last_ns))

    def stamp_ns(self, t_s: float) -> int:
        stamp = self.origin_ns + round(t_s * 1e9)
        self.last_ns = max(self.last_ns, stamp)
        return stamp


class SimCell(Cell):
    """The simulated cell in this process (see the module doc).

    ``session``: if given, the scale's readings are also published on the link
    (``pour/<cell>/scale/weight``, and its tare queryable) through a
    :class:`~drivers.scale.node.ScaleNode`. ``stream_rate_hz`` (needs ``session``): keep
    the sim running in real time between trials and publish the arm's and the
    turntable's states at this rate (see the module doc). ``seed``: the sim's seed of the
    first trial; each later trial uses the next unless :meth:`run_trial` is given one.
    ``sim_config``: the sim's configuration (the cell's ``geometry`` replaces its own);
    None: the defaults with the calibrated cell noise :data:`~sim.config.CELL_NOISE` (a
    sim cell TOML, :func:`load_sim_config`, turns it off or changes it).
    """

    simulated = True

    def __init__(self, name: str = "sim", geometry: CellGeometry | None = None, *,
                 seed: int = 0, session: LinkSession | None = None,
                 executor_config: ExecutorConfig | None = None,
                 sim_config: SimConfig | None = None,
                 watchdog: WatchdogConfig = IN_PROCESS_WATCHDOG,
                 stream_rate_hz: float | None = None) -> None:
        self.name = keys.validate_name(name, "cell")
        if stream_rate_hz is not None:
            if not (math.isfinite(stream_rate_hz) and 0 < stream_rate_hz <= _STREAM_RATE_MAX_HZ):
                raise CellError(f"stream_rate_hz={stream_rate_hz!r} must be in "
                                f"(0, {_STREAM_RATE_MAX_HZ:g}] Hz")
            if session is None:
                raise CellError(f"stream_rate_hz={stream_rate_hz!r}: streams need a session")
        self.stream_rate_hz = stream_rate_hz
        self.watchdog = watchdog
        self.geometry = geometry or CellGeometry()
        self.seed = seed
        self.session = session
        self.executor_config = executor_config or ExecutorConfig()
        self._sim_config_base = sim_config
        self.trials_run = 0
        #: The seed of the last trial's draws (None before the first trial).
        self.last_seed: int | None = None
        #: The seed the trial being prepared asked for (its reset takes it).
        self._seed_wanted: int | None = None
        self._sim: PourSim | None = None
        self._arm: SimArm | None = None
        self._guarded: GuardedArm | None = None
        self._stack: contextlib.ExitStack | None = None
        self.reader = DriverScaleReader()
        self.can_channel = ""
        self._dirty = False
        self._frames_polled = -1
        self.on_step: Callable[[int, JointState], None] | None = None
        # The sim is the trial's or the idle streams': one at a time.
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._idle_thread: threading.Thread | None = None
        self._publishers: tuple[zenoh.Publisher, ...] = ()
        self.states_published = 0
        self._time = _TimeLine()
        #: The table as a turntable source (on sim time).
        self.table = _SimTable(self)
        #: Sim time of the next arm/turntable state, s (restarts with the sim's clock).
        self._next_state_s = 0.0
        #: The running trial's observers (None between trials) and the sim time of the
        #: next turntable state they are told, s.
        self._observer: Observers | None = None
        self._next_observed_s = 0.0
        self._observed_seq = 0

    @property
    def arm(self) -> SimArm:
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
    def sim(self) -> PourSim:
        if self._sim is None:
            raise CellError(f"sim cell {self.name!r} is not started")
        return self._sim

    def sim_config(self) -> SimConfig:
        from sim.config import CELL_NOISE, SimConfig
        from sim.config import ScaleConfig as SimScaleConfig

        base = self._sim_config_base
        cfg = SimConfig.for_cell(self.geometry, base if base is not None
                                 else SimConfig(noise=CELL_NOISE))
        return dataclasses.replace(cfg, scale=dataclasses.replace(
            cfg.scale if self._sim_config_base is not None else SimScaleConfig(),
            interface="virtual", can_channel=self.can_channel))

    @property
    def next_seed(self) -> int:
        """The seed of the next trial unless its request gives one: the first seed plus
        the trials run."""
        return self.seed + self.trials_run

    def describe(self) -> dict[str, Any]:
        """Besides the cell: ``sim_seed``, the seed the next trial uses unless its request
        gives one, and ``last_sim_seed``, the seed the last trial used (None before the
        first)."""
        d = super().describe()
        d["sim_seed"] = self.next_seed
        d["last_sim_seed"] = self.last_seed
        return d

    def config_record(self) -> dict[str, Any]:
        """Geometry, first seed, executor, sim and watchdog configurations (not the trial
        count: the digest stays the cell's while it pours)."""
        base = self._sim_config_base
        return {**super().describe(), "seed": self.seed,
                "executor": dataclasses.asdict(self.executor_config),
                "sim": dataclasses.asdict(base) if base is not None else None,
                "watchdog": dataclasses.asdict(self.watchdog)}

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
            self._sim = sim = stack.enter_context(PourSim(cfg, seed=self.seed))
            self._arm = arm = SimArm(sim, ClockMode.SIM_TIME)
            # The arm's states stamped on the cell's time line, as its other streams.
            arm.stamp_sim_ns = self._time.stamp_ns
            stack.enter_context(arm)
            arm.enable()
            self._guarded = GuardedArm(arm, baxter_left_arm_limits(), self.watchdog,
                                       clock=arm.sim_time_s)
            period = 1.0 / cfg.scale.rate_hz
            # No receive thread: the clock polls the driver after each step, and the
            # executor judges staleness on sim time.
            scfg = ScaleConfig(interface="virtual", channel=self.can_channel,
                               period_s=period)
            self._time.anchor(arm.sim_time_s())
            self._next_state_s = arm.sim_time_s()
            def serve() -> contextlib.AbstractContextManager[None]:
                # The driver configures the transmitter over SDO, blocking for each
                # answer, inside this: as it connects, and within the poll that sees a
                # boot-up (no sim time passes). The transmitter (ticked by this thread)
                # serves its frames from a thread for the while; ticks serve them after.
                return sim.scale.background_service()

            if self.session is not None:
                # Every reading stamped on the cell's time line (the wall clock, which a
                # trial outruns, would not place it in sim time).
                node = ScaleNode(scfg, self.session, self.name,
                                 on_reading=self.reader.on_reading, receive_thread=False,
                                 stamp_ns=self.stamp_ns, serve_device=serve)
                stack.enter_context(node)
                self.reader.driver, self.reader.node = node.driver, node
            else:
                driver = ScaleDriver(scfg, on_reading=self.reader.on_reading,
                                     receive_thread=False, stamp_ns=self.stamp_ns,
                                     serve_device=serve)
                stack.enter_context(driver)
                self.reader.driver = driver
            self._stack = stack
            resources.track(self, "sim-cell", self.name)
            self._clock = _SyncedSimClock(self)
            if self.stream_rate_hz is not None:
                self._start_streams(self.stream_rate_hz)
            self._warm_up_scale()
        except BaseException:
            self._stop_streams()
            stack.close()
            self._stack = None
            self._sim = self._arm = self._guarded = None
            raise
        log.info("sim cell %s started (seed %d, CAN channel %s)", self.name, self.seed,
                 self.can_channel)
        return self

    def close(self) -> None:
        self._stop_streams()
        stack, self._stack = self._stack, None
        try:
            if stack is not None:
                stack.close()
        finally:
            self._sim = self._arm = self._guarded = None
            self.reader.driver = self.reader.node = None
            resources.untrack(self)

    # -- the streams -------------------------------------------------------------------
    def stamp_ns(self) -> int:
        """Now, on the cell's time line (the stamp of anything the sim shows now)."""
        return self._time.stamp_ns(self.arm.sim_time_s())

    def _start_streams(self, rate_hz: float) -> None:
        session = self.session
        assert session is not None  # checked in __init__
        self._publishers = (session.publisher(keys.arm_state(self.name, "left"), STATE_QOS),
                            session.publisher(keys.turntable_state(self.name), STATE_QOS))
        self._stop.clear()
        self._idle_thread = threading.Thread(
            target=self._run_streams, name=f"sim-cell-{self.name}-streams", daemon=True)
        self._idle_thread.start()

    def _stop_streams(self) -> None:
        self._stop.set()
        thread, self._idle_thread = self._idle_thread, None
        if thread is not None:
            thread.join(timeout=10.0)
        publishers, self._publishers = self._publishers, ()
        if self.session is not None and self.session.is_open:
            for pub in publishers:
                self.session.undeclare(pub)

    def publish_due_states(self) -> None:
        """The arm's and turntable's states, if ``1 / stream_rate_hz`` of sim time passed
        since the last ones (called by the clock after every step: between trials and
        during them); during an observed trial, the turntable's state to its observer
        every ``1 / SIM_STREAM_RATE_HZ`` of sim time (with or without a session)."""
        obs = self._observer
        if obs is not None:
            t = self.arm.sim_time_s()
            if t >= self._next_observed_s:
                self._next_observed_s = max(self._next_observed_s + 1.0 / SIM_STREAM_RATE_HZ,
                                            t)
                self._observed_seq += 1
                obs.turntable(TurntableState(
                    seq=self._observed_seq, stamp_ns=self._time.stamp_ns(t),
                    angle_rad=wrap_rad(self.sim.turntable_angle_rad()),
                    speed_rad_s=self.geometry.turntable_speed_rad_s))
        if not self._publishers or self.stream_rate_hz is None:
            return
        t = self.arm.sim_time_s()
        if t < self._next_state_s:
            return
        period = 1.0 / self.stream_rate_hz
        self._next_state_s = max(self._next_state_s + period, t)
        arm_pub, turntable_pub = self._publishers
        stamp = self._time.stamp_ns(t)
        state = self.arm.read_state()
        table = self.table.latest()
        assert table is not None  # the cell is started
        self.states_published += 1
        arm_pub.put(encode(msgspec.structs.replace(state, stamp_ns=stamp)))
        turntable_pub.put(encode(TurntableState(
            seq=self.states_published, stamp_ns=stamp, angle_rad=table.angle_rad,
            speed_rad_s=table.speed_rad_s)))

    def _run_streams(self) -> None:
        """Between trials: the sim on in real time (publishing as it goes), its time line
        on the wall clock."""
        assert self.stream_rate_hz is not None
        period = 1.0 / self.stream_rate_hz
        next_t = last = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            with self._lock:  # waits while a trial runs
                if self._stop.is_set() or self._stack is None:
                    return
                now = time.monotonic()
                dt, last = min(now - last, _IDLE_MAX_STEP_S), now
                try:
                    target = self.arm.sim_time_s() + dt
                    self._time.anchor(target)  # real time: the time line is the wall clock
                    self._clock.sleep_until(target)
                    self._dirty = True  # the next trial starts from a reset sim
                except Exception as exc:  # the cell goes on serving trials; say why
                    log.error("sim cell %s: the streams between trials stopped: %s: %s",
                              self.name, type(exc).__name__, exc)
                    return
            next_t += period
            if next_t < now:
                next_t = now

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

    def reset(self, seed: int | None = None) -> None:
        """A fresh pour: bottle refilled, cup emptied and tared, arm at home (the sim is
        reset in place with ``seed``, default the seed of the trial being prepared, else
        :attr:`next_seed`: what a newly opened sim of that seed does, without rebuilding
        the model). The transmitter stays powered and configured, as a lab cell's between
        pours: only its weighing starts over (a reboot is a fault
        injected on purpose, :meth:`~drivers.scale.emulator.EmulatedTransmitter.reboot`,
        which the driver's next poll handles)."""
        sim = self.sim
        if seed is None:
            seed = self.next_seed if self._seed_wanted is None else self._seed_wanted
        with self._lock, self.arm.locked():
            sim.reset(seed=seed, reboot_scale=False)
            # A new sim restarts its clock: the watchdog's last command is from the old
            # time line. Hold (reference = the measured pose) until the next stream.
            self.guarded.hold()
            t = self.arm.sim_time_s()
            self._time.anchor(t)
            self._next_state_s = t
        log.debug("sim cell %s reset (seed %d); arm holding at home", self.name, seed)
        # The frames of the old pour are gone with the reset (the tare's clearing is
        # acknowledged on the bus); had the transmitter rebooted meanwhile, the poll that
        # sees its boot-up has the driver configure it again (SDO inside the
        # transmitter's background service, the driver's serve_device) and start it; no
        # sim time passes. Then as at open.
        self.sync_scale(force=True)
        self._warm_up_scale()
        self._dirty = False

    def prepare_next(self, reason: str) -> None:
        """The next pour of a simulated cell: :meth:`reset` (``reason`` is for the log;
        the sim needs no operator)."""
        self.reset()

    def home(self) -> str:
        """The arm home between trials: a sim reset in place (bottle refilled, cup emptied
        too), the next trial then starts from it."""
        with self._lock:
            self.prepare_next("home requested")
        return f"sim cell {self.name} reset: arm at home"

    def _warm_up_scale(self) -> None:
        """A newly opened or reset sim's first frames went out before the driver read them:
        run it a frame period at a time until the driver has a current, usable reading
        (the first frame after a reset may be a counter gap: the transmitter's counter
        restarted), at most ``_WARM_UP_MAX_FRAMES`` periods. Opening and resetting do the
        same here, so a reset cell pours as a fresh cell of that seed."""
        period = 1.0 / self.sim.config.scale.rate_hz
        with self._lock:
            before = self.reader.latest()
            seq = before.seq if before is not None else -1
            for _ in range(_WARM_UP_MAX_FRAMES):
                self._clock.sleep_until(self.arm.sim_time_s() + period)
                r = self.reader.latest()
                if r is not None and r.seq > seq and r.usable:
                    return
            log.warning("sim cell %s: no usable scale reading %d frame periods after a reset "
                        "(last: %s)", self.name, _WARM_UP_MAX_FRAMES,
                        r.state if r is not None else "none")

    def executor(self) -> TrialExecutor:
        return TrialExecutor(self.guarded, self.reader, self._clock, self.geometry,
                             config=self.executor_config, turntable_phase=self.table.phase_at,
                             simulated=True, on_step=self.on_step,
                             # The sim's gravity model knows only a nominal payload of
                             # liquid (sim.config.ArmConfig): the efforts carry the rest.
                             weigh_bottle=True)

    def run_trial(self, tilt: Tilt, *, seed: int | None = None,
                  observer: TrialObserver | None = None) -> TrialOutcome:
        """One pour; a cell that has poured before is reset first (as a technician
        refills the bottle and empties the cup before the next pour), so that between
        trials the sim shows how the last one ended. ``seed``: the seed of this trial's
        random draws (fill, grasp, cup, phase, discharge, jet, scale noise; a non-negative
        int), so that two pours of the same seed meet the same noise; None: the next seed
        (:attr:`next_seed`). While it runs, the link's tare requests are refused
        (:meth:`~drivers.scale.node.ScaleNode.trial_running`). ``observer``: told the
        trial (:meth:`Cell.run_trial`), from the trial's start (after the reset) to its
        outcome: the executor's calls, every scale reading, and the turntable's state every
        ``1 / SIM_STREAM_RATE_HZ`` of sim time."""
        if seed is not None:
            check_seed(seed)
        with self._lock, self.reader.trial_running(
                f"trial {self.trials_run + 1} of sim cell {self.name}"):
            used = self.next_seed if seed is None else seed
            self._seed_wanted = used
            try:
                if self._dirty:
                    self.prepare_next(f"before trial {self.trials_run + 1}")
                elif used != self.sim.seed:  # a fresh sim, of another seed
                    self.reset(used)
            finally:
                self._seed_wanted = None
            self._time.anchor_onward(self.arm.sim_time_s())  # the trial's stamps start now
            self.trials_run += 1
            self.last_seed = used
            self._dirty = True
            obs = None if observer is None else (
                observer if isinstance(observer, Observers) else Observers(observer))
            if obs is None:
                return log_outcome(self.name, self.executor().run(tilt))
            self._next_observed_s = self.arm.sim_time_s()
            self.reader.observer = self._observer = obs
            try:
                return log_outcome(self.name, self.executor().run(tilt, observer=obs))
            finally:
                self.reader.observer = self._observer = None
