"""What a cell is to the controller: ``with cell: cell.run_trial(tilt)``."""

from __future__ import annotations

import abc
import logging
from collections.abc import Mapping, Sequence
from typing import Any, Self

from baxter_pour.errors import CellError
from baxter_pour.recording.observer import TrialObserver
from baxter_pour.trial import TrialOutcome
from trajectories.cell import CellGeometry
from trajectories.tilt import TiltParams

log = logging.getLogger(__name__)

__all__ = ["NOISE_SEED_OPTION", "Cell", "Tilt", "check_seed", "noise_seed_option"]

#: A pour's tilt: :class:`TiltParams`, or its five numbers in the learner's order.
Tilt = TiltParams | Sequence[float]

#: The trial request's option (``TrialRequest.options``) that gives a simulated cell the
#: seed of the trial's random draws (:meth:`Cell.run_trial`'s ``seed``), so that two
#: methods compared on one cell pour on the same noise streams.
NOISE_SEED_OPTION = "noise_seed"


def check_seed(seed: object) -> int:
    """``seed`` if it is a non-negative int (not a bool), else :class:`CellError` naming it."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CellError(f"seed {seed!r}: must be a non-negative integer")
    return seed


def noise_seed_option(options: Mapping[str, object]) -> int | None:
    """The request's :data:`NOISE_SEED_OPTION` (None when absent), checked
    (:class:`CellError` naming the option and its value)."""
    if NOISE_SEED_OPTION not in options:
        return None
    value = options[NOISE_SEED_OPTION]
    try:
        return check_seed(value)
    except CellError:
        raise CellError(f"options[{NOISE_SEED_OPTION!r}] = {value!r}: must be a "
                        "non-negative integer (the seed of a simulated trial's draws)"
                        ) from None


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
    def run_trial(self, tilt: Tilt, *, seed: int | None = None,
                  observer: TrialObserver | None = None) -> TrialOutcome:
        """Pour ``tilt``. ``seed``: the seed of a simulated cell's random draws for this
        trial (noise streams shared between pours); a real cell has none and ignores it
        (saying so in its log). ``observer``: told the trial as it runs (the executor's
        plan, set points, arm states and events, :meth:`baxter_pour.trial.TrialExecutor.
        run`; the cell's scale readings and turntable states during the trial), e.g. a
        :class:`~baxter_pour.recording.writer.TrialRecorder`."""

    def after_trial(self) -> None:
        """Called by the controller after a result was sent (e.g. reset a simulated cell)."""
        return None

    def prepare_next(self, reason: str) -> None:
        """Make the cell ready for the next pour (``reason``: what it follows, e.g. an
        aborted trial). A cell calls it itself before every trial but its first and after
        an abort: the simulated cell resets its sim in place; the robot cell moves the arm
        home (a Ruckig move through its watchdog) and waits for the operator to empty the
        cup and refill the bottle. This default (a cell with nothing to prepare) does
        nothing."""
        return None

    def home(self) -> str:
        """Move the arm home between trials (``baxter-pour home``); what was done.
        :class:`~baxter_pour.errors.CellError` if this cell cannot."""
        raise CellError(f"cell {self.name} cannot move its arm home")

    def interrupt(self) -> None:
        """Stop waiting between pours (e.g. for the operator): the trial service is
        closing. By default there is nothing to stop."""
        return None

    def busy(self) -> str:
        """Why the cell cannot start a trial now ("" when it can): e.g. preparing the next
        pour or waiting for the operator. The trial service answers a request with it at
        once, so a client waits for the operator instead of timing out."""
        return ""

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
