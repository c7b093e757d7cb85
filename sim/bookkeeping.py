"""Liquid bookkeeping: where every gram of the fill is (bottle, in flight, cup, floor).

``bottle_g + in_flight_g + cup_g + spilled_g == fill_g`` at every step. ``bottle_g``
includes the outflow not yet released as a particle (< one particle). ``cup_g`` counts
particles merged into the cup's liquid body plus those inside the cup not yet merged (the
scale weighs all of it through the force sensor). The bottle's outflow follows
:class:`sim.liquid.OutflowModel` on the bottle's *effective* tilt, which lags its true tilt
(rad) by ``surface_lag_s`` (slosh). Grams, m³, seconds.
"""

from __future__ import annotations

import logging
import math

from sim.config import SimConfig
from sim.liquid import OutflowModel, OutflowSample
from sim.model import CellModel

__all__ = ["LiquidBook"]

logger = logging.getLogger(__name__)


class LiquidBook:
    """The liquid's accounts and the model masses that follow them (the bottle's liquid
    body, the cup's liquid body and its level)."""

    def __init__(self, cm: CellModel, config: SimConfig) -> None:
        self.cm = cm
        self.config = config
        self.outflow = OutflowModel(config.bottle)
        self.rho_g_m3 = config.liquid.density_kg_m3 * 1000.0
        self.reset(config.liquid.discharge_coefficient, 0.0)

    def reset(self, discharge_coefficient: float, tilt_rad: float) -> None:
        """A full bottle (the config's fill), an empty cup, nothing spilled; the liquid's
        surface at rest at ``tilt_rad``. Sets the model masses to match."""
        self.cd = discharge_coefficient
        self.fill_g = self.config.fill_g
        self.volume_m3 = self.fill_g / self.rho_g_m3
        self.released_g = 0.0
        self.flow_g_s = 0.0
        self.cup_merged_g = 0.0
        self.spilled_g = 0.0
        self.tilt_eff_rad = tilt_rad
        self.cm.model.body_mass[self.cm.cup_liquid_body] = 1e-6
        self.set_bottle_mass()

    @property
    def bottle_g(self) -> float:
        """Grams still in the bottle (including outflow not yet a particle)."""
        return self.volume_m3 * self.rho_g_m3 + self.released_g

    def set_bottle_mass(self) -> None:
        """The bottle's liquid body weighs what the bottle holds."""
        cm = self.cm
        cm.model.body_mass[cm.bottle_liquid_body] = max(self.bottle_g, 1e-3) / 1000.0

    def outflow_step(self, tilt_rad: float, dt_s: float) -> OutflowSample | None:
        """The surface follows ``tilt_rad``; then ``dt_s`` of outflow leaves the bottle
        and is added to :attr:`released_g` (grams waiting to become particles). None when
        the bottle is empty."""
        lag = self.config.liquid.surface_lag_s
        self.tilt_eff_rad += (tilt_rad - self.tilt_eff_rad) * (
            dt_s / (lag + dt_s) if lag > 0 else 1.0)
        if self.volume_m3 <= 0.0:
            self.flow_g_s = 0.0
            return None
        out = self.outflow.sample(self.volume_m3, self.tilt_eff_rad, self.cd)
        dv = min(out.flow_m3_s * dt_s, self.volume_m3)
        self.volume_m3 -= dv
        if self.volume_m3 < 1e-12:
            self.volume_m3 = 0.0
        self.flow_g_s = dv * self.rho_g_m3 / dt_s
        self.released_g += dv * self.rho_g_m3
        return out

    def merge(self, masses_g: list[float]) -> None:
        """Particles of ``masses_g`` joined the cup's liquid: its mass and level follow."""
        if not masses_g:
            return
        for g in masses_g:
            self.cup_merged_g += g
        cm, c = self.cm, self.config.cell
        cm.model.body_mass[cm.cup_liquid_body] = max(self.cup_merged_g, 1e-3) / 1000.0
        level = self.cup_merged_g / self.rho_g_m3 / (math.pi * c.cup_inner_radius_m**2)
        top = c.cup_height_m - c.cup_wall_m
        cm.model.geom_pos[cm.cup_level_geom][2] = min(level, top) - 0.01

    def spill(self, masses_g: list[float]) -> None:
        """Particles of ``masses_g`` missed the cup."""
        for g in masses_g:
            self.spilled_g += g

    def accounts(self, in_cup_g: float, in_flight_g: float) -> tuple[float, float, float, float]:
        """(bottle_g, in_flight_g, cup_g, spilled_g), given the flying particles' grams
        inside the cup and in flight."""
        return self.bottle_g, in_flight_g, self.cup_merged_g + in_cup_g, self.spilled_g
