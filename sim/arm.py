"""The simulated arm: :class:`~drivers.arm.interface.ArmInterface` backed by a :class:`PourSim`.

The MuJoCo cell serves the same link contract as the real Baxter: wrap a
:class:`SimArm` in :class:`~drivers.arm.endpoint.ArmEndpoint` and it takes commands in,
publishes states out and runs the same :class:`~drivers.arm.watchdog.Watchdog` (0.2 s
silence, vanished controller token, limit and jump rejection). The sim itself also holds
after Baxter's 0.2 s ``command_timeout_s``, as the robot does.

Two clock modes (:class:`ClockMode`):

``REAL_TIME``
    :meth:`SimArm.connect` starts a background thread that steps the sim so that sim time
    follows the wall clock (``sim_t - sim_t0 == monotonic() - wall_t0``, in chunks of
    ``step_period_s``). Use it to serve the sim over Zenoh to a controller in another
    process (behind an :class:`~drivers.arm.endpoint.ArmEndpoint`). :attr:`SimArm.lag_s`
    reports how far the sim has fallen behind the wall clock (0 when it keeps up; it runs
    ~20x faster than real time: `bench sim`).

``SIM_TIME``
    No thread: the sim only moves when the caller advances it (:meth:`SimArm.advance`,
    :meth:`SimArm.advance_to`). An in-process trial executor streams commands and steps
    the sim as fast as it can.

The pacing seam is :class:`Clock` (``now_s()``, ``sleep_until(t_s)``); :meth:`SimArm.clock`
returns the right one for the mode, so the executor is written once::

    clock = arm.clock()                     # SimClock (SIM_TIME) or WallClock (REAL_TIME)
    t0 = clock.now_s()
    for t_s, q, qd in samples:              # plan samples, t_s from 0
        clock.sleep_until(t0 + t_s)         # steps the sim, or waits on the wall clock
        arm.send(q, qd)

:class:`SimClock` stepping *is* the simulation; :class:`WallClock` waits while the stepping
thread moves the sim. Every access to the sim goes through the arm's lock; use
:meth:`SimArm.sim_state` (or :meth:`SimArm.locked`) to read the rest of the cell (liquid,
scale, turntable) consistently with the arm while the thread runs.

In process there is no link and no :class:`ArmEndpoint`; wrap the arm in
:class:`drivers.arm.guarded.GuardedArm` (``clock=arm.sim_time_s``) for the same watchdog
rules on sim time: limit and jump rejection, hold on 0.2 s of silence.

The arm borrows the sim: the caller opens and closes the :class:`PourSim`; the arm's
:meth:`close` stops its thread and holds, it does not close the sim.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from drivers import resources
from drivers.arm.interface import ArmInterface
from drivers.clock import Clock, WallClock
from drivers.errors import ArmError, NotConnected
from drivers.link.messages import ArmStatus, JointState
from sim.config import LEFT_ARM_JOINTS
from sim.errors import PlanError, SimError
from sim.pour import PourSim, SimState

__all__ = ["Clock", "ClockMode", "ClockModeError", "SimArm", "SimClock", "WallClock"]

logger = logging.getLogger(__name__)


class ClockMode(enum.Enum):
    """Who moves the sim's clock: a background thread following the wall clock, or the
    caller."""

    REAL_TIME = "real_time"
    SIM_TIME = "sim_time"


class ClockModeError(SimError):
    """An operation that the arm's clock mode does not allow (e.g. advancing a real-time
    arm by hand)."""


class SimClock:
    """The sim's own time; :meth:`sleep_until` steps the sim to ``t_s`` (as fast as it can)."""

    def __init__(self, arm: SimArm) -> None:
        self._arm = arm

    def now_s(self) -> float:
        return self._arm.sim_time_s()

    def sleep_until(self, t_s: float) -> None:
        self._arm.advance_to(t_s)

    def stamp_ns(self, t_s: float) -> int:
        """Sim time as ns (the arm's own ``stamp_ns`` in SIM_TIME: ns of sim time)."""
        return round(t_s * 1e9)


class SimArm(ArmInterface):
    """Baxter's left arm in the MuJoCo cell. Positions in rad, velocities in rad/s.

    ``sim``: an open (by :meth:`connect` time) :class:`PourSim`, borrowed, not closed here.
    ``step_period_s``: in REAL_TIME, the wall-clock period at which the thread steps.
    ``stamp_sim_ns``: in SIM_TIME, what turns sim time (s) into a state's ``stamp_ns``
    (None: ns of sim time; the simulated cell gives its time line, sim time placed on the
    wall clock).
    """

    joint_names = LEFT_ARM_JOINTS
    stamp_sim_ns: Callable[[float], int] | None = None

    def __init__(self, sim: PourSim, mode: ClockMode = ClockMode.SIM_TIME, *,
                 step_period_s: float = 0.002) -> None:
        if not isinstance(mode, ClockMode):
            raise ClockModeError(f"mode={mode!r} is not a ClockMode")
        if not (math.isfinite(step_period_s) and 0 < step_period_s <= 0.05):
            raise ClockModeError(f"step_period_s={step_period_s!r} must be in (0, 0.05] s")
        self.sim = sim
        self.mode = mode
        self.step_period_s = step_period_s
        self._lock = threading.RLock()
        self._connected = False
        self.enabled = False
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._failure: BaseException | None = None
        self.lag_s = 0.0
        """REAL_TIME: how far sim time trails the wall clock, s (latest)."""
        self.max_lag_s = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        with self._lock:
            if self._connected:
                return
            if not self.sim.is_open:
                raise NotConnected("SimArm: open the PourSim first (with PourSim(...) as sim)")
            self._connected = True
            self._failure = None
        if self.mode is ClockMode.REAL_TIME:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-arm-realtime",
                                            daemon=True)
            resources.track(self, "sim-arm", "real-time stepping thread")
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        with self._lock:
            if self._connected and self.sim.is_open:
                self.sim.hold()
            self._connected = False
            self.enabled = False
        resources.untrack(self)

    def _need(self) -> None:
        if not self._connected:
            raise NotConnected("SimArm: call connect() first")
        if self._failure is not None:
            raise ArmError(f"the simulated arm's stepping thread failed: {self._failure!r}") \
                from self._failure

    # -- ArmInterface ------------------------------------------------------------------------
    def enable(self, timeout_s: float = 2.0) -> None:
        self._need()
        self.enabled = True

    def disable(self) -> None:
        with self._lock:
            self.enabled = False
            if self._connected and self.sim.is_open:
                self.sim.hold()

    def send(self, positions_rad: Sequence[float],
             velocities_rad_s: Sequence[float] | None = None) -> None:
        self._need()
        if not self.enabled:
            raise ArmError("SimArm: send() while disabled; call enable() first")
        with self._lock:
            try:
                self.sim.command(positions_rad, velocities_rad_s)
            except PlanError as exc:
                raise ArmError(f"the simulated arm refused the set point: {exc}") from exc

    def hold(self) -> None:
        with self._lock:
            if self._connected and self.sim.is_open:
                self.sim.hold()

    def read_state(self, timeout_s: float = 1.0) -> JointState:
        """The present state; ``stamp_ns`` is the wall clock in REAL_TIME and the sim clock
        (ns since the sim opened) in SIM_TIME."""
        self._need()
        with self._lock:
            # Only the arm's part of the sim's state (sim.state() also does the liquid's
            # bookkeeping, which a joint state does not carry).
            t_s, q, qd, tau, holding = self.sim.arm_state()
            self._seq += 1
            seq = self._seq
        if not self.enabled:
            status = ArmStatus.DISABLED
        elif holding:
            status = ArmStatus.HOLDING
        else:
            status = ArmStatus.TRACKING
        if self.mode is ClockMode.REAL_TIME:
            stamp = time.time_ns()
        else:
            to_ns = self.stamp_sim_ns
            stamp = round(t_s * 1e9) if to_ns is None else to_ns(t_s)
        return JointState(
            seq=seq, stamp_ns=stamp, names=list(self.joint_names),
            positions_rad=q, velocities_rad_s=qd, efforts_nm=tau, status=status.value,
            reason="sim command timeout" if holding and self.enabled else "",
        )

    # -- clock -------------------------------------------------------------------------------
    def clock(self) -> Clock:
        """The pacing clock of this arm's mode: :class:`SimClock` or :class:`WallClock`."""
        return SimClock(self) if self.mode is ClockMode.SIM_TIME else WallClock()

    def sim_time_s(self) -> float:
        """The sim's present time, s."""
        with self._lock:
            return float(self.sim.data.time)

    def advance(self, dt_s: float) -> None:
        """SIM_TIME: step the sim by ``dt_s`` seconds."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ClockModeError(f"dt_s={dt_s!r} must be finite and >= 0")
        self.advance_to(self.sim_time_s() + dt_s)

    def advance_to(self, t_s: float) -> None:
        """SIM_TIME: step the sim until its time reaches ``t_s`` (no-op if it has)."""
        if self.mode is not ClockMode.SIM_TIME:
            raise ClockModeError(
                f"advance_to({t_s!r}) on a {self.mode.value} arm: its thread follows the wall "
                "clock; use ClockMode.SIM_TIME to step by hand"
            )
        self._need()
        with self._lock:
            self.sim.advance_to(t_s)

    def sim_state(self) -> SimState:
        """A consistent snapshot of the whole cell (liquid, scale, turntable, arm)."""
        with self._lock:
            return self.sim.state()

    @contextlib.contextmanager
    def locked(self) -> Iterator[PourSim]:
        """``with arm.locked() as sim:`` exclusive access to the sim (the thread waits)."""
        with self._lock:
            yield self.sim

    # -- real-time stepping ----------------------------------------------------------------
    def _run(self) -> None:
        with self._lock:
            sim_t0 = float(self.sim.data.time)
        wall_t0 = time.monotonic()
        next_wake = wall_t0
        while not self._stop.is_set():
            elapsed = time.monotonic() - wall_t0
            try:
                with self._lock:
                    self.sim.advance_to(sim_t0 + elapsed)
                    behind = elapsed - (float(self.sim.data.time) - sim_t0)
            except Exception as exc:  # reported through _need() on the next call
                logger.error("simulated arm: the stepping thread failed: %r", exc)
                self._failure = exc
                return
            self.lag_s = max(0.0, behind - self.sim.model.opt.timestep)
            self.max_lag_s = max(self.max_lag_s, self.lag_s)
            next_wake += self.step_period_s
            now = time.monotonic()
            if next_wake < now:  # fell behind: do not try to catch up in a burst of wakes
                next_wake = now
            self._stop.wait(next_wake - now)
