"""Pour planning: tilt parameters to time-optimal Baxter joint trajectories.

Modules: :mod:`~trajectories.cell` (geometry and frames), :mod:`~trajectories.limits`
(every joint limit), :mod:`~trajectories.robot` (Pinocchio model, FK, Jacobians),
:mod:`~trajectories.ik`, :mod:`~trajectories.tilt` (the five tilt parameters) and
:mod:`~trajectories.plan` (:func:`plan_pour`). Errors derive from
:class:`~trajectories.errors.PlanningError`.
"""

from trajectories.errors import CellConfigError, InfeasiblePour, InvalidTiltParams, PlanningError

__all__ = ["CellConfigError", "InfeasiblePour", "InvalidTiltParams", "PlanningError"]
