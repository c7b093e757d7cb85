"""``PourSim``: the simulated pouring cell, step-wise or a whole plan at once.

    with PourSim(SimConfig(), seed=0) as sim:
        outcome = sim.run(plan)          # plan: PourPlan, or anything with t (N,), q (N, 7)
        outcome.cup_g, outcome.spilled_g

Step-wise, for an endpoint streaming commands in real time or faster::

    sim.command(q_rad, qd_rad_s)         # a joint command at the present sim time
    sim.advance_to(t_s) / sim.step(dt_s) # integrate physics
    sim.state()                          # joints, liquid bookkeeping, scale reading

The arm behaves like Baxter in position mode: servos track the last command (moving on
with its velocity for at most ``extrapolate_max_s``); when no command has arrived for
``command_timeout_s`` (0.2 s) the arm holds the position it has at that moment until the
next command. Before the first command it holds its initial pose.

Liquid bookkeeping (grams): ``bottle_g + in_flight_g + cup_g + spilled_g == fill_g`` at
every step. ``bottle_g`` includes the outflow not yet released as a particle (< one
particle). ``cup_g`` counts particles merged into the cup's liquid body plus those
inside the cup not yet merged; the scale weighs all of it through the force sensor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol

import mujoco
import numpy as np

from drivers.resources import track, untrack
from sim.config import LEFT_ARM_JOINTS, SimConfig
from sim.errors import NotOpenError, PlanError, SimConfigError
from sim.liquid import OutflowModel
from sim.model import PARK_Z_M, CellModel, build_model
from sim.scale import EmulatedScale, ScaleReading

__all__ = ["JointPlan", "PourOutcome", "PourSim", "SimState", "TimeSeries"]

_MAX_FLIGHT_S = 3.0
_SETTLE_CHUNK_S = 0.1


class JointPlan(Protocol):
    """What :meth:`PourSim.run` needs of a plan (``trajectories.plan.PourPlan`` fits)."""

    t: np.ndarray
    q: np.ndarray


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


@dataclass(frozen=True)
class TimeSeries:
    """Recorded at ``record_rate_hz``; each array has one row per sample."""

    t_s: np.ndarray
    q_rad: np.ndarray
    target_rad: np.ndarray
    tilt_rad: np.ndarray
    flow_g_s: np.ndarray
    bottle_g: np.ndarray
    in_flight_g: np.ndarray
    cup_g: np.ndarray
    spilled_g: np.ndarray
    scale_g: np.ndarray


@dataclass(frozen=True)
class PourOutcome:
    """The result of :meth:`PourSim.run`.

    ``cup_g``: the scale's net reading after settling (what the real cell measures);
    ``cup_true_g``: the simulator's own count; ``spilled_g``: liquid that missed the cup.
    ``tracking_error_rad``: max |commanded − achieved| per joint while streaming (the
    commanded position is the plan's, compared at the same instant).
    """

    cup_g: float
    cup_true_g: float
    spilled_g: float
    bottle_g: float
    in_flight_g: float
    fill_g: float
    scale_stable: bool
    duration_s: float
    tracking_error_rad: np.ndarray
    series: TimeSeries


@dataclass
class _Recorder:
    rows: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, **values: Any) -> None:
        for k, v in values.items():
            self.rows.setdefault(k, []).append(v)

    def series(self) -> TimeSeries:
        names = TimeSeries.__dataclass_fields__.keys()
        return TimeSeries(**{k: np.asarray(self.rows.get(k, [])) for k in names})


#: MjModel fields the pour writes while it runs (restored by :meth:`PourSim.reset`).
_MUTABLE_MODEL = ("body_mass", "body_gravcomp", "geom_pos")


def _checked_seed(seed: object) -> int:
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SimConfigError(f"seed={seed!r} must be a non-negative integer")
    return seed


class PourSim:
    """The simulated cell. Open with ``with`` (or :meth:`open`/:meth:`close`)."""

    def __init__(self, config: SimConfig | None = None, seed: int = 0) -> None:
        if config is None:
            config = SimConfig()
        if not isinstance(config, SimConfig):
            raise SimConfigError(f"config={config!r} is not a SimConfig")
        self.config = config
        self.seed = _checked_seed(seed)
        self._cm: CellModel | None = None
        self._data: mujoco.MjData | None = None
        self._scale: EmulatedScale | None = None

    # -- lifecycle -----------------------------------------------------------------
    def __enter__(self) -> PourSim:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._data is not None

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
        self._outflow = OutflowModel(cfg.bottle)
        self._seed_streams()
        scale = EmulatedScale(cfg.scale, self._rng_scale)
        self._cm, self._data, self._scale = cm, data, scale
        try:
            scale.open()
            self._reset()
        except BaseException:
            self.close()
            raise
        track(self, "simulator", f"PourSim(seed={self.seed})")

    def reset(self, seed: int | None = None) -> None:
        """A fresh pour on the open sim, without rebuilding the model: the state a new
        ``PourSim(config, seed)`` has after :meth:`open` (bottle refilled, cup empty and
        tared, arm at its initial pose, sim time from 0). The scale's bus stays open;
        frames that reached it before the reset are dropped, as a newly opened bus never
        sees them. ``seed``: the new seed (default: keep :attr:`seed`)."""
        cm, _, scale = self._need()
        if seed is not None:
            self.seed = _checked_seed(seed)
        for name, values in self._model0.items():
            getattr(cm.model, name)[:] = values
        self._seed_streams()
        scale.restart(self._rng_scale)
        self._reset()

    def _seed_streams(self) -> None:
        """The random streams of :attr:`seed` (scale noise, trial draws, jet)."""
        cfg = self.config
        streams = np.random.SeedSequence(self.seed).spawn(3)
        self._rng_scale = np.random.default_rng(streams[0])
        rng_trial = np.random.default_rng(streams[1])
        self._rng_jet = np.random.default_rng(streams[2])
        noise = cfg.noise
        self._cd = cfg.liquid.discharge_coefficient * math.exp(
            noise.discharge_rel_std * rng_trial.standard_normal() if noise.discharge_rel_std
            else 0.0)
        self._cd = min(self._cd, 1.0)
        self._phase = cfg.cell.phase_rad + (
            noise.phase_std_rad * rng_trial.standard_normal() if noise.phase_std_rad else 0.0)

    def close(self) -> None:
        scale, self._scale = self._scale, None
        self._data = None
        self._cm = None
        try:
            if scale is not None:
                scale.close()
        finally:
            untrack(self)

    def _need(self) -> tuple[CellModel, mujoco.MjData, EmulatedScale]:
        if self._cm is None or self._data is None or self._scale is None:
            raise NotOpenError("PourSim is not open: use `with PourSim(config) as sim:`")
        return self._cm, self._data, self._scale

    # -- reset ---------------------------------------------------------------------
    def _reset(self) -> None:
        cm, d, scale = self._need()
        m = cm.model
        cfg = self.config
        mujoco.mj_resetData(m, d)
        d.qpos[cm.arm_qpos] = cfg.initial_q_rad
        right = [m.joint(n.replace("left_", "right_")).qposadr[0] for n in LEFT_ARM_JOINTS]
        d.qpos[right] = cfg.arm.right_arm_q_rad
        self._hold_ctrl = d.qpos[cm.hold_qpos].copy()
        d.ctrl[cm.hold_act] = self._hold_ctrl
        self._kv_over_kp = np.asarray(cfg.arm.kd_nms_per_rad) / np.asarray(cfg.arm.kp_nm_per_rad)
        self._lo = m.jnt_range[[m.joint(n).id for n in LEFT_ARM_JOINTS], 0].copy()
        self._hi = m.jnt_range[[m.joint(n).id for n in LEFT_ARM_JOINTS], 1].copy()
        # Liquid bookkeeping.
        liq = cfg.liquid
        self._rho_g_m3 = liq.density_kg_m3 * 1000.0
        self._fill_g = cfg.fill_g
        self._volume_m3 = self._fill_g / self._rho_g_m3
        self._released_g = 0.0
        self._flow_g_s = 0.0
        self._cup_merged_g = 0.0
        self._spilled_g = 0.0
        pool = liq.pool_size
        self._active = np.zeros(pool, dtype=bool)
        self._mass_g = np.zeros(pool)
        self._dwell_s = np.zeros(pool)
        self._born_s = np.zeros(pool)
        self._emitted = 0
        self._mouth_site = m.site("bottle_mouth").id
        self._vel6 = np.zeros(6)
        m.body_mass[cm.cup_liquid_body] = 1e-6
        self._t_origin = 0.0
        self._set_bottle_mass()
        for k in range(pool):
            self._park(k)
        self._turntable(d)
        # Command state: holding the initial pose until the first command.
        self._cmd_q = d.qpos[cm.arm_qpos].copy()
        self._cmd_qd = np.zeros(7)
        self._cmd_t = -math.inf
        self._hold_q = self._cmd_q.copy()
        self._holding = True
        self._target = self._hold_q.copy()
        mujoco.mj_forward(m, d)
        self._tilt_eff = self._tilt(d)
        self._next_tick = scale.period_s
        self._next_record = 0.0
        self._recorder = _Recorder()
        # Let the servos and the scale settle, then tare the empty cup.
        if cfg.scale.tare_on_open:
            self.advance_to(cfg.scale.stable_window_s + 3 * scale.period_s)
            scale.set_tare()

    # -- helpers -------------------------------------------------------------------
    def _park(self, k: int) -> None:
        cm, d, _ = self._need()
        a = cm.particle_qpos[k]
        d.qpos[a:a + 7] = (k * 0.05, 0.0, PARK_Z_M, 1.0, 0.0, 0.0, 0.0)
        v = cm.particle_dof[k]
        d.qvel[v:v + 6] = 0.0
        cm.model.body_gravcomp[cm.particle_bodies[k]] = 1.0
        self._active[k] = False
        self._mass_g[k] = 0.0

    def _set_bottle_mass(self) -> None:
        cm, _, _ = self._need()
        bottle_g = self._volume_m3 * self._rho_g_m3 + self._released_g
        cm.model.body_mass[cm.bottle_liquid_body] = max(bottle_g, 1e-3) / 1000.0

    def _turntable(self, d: mujoco.MjData) -> None:
        cm = self._cm
        assert cm is not None
        c = self.config.cell
        angle = self._phase + c.angular_speed_rad_s * (d.time - self._t_origin)
        d.qpos[cm.turntable_qpos] = angle
        d.qvel[cm.turntable_dof] = c.angular_speed_rad_s

    def _tilt(self, d: mujoco.MjData) -> float:
        cm = self._cm
        assert cm is not None
        axis_z = float(d.xmat[cm.bottle_body][8])
        return math.acos(max(-1.0, min(1.0, axis_z)))

    # -- commands ------------------------------------------------------------------
    def command(self, q_rad: Any, qd_rad_s: Any = None) -> None:
        """A joint position command (7 values, rad; optional velocities, rad/s) at the
        present sim time. Positions outside the URDF limits are rejected, not clipped."""
        self._need()
        q = np.asarray(q_rad, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise PlanError(f"joint command {q_rad!r} must be 7 finite positions (rad)")
        bad = np.nonzero((q < self._lo - 1e-6) | (q > self._hi + 1e-6))[0]
        if len(bad):
            j = int(bad[0])
            raise PlanError(
                f"joint command {LEFT_ARM_JOINTS[j]}={float(q[j])!r} rad is outside its limits "
                f"[{self._lo[j]:.4f}, {self._hi[j]:.4f}]"
            )
        if qd_rad_s is None:
            qd = np.zeros(7)
        else:
            qd = np.asarray(qd_rad_s, dtype=float).reshape(-1)
            if qd.shape != (7,) or not np.all(np.isfinite(qd)):
                raise PlanError(f"joint velocities {qd_rad_s!r} must be 7 finite values (rad/s)")
        assert self._data is not None
        self._cmd_q, self._cmd_qd, self._cmd_t = q, qd, float(self._data.time)
        self._holding = False

    def hold(self) -> None:
        """Stop tracking now and hold the present position (as after the command timeout)
        until the next :meth:`command`."""
        cm, d, _ = self._need()
        self._holding = True
        self._hold_q = d.qpos[cm.arm_qpos].copy()

    def set_joint_positions(self, q_rad: Any) -> None:
        """Place the left arm at ``q_rad`` at rest (a reset, not a motion) and hold it."""
        cm, d, _ = self._need()
        q = np.asarray(q_rad, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise PlanError(f"joint positions {q_rad!r} must be 7 finite values (rad)")
        d.qpos[cm.arm_qpos] = q
        d.qvel[cm.arm_dof] = 0.0
        self._cmd_q, self._cmd_qd, self._cmd_t = q.copy(), np.zeros(7), -math.inf
        self._hold_q = q.copy()
        self._holding = True
        mujoco.mj_forward(cm.model, d)
        self._tilt_eff = self._tilt(d)

    def tare(self) -> bool:
        """Tare the scale now (as a tare command frame would); False if unstable."""
        return self._need()[2].set_tare()

    # -- stepping ------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance the sim by ``dt_s`` seconds (rounded to whole physics steps)."""
        _, d, _ = self._need()
        if not math.isfinite(dt_s) or dt_s < 0:
            raise PlanError(f"dt_s={dt_s!r} must be finite and >= 0")
        self.advance_to(d.time + dt_s)

    def advance_to(self, t_s: float) -> None:
        """Integrate until sim time reaches ``t_s`` (no-op if it already has)."""
        cm, d, scale = self._need()
        if not math.isfinite(t_s):
            raise PlanError(f"t_s={t_s!r} must be finite")
        m = cm.model
        dt = m.opt.timestep
        cfg = self.config
        timeout = cfg.arm.command_timeout_s
        extrap = cfg.arm.extrapolate_max_s
        rec_period = 1.0 / cfg.record_rate_hz
        arm_qpos, arm_act = cm.arm_qpos, cm.arm_act
        liquid_on = cfg.liquid.enabled and self._fill_g > 0
        sensor = cm.scale_sensor_adr + 2
        while d.time < t_s - 0.5 * dt:
            now = d.time
            # Baxter's command timeout: hold where the arm is.
            if not self._holding and now - self._cmd_t > timeout:
                self._holding = True
                self._hold_q = d.qpos[arm_qpos].copy()
            if self._holding:
                target = self._hold_q
                qd_ff = np.zeros(7)
            else:
                qd_ff = self._cmd_qd
                target = self._cmd_q + qd_ff * min(now - self._cmd_t, extrap)
            self._target = target
            d.ctrl[arm_act] = target + self._kv_over_kp * qd_ff
            self._turntable(d)
            if liquid_on:
                self._outflow_step(d, dt)
            mujoco.mj_step(m, d)
            if self._active.any():
                self._particles_step(d, dt)
            scale.add_force(float(d.sensordata[sensor]))
            if d.time >= self._next_tick - 1e-9:
                scale.tick(d.time)
                self._next_tick += scale.period_s
            if d.time >= self._next_record - 1e-9:
                self._record(d)
                self._next_record += rec_period

    # -- liquid ----------------------------------------------------------------------
    def _outflow_step(self, d: mujoco.MjData, dt: float) -> None:
        cm = self._cm
        assert cm is not None
        liq = self.config.liquid
        tilt = self._tilt(d)
        lag = liq.surface_lag_s
        self._tilt_eff += (tilt - self._tilt_eff) * (dt / (lag + dt) if lag > 0 else 1.0)
        if self._volume_m3 <= 0.0:
            self._flow_g_s = 0.0
            return
        out = self._outflow.sample(self._volume_m3, self._tilt_eff, self._cd)
        dv = min(out.flow_m3_s * dt, self._volume_m3)
        self._volume_m3 -= dv
        if self._volume_m3 < 1e-12:
            self._volume_m3 = 0.0
        self._flow_g_s = dv * self._rho_g_m3 / dt
        self._released_g += dv * self._rho_g_m3
        mp = liq.particle_mass_g
        # The last particle takes whatever is left once the bottle is (numerically) empty.
        last = self._volume_m3 == 0.0 and self._released_g > 1e-9
        while self._released_g >= mp - 1e-9 or last:
            free = np.nonzero(~self._active)[0]
            if len(free) == 0:
                break  # pool exhausted: the mass waits in the bottle's account
            mass = min(mp, self._released_g)
            self._spawn(int(free[0]), mass, out.jet_speed_m_s, out.x_offset_m, d)
            self._released_g -= mass
            if self._released_g <= 1e-9:
                self._released_g = 0.0
                break
        self._set_bottle_mass()

    def _spawn(self, k: int, mass_g: float, speed: float, x_off: float,
               d: mujoco.MjData) -> None:
        cm = self._cm
        assert cm is not None
        m = cm.model
        noise = self.config.noise
        rot = d.xmat[cm.bottle_body].reshape(3, 3)
        axis = rot[:, 2].copy()
        down = np.array([0.0, 0.0, -1.0]) - (-axis[2]) * axis
        nd = float(np.linalg.norm(down))
        down = down / nd if nd > 1e-9 else rot[:, 0].copy()
        mouth = d.site_xpos[self._mouth_site]
        pos = mouth + x_off * down + axis * self.config.liquid.particle_radius_m
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._mouth_site, self._vel6, 0)
        direction = axis
        if noise.jet_angle_std_rad:
            direction = axis + noise.jet_angle_std_rad * self._rng_jet.standard_normal(3)
            direction -= 0.0
            direction /= np.linalg.norm(direction)
        if noise.jet_speed_rel_std:
            speed *= max(0.0, 1.0 + noise.jet_speed_rel_std * self._rng_jet.standard_normal())
        vel = self._vel6[3:] + speed * direction
        a = cm.particle_qpos[k]
        d.qpos[a:a + 3] = pos
        d.qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
        v = cm.particle_dof[k]
        d.qvel[v:v + 3] = vel
        d.qvel[v + 3:v + 6] = 0.0
        m.body_mass[cm.particle_bodies[k]] = mass_g / 1000.0
        m.body_gravcomp[cm.particle_bodies[k]] = 0.0
        self._active[k] = True
        self._mass_g[k] = mass_g
        self._dwell_s[k] = 0.0
        self._born_s[k] = d.time
        self._emitted += 1

    def _particles_step(self, d: mujoco.MjData, dt: float) -> None:
        cm = self._cm
        assert cm is not None
        c = self.config.cell
        idx = np.nonzero(self._active)[0]
        pos = d.xpos[cm.particle_bodies[idx]]
        rel = pos - d.xpos[cm.cup_body]
        radial = np.hypot(rel[:, 0], rel[:, 1])
        below_rim = rel[:, 2] < c.cup_height_m
        inside = below_rim & (radial < c.cup_inner_radius_m)
        outside = below_rim & (radial > c.cup_inner_radius_m + c.cup_wall_m
                               + self.config.liquid.particle_radius_m)
        self._dwell_s[idx[inside]] += dt
        stale = (d.time - self._born_s[idx]) > _MAX_FLIGHT_S
        merged = False
        for j, k in enumerate(idx):
            if inside[j] and self._dwell_s[k] >= self.config.liquid.settle_time_s:
                self._cup_merged_g += self._mass_g[k]
                self._park(int(k))
                merged = True
            elif (outside[j] and not inside[j]) or (stale[j] and not inside[j]):
                self._spilled_g += self._mass_g[k]
                self._park(int(k))
        if merged:
            cm.model.body_mass[cm.cup_liquid_body] = max(self._cup_merged_g, 1e-3) / 1000.0
            level = self._cup_merged_g / self._rho_g_m3 / (math.pi * c.cup_inner_radius_m**2)
            top = c.cup_height_m - c.cup_wall_m
            cm.model.geom_pos[cm.cup_level_geom][2] = min(level, top) - 0.01

    # -- bookkeeping views -------------------------------------------------------------
    def _accounts(self) -> tuple[float, float, float, float]:
        """(bottle_g, in_flight_g, cup_g, spilled_g)."""
        cm, d, _ = self._need()
        bottle = self._volume_m3 * self._rho_g_m3 + self._released_g
        idx = np.nonzero(self._active)[0]
        in_cup = 0.0
        if len(idx):
            c = self.config.cell
            rel = d.xpos[cm.particle_bodies[idx]] - d.xpos[cm.cup_body]
            inside = (np.hypot(rel[:, 0], rel[:, 1]) < c.cup_inner_radius_m) & (
                rel[:, 2] < c.cup_height_m)
            in_cup = float(self._mass_g[idx[inside]].sum())
            flight = float(self._mass_g[idx].sum()) - in_cup
        else:
            flight = 0.0
        return bottle, flight, self._cup_merged_g + in_cup, self._spilled_g

    def _record(self, d: mujoco.MjData) -> None:
        cm = self._cm
        scale = self._scale
        assert cm is not None
        assert scale is not None
        bottle, flight, cup, spilled = self._accounts()
        self._recorder.add(
            t_s=d.time, q_rad=d.qpos[cm.arm_qpos].copy(), target_rad=self._target.copy(),
            tilt_rad=self._tilt(d), flow_g_s=self._flow_g_s, bottle_g=bottle,
            in_flight_g=flight, cup_g=cup, spilled_g=spilled,
            scale_g=scale.reading.net_g if scale.reading is not None else math.nan,
        )

    def state(self) -> SimState:
        """A snapshot of the cell at the present sim time."""
        cm, d, scale = self._need()
        bottle, flight, cup, spilled = self._accounts()
        return SimState(
            t_s=float(d.time),
            q_rad=d.qpos[cm.arm_qpos].copy(),
            qd_rad_s=d.qvel[cm.arm_dof].copy(),
            tau_nm=d.actuator_force[cm.arm_act].copy(),
            target_rad=np.asarray(self._target).copy(),
            holding=self._holding,
            tilt_rad=self._tilt(d),
            turntable_angle_rad=float(d.qpos[cm.turntable_qpos]),
            bottle_g=bottle, in_flight_g=flight, cup_g=cup, spilled_g=spilled,
            flow_g_s=self._flow_g_s,
            scale=scale.reading,
        )

    def arm_state(self) -> tuple[float, list[float], list[float], list[float], bool]:
        """The arm's part of :meth:`state` only, cheaply (no liquid bookkeeping): sim time
        (s), joint positions (rad), velocities (rad/s), actuator efforts (N·m), holding."""
        cm, d, _ = self._need()
        return (float(d.time), d.qpos[cm.arm_qpos].tolist(), d.qvel[cm.arm_dof].tolist(),
                d.actuator_force[cm.arm_act].tolist(), self._holding)

    def series(self) -> TimeSeries:
        """Everything recorded since the simulator opened."""
        return self._recorder.series()

    @property
    def model(self) -> mujoco.MjModel:
        return self._need()[0].model

    @property
    def data(self) -> mujoco.MjData:
        return self._need()[1]

    @property
    def cell_model(self) -> CellModel:
        return self._need()[0]

    @property
    def scale_frames_sent(self) -> int:
        """Weight frames the emulated scale has sent on its bus since the sim opened."""
        return self._need()[2].frames_sent

    # -- a whole plan ----------------------------------------------------------------
    def run(
        self,
        plan: JointPlan | tuple[Any, Any],
        *,
        start_at_plan: bool = True,
        callback: Callable[[PourSim], None] | None = None,
        callback_period_s: float = 0.04,
    ) -> PourOutcome:
        """Stream ``plan`` (``t (N,)`` s from 0, ``q (N, 7)`` rad in
        :data:`LEFT_ARM_JOINTS` order; ``qd`` used when present) at ``command_rate_hz``,
        then stop commanding (the arm holds after the timeout) and let the liquid and the
        scale settle. ``start_at_plan`` places the arm at rest at ``q[0]`` first.
        ``callback(sim)`` runs every ``callback_period_s`` of sim time (e.g. to render).
        The trial starts with the plan: the turntable is at ``phase_rad`` at the plan's
        t=0, as the planner assumed (it is turned there if it ran before)."""
        cm, d, scale = self._need()
        t, q, qd = _plan_arrays(plan)
        if start_at_plan:
            self.set_joint_positions(q[0])
        t0 = float(d.time)
        # The trial starts with the plan: its t=0 is the turntable's phase reference.
        self._t_origin = t0 - float(t[0])
        self._turntable(d)
        mujoco.mj_forward(cm.model, d)
        rate = self.config.command_rate_hz
        n_cmd = math.floor((t[-1] - t[0]) * rate + 1e-9) + 1
        errors = np.zeros(7)
        next_cb = [float(d.time)]

        def maybe_callback() -> None:
            if callback is not None and d.time >= next_cb[0] - 1e-9:
                callback(self)
                next_cb[0] += callback_period_s

        for k in range(n_cmd):
            tk = t[0] + k / rate
            qk = np.array([np.interp(tk, t, q[:, j]) for j in range(7)])
            qdk = np.array([np.interp(tk, t, qd[:, j]) for j in range(7)])
            self.advance_to(t0 + k / rate)
            maybe_callback()
            errors = np.maximum(errors, np.abs(d.qpos[cm.arm_qpos] - qk))
            self.command(qk, qdk)
        self.advance_to(t0 + (n_cmd - 1) / rate + 1.0 / rate)
        end = float(d.time)
        cfg = self.config
        chunk = min(_SETTLE_CHUNK_S, callback_period_s) if callback else _SETTLE_CHUNK_S
        while True:
            self.step(chunk)
            maybe_callback()
            waited = d.time - end
            reading = scale.reading
            quiet = (not self._active.any() and self._flow_g_s == 0.0
                     and reading is not None and reading.stable)
            if (waited >= cfg.settle_min_s and quiet) or waited >= cfg.settle_max_s:
                break
        bottle, flight, cup, spilled = self._accounts()
        reading = scale.reading
        assert reading is not None
        return PourOutcome(
            cup_g=reading.net_g, cup_true_g=cup, spilled_g=spilled, bottle_g=bottle,
            in_flight_g=flight, fill_g=self._fill_g, scale_stable=reading.stable,
            duration_s=float(d.time) - t0, tracking_error_rad=errors, series=self.series(),
        )


def _plan_arrays(plan: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(plan, tuple):
        if len(plan) != 2:
            raise PlanError(f"a plan tuple must be (t, q), got {len(plan)} items")
        t_raw, q_raw, qd_raw = plan[0], plan[1], None
    else:
        try:
            t_raw, q_raw = plan.t, plan.q
        except AttributeError:
            raise PlanError(f"plan {type(plan).__name__} has no t and q arrays") from None
        qd_raw = getattr(plan, "qd", None)
        names = getattr(plan, "joint_names", None)
        if names is not None and tuple(names) != LEFT_ARM_JOINTS:
            raise PlanError(f"plan joint_names={tuple(names)!r}, expected {LEFT_ARM_JOINTS!r}")
    t = np.asarray(t_raw, dtype=float)
    q = np.asarray(q_raw, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise PlanError(f"plan t must be a 1-D array of at least 2 times, shape {t.shape}")
    if q.shape != (len(t), 7):
        raise PlanError(f"plan q has shape {q.shape}, expected ({len(t)}, 7)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        raise PlanError("plan t and q must be finite (found NaN or infinity)")
    if np.any(np.diff(t) <= 0):
        k = int(np.nonzero(np.diff(t) <= 0)[0][0])
        raise PlanError(
            f"plan t must increase strictly: t[{k}]={t[k]!r} >= t[{k + 1}]={t[k + 1]!r}"
        )
    if qd_raw is None:
        qd = np.gradient(q, t, axis=0)
    else:
        qd = np.asarray(qd_raw, dtype=float)
        if qd.shape != q.shape or not np.all(np.isfinite(qd)):
            raise PlanError(
                f"plan qd has shape {qd.shape} or non-finite values, expected {q.shape}"
            )
    return t, q, qd
