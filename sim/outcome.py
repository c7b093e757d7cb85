"""What a whole simulated pour takes (:class:`JointPlan`) and gives (:class:`PourOutcome`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sim.recording import TimeSeries

__all__ = ["JointPlan", "PourOutcome"]

logger = logging.getLogger(__name__)


class JointPlan(Protocol):
    """What :meth:`PourSim.run` needs of a plan (``trajectories.plan.PourPlan`` fits):
    ``t`` (N,) s from 0 and ``q`` (N, 7) rad; ``qd`` (N, 7) rad/s, ``joint_names`` and
    ``geometry_digest`` are used when present."""

    t: np.ndarray
    q: np.ndarray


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
