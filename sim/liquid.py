"""Reduced-order outflow model of the bottle: how much liquid leaves the mouth, and how fast.

The bottle is a cylinder of radius R (bottom at z'=0 of the bottle frame) whose last
``shoulder_length_m`` narrows as a cone to the neck's radius r at z'=H; the neck of
length l follows on the axis; the mouth is the disc at z'=H+l.
Tilted by θ (the angle between the bottle's axis and the world's up), the liquid's
surface is horizontal (quasi-static; a first-order lag ``surface_lag_s`` on θ stands
in for slosh). With x' the coordinate across the axis pointing downhill, the height of
a point above the bottom centre is ``h = z' cos θ − x' sin θ``. The liquid fills
``h < s``; the level s solves ``V(s, θ) = volume`` (slices of the cylinder are circular
segments of each slice's radius). The neck is assumed full up to s (its volume is neglected).

Flow through the part of the mouth that lies below the surface, Torricelli-like:
``Q = Cd ∫_{mouth, h<s} sqrt(2 g (s − h)) dA``. Nothing flows while the surface is
below the lowest point of the lip, i.e. below the critical tilt θc(fill) where
``s(V, θc) = (H+l) cos θc − r sin θc``; θc grows as the bottle empties, so a tilt held
steady pours a fill-dependent amount and then stops. The jet leaves along the bottle's
axis at the mean speed ``Q / (Cd · wetted area)`` from the centroid of the wetted part
of the mouth.

Tables of s, Q, the jet speed and the wetted centroid over (fill fraction, θ) are
computed once per geometry; lookups interpolate bilinearly, so the model is smooth in
both arguments and costs microseconds per step.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sim.config import BottleConfig

__all__ = ["G_M_S2", "OutflowModel", "OutflowSample"]

logger = logging.getLogger(__name__)

G_M_S2 = 9.81
_N_FILL = 121
_N_TILT = 181
_N_SLICE = 160
_N_MOUTH = 64
_N_LEVEL = 600
_AIR_ENTRY = 0.5


def _segment_area(c: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
    """Area of the part x' > c of a disc of the given radius (vectorised in c)."""
    u = np.clip(c / radius, -1.0, 1.0)
    return radius * radius * (np.arccos(u) - u * np.sqrt(1.0 - u * u))


@dataclass(frozen=True)
class OutflowSample:
    """The outflow at one instant. ``flow_m3_s`` ≥ 0; the jet leaves at ``jet_speed_m_s``
    along the bottle's axis from ``x_offset_m`` downhill of the mouth's centre."""

    flow_m3_s: float
    jet_speed_m_s: float
    x_offset_m: float
    level_m: float


_TABLES: dict[BottleConfig, tuple[np.ndarray, ...]] = {}


class OutflowModel:
    """Tabulated outflow of one bottle geometry (pure numpy; no MuJoCo)."""

    def __init__(self, bottle: BottleConfig) -> None:
        self.bottle = bottle
        self.volume_m3 = bottle.volume_m3
        self._fill = np.linspace(0.0, 1.0, _N_FILL)
        self._tilt = np.linspace(0.0, math.pi, _N_TILT)
        cached = _TABLES.get(bottle)
        if cached is None:
            cached = self._tabulate()
            _TABLES[bottle] = cached
        self._level, self._flow, self._speed, self._xoff = cached

    # -- tables --------------------------------------------------------------------
    def _tabulate(self) -> tuple[np.ndarray, ...]:
        """Level, flow (ideal · air-entry factor, without Cd), jet speed and wetted
        centroid on the (fill, tilt) grid; vectorised over fills and levels."""
        b = self.bottle
        big_r, height, r = b.body_radius_m, b.body_height_m, b.neck_radius_m
        z = (np.arange(_N_SLICE) + 0.5) / _N_SLICE * height
        dz = height / _N_SLICE
        radius = b.radius_at(z)
        xm = (np.arange(_N_MOUTH) + 0.5) / _N_MOUTH * 2 * r - r
        width = 2 * np.sqrt(np.maximum(r * r - xm * xm, 0.0)) * (2 * r / _N_MOUTH)
        mouth_area = float(width.sum())
        volumes = self._fill * self.volume_m3
        level = np.zeros((_N_FILL, _N_TILT))
        flow = np.zeros_like(level)
        speed = np.zeros_like(level)
        xoff = np.full_like(level, r)
        for j, theta in enumerate(self._tilt):
            sin_t, cos_t = math.sin(theta), math.cos(theta)
            lo = min(0.0, height * cos_t) - big_r * sin_t
            hi = max(0.0, height * cos_t) + big_r * sin_t
            s_grid = np.linspace(lo, hi, _N_LEVEL)
            if sin_t < 1e-9:
                below = (z[None, :] * cos_t < s_grid[:, None]) * (math.pi * radius**2)[None, :]
            else:
                c = (z[None, :] * cos_t - s_grid[:, None]) / sin_t
                below = _segment_area(c, radius[None, :])
            v_curve = np.maximum.accumulate(below.sum(axis=1) * dz)
            s = np.interp(volumes, v_curve, s_grid)
            s[0] = lo
            level[:, j] = s
            depth = s[:, None] - (b.mouth_height_m * cos_t - xm[None, :] * sin_t)
            wet = depth > 0
            da = width[None, :] * wet
            area = da.sum(axis=1)
            q = (np.sqrt(2 * G_M_S2 * np.maximum(depth, 0.0)) * da).sum(axis=1)
            # Air must enter through the mouth too: a fully submerged mouth glugs at
            # about half the flow.
            wet_fraction = area / mouth_area
            q = q * (1.0 - _AIR_ENTRY * wet_fraction**4)
            has = area > 0
            flow[:, j] = q
            speed[has, j] = q[has] / area[has]
            xoff[has, j] = (da * xm[None, :]).sum(axis=1)[has] / area[has]
        flow[0, :] = 0.0
        return level, flow, speed, xoff

    # -- lookups -------------------------------------------------------------------
    def _bilinear(self, table: np.ndarray, fill: float, theta: float) -> float:
        fi = min(max(fill, 0.0), 1.0) * (_N_FILL - 1)
        tj = min(max(theta, 0.0), math.pi) / math.pi * (_N_TILT - 1)
        i0 = min(int(fi), _N_FILL - 2)
        j0 = min(int(tj), _N_TILT - 2)
        a, b = fi - i0, tj - j0
        return float(
            (1 - a) * ((1 - b) * table[i0, j0] + b * table[i0, j0 + 1])
            + a * ((1 - b) * table[i0 + 1, j0] + b * table[i0 + 1, j0 + 1])
        )

    def sample(
        self, volume_m3: float, tilt_rad: float, discharge_coefficient: float
    ) -> OutflowSample:
        """Outflow with ``volume_m3`` of liquid in the bottle tilted by ``tilt_rad``."""
        fill = volume_m3 / self.volume_m3
        if fill <= 0.0:
            return OutflowSample(0.0, 0.0, self.bottle.neck_radius_m, 0.0)
        q = self._bilinear(self._flow, fill, tilt_rad)
        if q <= 0.0:
            return OutflowSample(0.0, 0.0, self.bottle.neck_radius_m,
                                 self._bilinear(self._level, fill, tilt_rad))
        return OutflowSample(
            flow_m3_s=discharge_coefficient * q,
            jet_speed_m_s=self._bilinear(self._speed, fill, tilt_rad),
            x_offset_m=self._bilinear(self._xoff, fill, tilt_rad),
            level_m=self._bilinear(self._level, fill, tilt_rad),
        )

    def critical_tilt_rad(self, volume_m3: float) -> float:
        """Smallest tilt at which liquid reaches the lip, for ``volume_m3`` in the bottle."""
        fill = min(max(volume_m3 / self.volume_m3, 0.0), 1.0)
        col = np.array([self._bilinear(self._flow, fill, float(t)) for t in self._tilt])
        wet = np.nonzero(col > 0)[0]
        if len(wet) == 0:
            return math.pi
        j = int(wet[0])
        if j == 0:
            return 0.0
        # Interpolate where the head above the lip crosses zero between j-1 and j.
        b = self.bottle
        def head(theta: float) -> float:
            s = self._bilinear(self._level, fill, theta)
            return s - (b.mouth_height_m * math.cos(theta) - b.neck_radius_m * math.sin(theta))
        t0, t1 = float(self._tilt[j - 1]), float(self._tilt[j])
        h0, h1 = head(t0), head(t1)
        return t0 if h1 == h0 else t0 + (t1 - t0) * (-h0) / (h1 - h0)
