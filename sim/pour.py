"""``PourSim``: the simulated pouring cell, step-wise or a whole plan at once.

    with PourSim(SimConfig(), seed=0) as sim:
        outcome = sim.run(plan)          # plan: PourPlan, or anything with t (N,), q (N, 7)
        outcome.cup_g, outcome.spilled_g

Step-wise, for an endpoint streaming commands in real time or faster::

    sim.command(q_rad, qd_rad_s)         # a joint command at the present sim time
    sim.advance_to(t_s) / sim.step(dt_s) # integrate physics
    sim.state()                          # joints, liquid bookkeeping, scale reading

``PourSim`` is the composition and the lifecycle (open, reset, close, the physics loop);
each part has its own module: the MuJoCo model (:mod:`sim.model`), the arm's servos
(:mod:`sim.servo`: Baxter's position mode, holding after ``command_timeout_s``), the
particle pool (:mod:`sim.particles`), the liquid bookkeeping (:mod:`sim.bookkeeping`:
``bottle_g + in_flight_g + cup_g + spilled_g == fill_g`` at every step), the recording
(:mod:`sim.recording`), the emulated scale (:mod:`sim.scale`) and the plan runner
(:mod:`sim.runner`, which streams a plan through the one streaming loop of
:mod:`drivers.arm.stream`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import mujoco
import numpy as np

from drivers.resources import track, untrack
from sim.bookkeeping import LiquidBook
from sim.config import SimConfig
from sim.errors import NotOpenError, PlanError, SimConfigError
from sim.model import CellModel, build_model
from sim.outcome import JointPlan, PourOutcome
from sim.particles import ParticlePool
from sim.recording import Recorder, TimeSeries
from sim.scale import EmulatedScale, ScaleReading
from sim.servo import ArmServos

__all__ = ["JointPlan", "PourOutcome", "PourSim", "SimState", "TimeSeries", "TrialDraws"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimState:
    """A snapshot. Joint arrays in :data:`LEFT_ARM_JOINTS` order (rad, rad/s, N·m)."""

    t_s: float
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    tau_nm: np.ndarray
    target_rad: np.ndarray
    holding: bool
    tilt_rad: float
    turntable_angle_rad: float
    bottle_g: float
    in_flight_g: float
    cup_g: float
    spilled_g: float
    flow_g_s: float
    scale: ScaleReading | None


#: MjModel fields the pour writes while it runs, and the per-trial draws of
#: :class:`~sim.config.NoiseConfig` (the grasp's and the cup's placement): restored by
#: :meth:`PourSim.reset` before the new draws are applied.
_MUTABLE_MODEL = ("body_mass", "body_gravcomp", "geom_pos", "body_pos", "body_quat")
#: Standard normal numbers drawn per trial from the trial stream, in this order (always
#: all of them, so turning one source on or off leaves the others' draws as they were):
#: discharge, phase, fill, grasp about the gripper's x/y/z, cup along the platform's x/y.
_TRIAL_DRAWS = 8


@dataclass(frozen=True)
class TrialDraws:
    """One trial's draws of the physical noise sources (:class:`~sim.config.NoiseConfig`):
    the discharge coefficient, the turntable's phase (rad), the fill (g), the bottle's
    rotation in the gripper about its three axes (rad, a rotation vector pivoting at the
    grasp point) and the cup's offset on the scale platform (m, its x and y)."""

    discharge_coefficient: float
    phase_rad: float
    fill_g: float
    grasp_rotvec_rad: tuple[float, float, float]
    cup_offset_m: tuple[float, float]


def _checked_seed(seed: object) -> int:
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SimConfigError(f"seed={seed!r} must be a non-negative integer")
    return seed


@dataclass
class _Parts:
    """The open sim's parts (one object, so "open" is one check)."""

    cm: CellModel
    data: mujoco.MjData
    scale: EmulatedScale
    servos: ArmServos
    pool: ParticlePool
    book: LiquidBook


class PourSim:
    """The simulated cell. Open with ``with`` (or :meth:`open`/:meth:`close`)."""

    def __init__(self, config: SimConfig | None = None, seed: int = 0) -> None:
        if config is None:
            config = SimConfig()
        if not isinstance(config, SimConfig):
            raise SimConfigError(f"config={config!r} is not a SimConfig")
        self.config = config
        self.seed = _checked_seed(seed)
        self._p: _Parts | None = None
        self._recorder = Recorder()
        self._t_origin = 0.0

    # -- lifecycle -----------------------------------------------------------------
    def __enter__(self) -> PourSim:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._p is not None

    def open(self) -> None:
        """Build the model, reset the cell, open the scale's bus and tare the empty cup."""
        if self.is_open:
            return
        cfg = self.config
        cm = build_model(cfg)
        data = mujoco.MjData(cm.model)
        # The model fields the pour changes as it goes (liquid masses, parked particles'
        # gravity compensation, the cup's liquid level): their values as compiled, for
        # :meth:`reset`.
        self._model0 = {name: getattr(cm.model, name).copy() for name in _MUTABLE_MODEL}
        self._seed_streams()
        scale = EmulatedScale(cfg.scale, self._rng_scale)
        self._p = _Parts(cm=cm, data=data, scale=scale, servos=ArmServos(cm, cfg.arm),
                         pool=ParticlePool(cm, cfg), book=LiquidBook(cm, cfg))
        try:
            scale.open()
            self._reset()
        except BaseException:
            self.close()
            raise
        track(self, "simulator", f"PourSim(seed={self.seed})")

    def reset(self, seed: int | None = None, *, reboot_scale: bool = True) -> None:
        """A fresh pour on the open sim, without rebuilding the model: the state a new
        ``PourSim(config, seed)`` has after :meth:`open` (bottle refilled, cup empty and
        tared, arm at its initial pose, sim time from 0). The scale's bus stays open;
        frames that reached it before the reset are dropped, as a newly opened bus never
        sees them. ``seed``: the new seed (default: keep :attr:`seed`).
        ``reboot_scale``: the transmitter is power-cycled as a newly opened sim's is
        (boot-up, pre-operational until started); False: it stays powered and configured
        and only its weighing starts over (a cell between pours, whose driver stays
        connected: :class:`~baxter_pour.cell.simulated.SimCell`)."""
        p = self._need()
        if seed is not None:
            self.seed = _checked_seed(seed)
        for name, values in self._model0.items():
            getattr(p.cm.model, name)[:] = values
        self._seed_streams()
        p.scale.restart(self._rng_scale, reboot=reboot_scale)
        self._reset()

    def _seed_streams(self) -> None:
        """The random streams of :attr:`seed` (scale noise, trial draws, jet, glug) and
        this trial's draws of the noise sources (:attr:`draws`, applied by :meth:`_reset`)."""
        cfg = self.config
        streams = np.random.SeedSequence(self.seed).spawn(4)
        self._rng_scale = np.random.default_rng(streams[0])
        rng_trial = np.random.default_rng(streams[1])
        self._rng_jet = np.random.default_rng(streams[2])
        # The glug pulses' phase (its own stream: the others' draws stay as they were).
        self._glug_phase = 2.0 * math.pi * float(np.random.default_rng(streams[3]).random())
        noise = cfg.noise
        z = rng_trial.standard_normal(_TRIAL_DRAWS)
        cd = cfg.liquid.discharge_coefficient * math.exp(noise.discharge_rel_std * z[0])
        capacity_g = cfg.bottle.volume_m3 * cfg.liquid.density_kg_m3 * 1000.0
        fill = cfg.fill_g + noise.fill_std_g * z[2] if cfg.fill_g > 0 else 0.0
        a, c = noise.grasp_angle_std_rad, noise.cup_position_std_m
        self.draws = TrialDraws(
            discharge_coefficient=min(cd, 1.0),
            phase_rad=cfg.cell.phase_rad + noise.phase_std_rad * z[1],
            fill_g=min(max(fill, 0.0), capacity_g),
            grasp_rotvec_rad=(a * z[3], a * z[4], a * z[5]),
            cup_offset_m=(c * z[6], c * z[7]),
        )

    def _apply_draws(self, p: _Parts) -> None:
        """The trial's grasp and cup placement into the model (whose fields
        :meth:`reset` restored to their compiled values first)."""
        m, cm, draws = p.cm.model, p.cm, self.draws
        rotvec = np.asarray(draws.grasp_rotvec_rad)
        angle = float(np.linalg.norm(rotvec))
        if angle > 0.0:
            turn = np.zeros(4)
            mujoco.mju_axisAngle2Quat(turn, rotvec / angle, angle)
            # A rotation in the gripper's frame about the grasp point (the fingers).
            pivot = np.asarray(self.config.geometry.bottle.grasp_offset_in_gripper_m)
            quat = np.zeros(4)
            mujoco.mju_mulQuat(quat, turn, m.body_quat[cm.bottle_body].copy())
            arm = np.zeros(3)
            mujoco.mju_rotVecQuat(arm, m.body_pos[cm.bottle_body] - pivot, turn)
            m.body_quat[cm.bottle_body] = quat
            m.body_pos[cm.bottle_body] = pivot + arm
        dx, dy = draws.cup_offset_m
        m.body_pos[cm.cup_body][0] += dx
        m.body_pos[cm.cup_body][1] += dy

    def close(self) -> None:
        p, self._p = self._p, None
        try:
            if p is not None:
                p.scale.close()
        finally:
            untrack(self)

    def _need(self) -> _Parts:
        if self._p is None:
            raise NotOpenError("PourSim is not open: use `with PourSim(config) as sim:`")
        return self._p

    def _reset(self) -> None:
        p = self._need()
        m, d = p.cm.model, p.data
        cfg = self.config
        mujoco.mj_resetData(m, d)
        self._apply_draws(p)
        p.servos.place(d, cfg.initial_q_rad)
        self._t_origin = 0.0
        p.book.reset(self.draws.discharge_coefficient, 0.0, self._glug_phase,
                     fill_g=self.draws.fill_g)
        p.pool.reset(d)
        self._turntable(d)
        mujoco.mj_forward(m, d)
        p.book.settle_surface(self._tilt(d))
        self._next_tick = p.scale.period_s
        self._next_record = 0.0
        self._recorder = Recorder()
        # Let the servos and the scale settle, then tare the empty cup.
        if cfg.scale.tare_on_open:
            self.advance_to(cfg.scale.stable_window_s + 3 * p.scale.period_s)
            p.scale.set_tare()

    # -- helpers -------------------------------------------------------------------
    def _turntable(self, d: mujoco.MjData) -> None:
        p = self._need()
        speed = self.config.cell.angular_speed_rad_s
        d.qpos[p.cm.turntable_qpos] = self.draws.phase_rad + speed * (d.time - self._t_origin)
        d.qvel[p.cm.turntable_dof] = speed

    def _tilt(self, d: mujoco.MjData) -> float:
        axis_z = float(d.xmat[self._need().cm.bottle_body][8])
        return math.acos(max(-1.0, min(1.0, axis_z)))

    def start_trial(self, plan_time_s: float = 0.0) -> None:
        """The trial starts: now is the plan's time ``plan_time_s`` (s), so the turntable
        is at its phase at the plan's t = 0 (as the planner assumed), turned there if it
        ran before."""
        p = self._need()
        self._t_origin = float(p.data.time) - plan_time_s
        self._turntable(p.data)
        mujoco.mj_forward(p.cm.model, p.data)

    # -- commands ------------------------------------------------------------------
    def command(self, q_rad: Any, qd_rad_s: Any = None) -> None:
        """A joint position command (7 values, rad; optional velocities, rad/s) at the
        present sim time. Positions outside the URDF limits are rejected, not clipped."""
        p = self._need()
        p.servos.command(q_rad, qd_rad_s, float(p.data.time))

    def hold(self) -> None:
        """Stop tracking now and hold the present position (as after the command timeout)
        until the next :meth:`command`; an arm already holding keeps its reference."""
        p = self._need()
        p.servos.hold(p.data.qpos[p.cm.arm_qpos])

    def set_joint_positions(self, q_rad: Any) -> None:
        """Place the left arm at ``q_rad`` at rest (a reset, not a motion) and hold it."""
        p = self._need()
        p.servos.set_positions(p.data, q_rad)
        mujoco.mj_forward(p.cm.model, p.data)
        p.book.settle_surface(self._tilt(p.data))

    def tare(self) -> bool:
        """Tare the scale now (as a tare command frame would); False if unstable."""
        return self._need().scale.set_tare()

    # -- stepping ------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance the sim by ``dt_s`` seconds (rounded to whole physics steps)."""
        p = self._need()
        if not math.isfinite(dt_s) or dt_s < 0:
            raise PlanError(f"dt_s={dt_s!r} must be finite and >= 0")
        self.advance_to(p.data.time + dt_s)

    def advance_to(self, t_s: float) -> None:
        """Integrate until sim time reaches ``t_s`` (no-op if it already has)."""
        p = self._need()
        if not math.isfinite(t_s):
            raise PlanError(f"t_s={t_s!r} must be finite")
        m, d, scale, servos, pool = p.cm.model, p.data, p.scale, p.servos, p.pool
        dt = m.opt.timestep
        rec_period = 1.0 / self.config.record_rate_hz
        liquid_on = self.config.liquid.enabled and p.book.fill_g > 0
        sensor = p.cm.scale_sensor_adr + 2
        active = pool.active
        while d.time < t_s - 0.5 * dt:
            servos.control(d, d.time)
            self._turntable(d)
            if liquid_on:
                self._outflow_step(p, dt)
            mujoco.mj_step(m, d)
            if active.any():
                merged, spilled = pool.step(d, dt)
                p.book.merge(merged)
                p.book.spill(spilled)
            scale.add_force(float(d.sensordata[sensor]))
            if d.time >= self._next_tick - 1e-9:
                scale.tick(d.time)
                self._next_tick += scale.period_s
            if d.time >= self._next_record - 1e-9:
                self._record(p)
                self._next_record += rec_period

    def _outflow_step(self, p: _Parts, dt: float) -> None:
        """Outflow for one step, released as particles of ``particle_mass_g`` (the last
        one takes whatever is left once the bottle is, numerically, empty)."""
        book, d = p.book, p.data
        out = book.outflow_step(self._tilt(d), dt)
        if out is None:
            return
        mp = self.config.liquid.particle_mass_g
        last = book.drained and book.released_g > 1e-9
        while book.released_g >= mp - 1e-9 or last:
            k = p.pool.free_slot()
            if k is None:
                break  # pool exhausted: the mass waits in the bottle's account
            mass = min(mp, book.released_g)
            p.pool.spawn(d, k, mass, out.jet_speed_m_s, out.x_offset_m, self._rng_jet)
            book.released_g -= mass
            if book.released_g <= 1e-9:
                book.released_g = 0.0
                break
        book.set_bottle_mass()

    # -- bookkeeping views -------------------------------------------------------------
    def _accounts(self, p: _Parts) -> tuple[float, float, float, float]:
        """(bottle_g, in_flight_g, cup_g, spilled_g)."""
        return p.book.accounts(*p.pool.in_cup_and_flight_g(p.data))

    def _record(self, p: _Parts) -> None:
        d = p.data
        bottle, flight, cup, spilled = self._accounts(p)
        reading = p.scale.reading
        self._recorder.add(
            t_s=d.time, q_rad=d.qpos[p.cm.arm_qpos].copy(), target_rad=p.servos.target.copy(),
            tilt_rad=self._tilt(d), flow_g_s=p.book.flow_g_s, bottle_g=bottle,
            in_flight_g=flight, cup_g=cup, spilled_g=spilled,
            scale_g=reading.net_g if reading is not None else math.nan,
        )

    def state(self) -> SimState:
        """A snapshot of the cell at the present sim time."""
        p = self._need()
        cm, d = p.cm, p.data
        bottle, flight, cup, spilled = self._accounts(p)
        return SimState(
            t_s=float(d.time),
            q_rad=d.qpos[cm.arm_qpos].copy(),
            qd_rad_s=d.qvel[cm.arm_dof].copy(),
            tau_nm=d.actuator_force[cm.arm_act].copy(),
            target_rad=np.asarray(p.servos.target).copy(),
            holding=p.servos.holding,
            tilt_rad=self._tilt(d),
            turntable_angle_rad=float(d.qpos[cm.turntable_qpos]),
            bottle_g=bottle, in_flight_g=flight, cup_g=cup, spilled_g=spilled,
            flow_g_s=p.book.flow_g_s,
            scale=p.scale.reading,
        )

    def turntable_angle_rad(self) -> float:
        """The turntable's angle now (rad, unwrapped), cheaply (no snapshot of the cell)."""
        p = self._need()
        return float(p.data.qpos[p.cm.turntable_qpos])

    def arm_state(self) -> tuple[float, list[float], list[float], list[float], bool]:
        """The arm's part of :meth:`state` only, cheaply (no liquid bookkeeping): sim time
        (s), joint positions (rad), velocities (rad/s), actuator efforts (N·m), holding."""
        p = self._need()
        cm, d = p.cm, p.data
        return (float(d.time), d.qpos[cm.arm_qpos].tolist(), d.qvel[cm.arm_dof].tolist(),
                d.actuator_force[cm.arm_act].tolist(), p.servos.holding)

    def quiet(self) -> bool:
        """Nothing flows or flies and the scale reads stable (the pour has settled)."""
        p = self._need()
        reading = p.scale.reading
        return (not p.pool.active.any() and p.book.flow_g_s == 0.0
                and reading is not None and reading.stable)

    def series(self) -> TimeSeries:
        """Everything recorded since the simulator opened."""
        return self._recorder.series()

    @property
    def model(self) -> mujoco.MjModel:
        return self._need().cm.model

    @property
    def data(self) -> mujoco.MjData:
        return self._need().data

    @property
    def cell_model(self) -> CellModel:
        return self._need().cm

    @property
    def scale(self) -> EmulatedScale:
        """The emulated scale under the cup."""
        return self._need().scale

    @property
    def fill_g(self) -> float:
        """Grams in the bottle when the pour started."""
        return self._need().book.fill_g

    @property
    def film_g(self) -> float:
        """Grams of the film on the bottle's inner wall now (part of the bottle's grams)."""
        return self._need().book.film_g

    @property
    def scale_frames_sent(self) -> int:
        """Weight frames the emulated scale has sent on its bus since the sim opened."""
        return self._need().scale.frames_sent

    def accounts(self) -> tuple[float, float, float, float]:
        """(bottle_g, in_flight_g, cup_g, spilled_g) now."""
        return self._accounts(self._need())

    # -- a whole plan ----------------------------------------------------------------
    def run(
        self,
        plan: JointPlan | tuple[Any, Any],
        *,
        start_at_plan: bool = True,
        callback: Callable[[PourSim], None] | None = None,
        callback_period_s: float = 0.04,
    ) -> PourOutcome:
        """Stream ``plan`` and let the pour settle: :func:`sim.runner.run_plan` (which
        refuses a plan made for another cell with :class:`~sim.errors.GeometryMismatch`)."""
        from sim.runner import run_plan  # sim.runner streams through sim.arm, on PourSim

        return run_plan(self, plan, start_at_plan=start_at_plan, callback=callback,
                        callback_period_s=callback_period_s)

