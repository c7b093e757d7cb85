"""The arm interface every arm implementation offers (real Baxter, in-process, simulated).

Lifecycle: construct (no side effects) → :meth:`ArmInterface.connect` → :meth:`enable` →
:meth:`send` set points at the control rate / :meth:`read_state` → :meth:`hold` or
:meth:`disable` → :meth:`close`. Implementations are context managers.

:meth:`~ArmInterface.enable` is idempotent and cheap on an enabled arm (a cell calls it
before every trial). :meth:`~ArmInterface.close` never disables: a disabled arm goes limp,
with whatever it holds; only an explicit :meth:`~ArmInterface.disable` does. A state's
``status`` is one of the hardware states (``HARDWARE_STATES``: disabled, e-stop, stopped,
error, not ready) when the arm reports one, with its ``reason``; guards in front of an
arm (the watchdog's) report their own status only when the hardware reports none.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Sequence
from typing import Self

from drivers.link.messages import JointState

__all__ = ["ArmInterface"]

logger = logging.getLogger(__name__)


class ArmInterface(abc.ABC):
    """A joint-position-controlled arm. Positions in rad, velocities in rad/s."""

    #: The joints this arm commands, in command order.
    joint_names: tuple[str, ...]

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection to the arm (idempotent)."""

    @abc.abstractmethod
    def enable(self, timeout_s: float = 2.0) -> None:
        """Enable the motors, confirmed by the arm; ArmError if not confirmed in time."""

    @abc.abstractmethod
    def disable(self) -> None:
        """Disable the motors."""

    def reset(self) -> None:
        """Clear the arm's hardware faults (a stopped robot), leaving it disabled; ArmError
        if it cannot. An arm without hardware faults: just :meth:`disable`."""
        self.disable()

    @abc.abstractmethod
    def send(self, positions_rad: Sequence[float],
             velocities_rad_s: Sequence[float] | None = None) -> None:
        """Stream one set point, one value per :attr:`joint_names` (already validated)."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Stop tracking and hold the current position."""

    @abc.abstractmethod
    def read_state(self, timeout_s: float = 1.0) -> JointState:
        """The latest measured state, its names in :attr:`joint_names` order (ArmError
        if none within ``timeout_s``)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything (idempotent); never disables the arm."""

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
