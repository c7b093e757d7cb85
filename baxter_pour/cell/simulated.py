"""The simulated cell in this process.

The arm is a :class:`~sim.arm.SimArm` in ``SIM_TIME`` mode behind the endpoints' watchdog
on sim time (:class:`~drivers.arm.guarded.GuardedArm`), and the executor's clock steps the
physics, so a simulated trial runs as fast as the simulation; the emulated scale sends its
CAN frames on a python-can ``virtual`` bus that the real
:class:`~drivers.scale.driver.ScaleDriver` reads (the CAN path is exercised), and after
each step the clock waits until the driver has seen the sim's latest frame, so readings
are in step with sim time. Each trial after the first starts by resetting the sim in place
(bottle refilled, cup emptied, arm at home).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import uuid
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self

from baxter_pour.cell.interface import Cell, Tilt, log_outcome
from baxter_pour.cell.scale_reader import DriverScaleReader
from baxter_pour.errors import CellError
from baxter_pour.trial import ExecutorConfig, TrialExecutor, TrialOutcome
from drivers import resources
from drivers.arm.guarded import IN_PROCESS_WATCHDOG, GuardedArm
from drivers.arm.watchdog import WatchdogConfig
from drivers.limits import baxter_left_arm_limits
from drivers.link import keys
from drivers.link.messages import JointState
from drivers.link.session import LinkSession
from drivers.scale.driver import ScaleConfig, ScaleDriver
from drivers.scale.node import ScaleNode
from trajectories.cell import CellGeometry

if TYPE_CHECKING:  # sim (MuJoCo) is imported when the cell starts
    from sim.arm import SimArm
    from sim.config import SimConfig
    from sim.pour import PourSim

log = logging.getLogger(__name__)

__all__ = ["SimCell"]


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
                 sim_config: SimConfig | None = None,
                 watchdog: WatchdogConfig = IN_PROCESS_WATCHDOG) -> None:
        self.name = keys.validate_name(name, "cell")
        self.watchdog = watchdog
        self.geometry = geometry or CellGeometry()
        self.seed = seed
        self.session = session
        self.executor_config = executor_config or ExecutorConfig()
        self._sim_config_base = sim_config
        self.trials_run = 0
        self._sim: PourSim | None = None
        self._arm: SimArm | None = None
        self._guarded: GuardedArm | None = None
        self._stack: contextlib.ExitStack | None = None
        self.reader = DriverScaleReader()
        self.can_channel = ""
        self._dirty = False
        self._frames_polled = -1
        self.on_step: Callable[[int, JointState], None] | None = None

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
        from sim.config import ScaleConfig as SimScaleConfig
        from sim.config import config_from_cell

        cfg = config_from_cell(self.geometry, self._sim_config_base)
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
            self._sim = sim = stack.enter_context(PourSim(cfg, seed=self.seed))
            self._arm = arm = SimArm(sim, ClockMode.SIM_TIME)
            stack.enter_context(arm)
            arm.enable()
            self._guarded = GuardedArm(arm, baxter_left_arm_limits(), self.watchdog,
                                       clock=arm.sim_time_s)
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
            self._clock.sleep_until(arm.sim_time_s() + 3 * period)
        except BaseException:
            stack.close()
            self._stack = None
            self._sim = self._arm = self._guarded = None
            raise
        log.info("sim cell %s started (seed %d, CAN channel %s)", self.name, self.seed,
                 self.can_channel)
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
        log.debug("sim cell %s reset (seed %d); arm holding at home", self.name,
                  self.seed + self.trials_run)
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

    def run_trial(self, tilt: Tilt) -> TrialOutcome:
        """One pour; a cell that has poured before is reset first (as a technician
        refills the bottle and empties the cup before the next pour), so that between
        trials the sim shows how the last one ended."""
        if self._dirty:
            self.reset()
        self.trials_run += 1
        self._dirty = True
        return log_outcome(self.name, self.executor().run(tilt))
