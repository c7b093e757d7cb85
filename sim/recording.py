"""Recording of a simulated pour: one row per record period, as a :class:`TimeSeries`.

Units as the field names say (s, rad, g/s, g); joint arrays in
:data:`trajectories.limits.LEFT_ARM_JOINTS` order.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = ["Recorder", "TimeSeries"]

logger = logging.getLogger(__name__)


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


_NAMES = tuple(f.name for f in fields(TimeSeries))


@dataclass
class Recorder:
    """Rows of :class:`TimeSeries` fields, appended one sample at a time."""

    rows: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, **values: Any) -> None:
        for k, v in values.items():
            self.rows.setdefault(k, []).append(v)

    def series(self) -> TimeSeries:
        return TimeSeries(**{k: np.asarray(self.rows.get(k, [])) for k in _NAMES})
