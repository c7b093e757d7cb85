"""What a cell is to the controller: ``with cell: cell.run_trial(tilt)``."""

from __future__ import annotations

import abc
import logging
from collections.abc import Sequence
from typing import Any, Self

from baxter_pour.trial import TrialOutcome
from trajectories.cell import CellGeometry
from trajectories.tilt import TiltParams

log = logging.getLogger(__name__)

__all__ = ["Cell", "Tilt"]

#: A pour's tilt: :class:`TiltParams`, or its five numbers in the learner's order.
Tilt = TiltParams | Sequence[float]


class Cell(abc.ABC):
    """A cell the controller can run trials on: ``with cell: cell.run_trial(tilt)``."""

    name: str
    simulated: bool
    geometry: CellGeometry

    @abc.abstractmethod
    def start(self) -> Self: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def run_trial(self, tilt: Tilt) -> TrialOutcome: ...

    def after_trial(self) -> None:
        """Called by the controller after a result was sent (e.g. reset a simulated cell)."""
        return None

    def describe(self) -> dict[str, Any]:
        """Cell and configuration (JSON values), for the trial store."""
        return {"name": self.name, "simulated": self.simulated,
                "geometry": self.geometry.to_dict()}

    def config_record(self) -> dict[str, Any]:
        """Everything that decides how this cell pours (JSON values), hashed into the
        config digest of its info record; by default its description."""
        return self.describe()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def log_outcome(cell: str, outcome: TrialOutcome) -> TrialOutcome:
    """The trial's outcome in the cell's log, at INFO: the executor has already logged a
    refusal or abort with its reason at WARNING; this line names the cell."""
    if outcome.ok:
        log.info("cell %s: trial measured %.1f g", cell, outcome.measured_g or 0.0)
    else:
        log.info("cell %s: trial %s: %s", cell, outcome.status.value, outcome.reason)
    return outcome
