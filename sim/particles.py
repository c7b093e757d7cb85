"""The particle pool: the liquid in flight, as a fixed set of MuJoCo free bodies.

A particle is emitted at the bottle's mouth with the jet's speed along the bottle's axis
(plus the mouth's own velocity), flies, and ends either *merged* (it stayed inside the cup
for ``settle_time_s``) or *spilled* (it fell outside the cup's wall below the rim, or
flew longer than :data:`MAX_FLIGHT_S`); then it is parked far below the cell (gravity
compensated, weightless for the scale) and its slot is free again. World frame (the
robot's ``base``), metres, m/s, grams, seconds.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from sim.config import SimConfig
from sim.model import PARK_Z_M, CellModel

__all__ = ["MAX_FLIGHT_S", "ParticlePool"]

logger = logging.getLogger(__name__)

#: A particle still flying after this long (s) is counted as spilled.
MAX_FLIGHT_S = 3.0


class ParticlePool:
    """``pool_size`` particle bodies: which fly (``active``), their mass (g), how long each
    has been inside the cup (``dwell_s``) and when it was emitted (``born_s``)."""

    def __init__(self, cm: CellModel, config: SimConfig) -> None:
        self.cm = cm
        self.config = config
        n = config.liquid.pool_size
        self.active = np.zeros(n, dtype=bool)
        self.mass_g = np.zeros(n)
        self.dwell_s = np.zeros(n)
        self.born_s = np.zeros(n)
        self.emitted = 0
        self._mouth_site = cm.model.site("bottle_mouth").id
        self._vel6 = np.zeros(6)

    def reset(self, d: mujoco.MjData) -> None:
        """Every particle parked, none emitted."""
        self.active[:] = False
        self.mass_g[:] = 0.0
        self.dwell_s[:] = 0.0
        self.born_s[:] = 0.0
        self.emitted = 0
        for k in range(len(self.active)):
            self.park(d, k)

    def park(self, d: mujoco.MjData, k: int) -> None:
        """Take particle ``k`` out of the cell (far below it, at rest, weightless)."""
        cm = self.cm
        a = cm.particle_qpos[k]
        d.qpos[a:a + 7] = (k * 0.05, 0.0, PARK_Z_M, 1.0, 0.0, 0.0, 0.0)
        v = cm.particle_dof[k]
        d.qvel[v:v + 6] = 0.0
        cm.model.body_gravcomp[cm.particle_bodies[k]] = 1.0
        self.active[k] = False
        self.mass_g[k] = 0.0

    def free_slot(self) -> int | None:
        """A parked particle's index, None when all fly (the pool is exhausted)."""
        free = np.nonzero(~self.active)[0]
        return int(free[0]) if len(free) else None

    def spawn(self, d: mujoco.MjData, k: int, mass_g: float, speed_m_s: float,
              x_offset_m: float, rng: np.random.Generator) -> None:
        """Emit particle ``k`` of ``mass_g`` at the mouth, ``x_offset_m`` towards the low
        side of the lip, at ``speed_m_s`` along the bottle's axis (jet noise from ``rng``)."""
        cm = self.cm
        m = cm.model
        noise = self.config.noise
        rot = d.xmat[cm.bottle_body].reshape(3, 3)
        axis = rot[:, 2].copy()
        down = np.array([0.0, 0.0, -1.0]) - (-axis[2]) * axis
        nd = float(np.linalg.norm(down))
        down = down / nd if nd > 1e-9 else rot[:, 0].copy()
        mouth = d.site_xpos[self._mouth_site]
        pos = mouth + x_offset_m * down + axis * self.config.liquid.particle_radius_m
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._mouth_site, self._vel6, 0)
        direction = axis
        if noise.jet_angle_std_rad:
            direction = axis + noise.jet_angle_std_rad * rng.standard_normal(3)
            direction /= np.linalg.norm(direction)
        speed = speed_m_s
        if noise.jet_speed_rel_std:
            speed *= max(0.0, 1.0 + noise.jet_speed_rel_std * rng.standard_normal())
        vel = self._vel6[3:] + speed * direction
        a = cm.particle_qpos[k]
        d.qpos[a:a + 3] = pos
        d.qpos[a + 3:a + 7] = (1.0, 0.0, 0.0, 0.0)
        v = cm.particle_dof[k]
        d.qvel[v:v + 3] = vel
        d.qvel[v + 3:v + 6] = 0.0
        m.body_mass[cm.particle_bodies[k]] = mass_g / 1000.0
        m.body_gravcomp[cm.particle_bodies[k]] = 0.0
        self.active[k] = True
        self.mass_g[k] = mass_g
        self.dwell_s[k] = 0.0
        self.born_s[k] = d.time
        self.emitted += 1

    def step(self, d: mujoco.MjData, dt_s: float) -> tuple[list[float], list[float]]:
        """After a physics step of ``dt_s``: the masses (g, in pool order) of the particles
        that merged into the cup and of those that spilled; both are parked."""
        cm = self.cm
        c = self.config.cell
        settle_s = self.config.liquid.settle_time_s
        idx = np.nonzero(self.active)[0]
        pos = d.xpos[cm.particle_bodies[idx]]
        rel = pos - d.xpos[cm.cup_body]
        radial = np.hypot(rel[:, 0], rel[:, 1])
        below_rim = rel[:, 2] < c.cup_height_m
        inside = below_rim & (radial < c.cup_inner_radius_m)
        outside = below_rim & (radial > c.cup_inner_radius_m + c.cup_wall_m
                               + self.config.liquid.particle_radius_m)
        self.dwell_s[idx[inside]] += dt_s
        stale = (d.time - self.born_s[idx]) > MAX_FLIGHT_S
        merged: list[float] = []
        spilled: list[float] = []
        for j, k in enumerate(idx):
            if inside[j] and self.dwell_s[k] >= settle_s:
                merged.append(self.mass_g[k])
                self.park(d, int(k))
            elif (outside[j] and not inside[j]) or (stale[j] and not inside[j]):
                spilled.append(self.mass_g[k])
                self.park(d, int(k))
        return merged, spilled

    def in_cup_and_flight_g(self, d: mujoco.MjData) -> tuple[float, float]:
        """Grams of the flying particles inside the cup (not yet merged), and in flight."""
        idx = np.nonzero(self.active)[0]
        if not len(idx):
            return 0.0, 0.0
        cm, c = self.cm, self.config.cell
        rel = d.xpos[cm.particle_bodies[idx]] - d.xpos[cm.cup_body]
        inside = (np.hypot(rel[:, 0], rel[:, 1]) < c.cup_inner_radius_m) & (
            rel[:, 2] < c.cup_height_m)
        in_cup = float(self.mass_g[idx[inside]].sum())
        return in_cup, float(self.mass_g[idx].sum()) - in_cup
