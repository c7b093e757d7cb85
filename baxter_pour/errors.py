"""The application's exceptions: one root, :class:`BaxterPourError`.

Every error the application raises for the user (a bad argument, a cell that cannot be
served, a store from elsewhere, a campaign that cannot run) derives from it, so the
command line reports them all as one line (see :func:`baxter_pour.cli.main`); the lower
layers have roots of their own (``LearnerError``, ``PlanningError``, ``DriverError``,
``LinkError``, ``SimError``).
"""

from __future__ import annotations

import enum
import logging

log = logging.getLogger(__name__)

__all__ = [
    "BaxterPourError",
    "CampaignError",
    "CellError",
    "CellUnreachable",
    "CommandError",
    "ExitCode",
    "RecordingError",
    "StoreError",
    "TrialError",
]


class ExitCode(enum.IntEnum):
    """What ``baxter-pour`` exits with (documented in the README's command-line section)."""

    OK = 0
    """The command did what was asked."""
    FAILED = 1
    """A trial or a campaign ran and failed (aborted pour, target not reached, ...)."""
    USAGE = 2
    """Bad arguments or configuration: nothing moved."""
    UNREACHABLE = 3
    """The cell (or another node the command needs) did not answer in time."""


class BaxterPourError(Exception):
    """Root of the application's errors; the message is meant for the user.

    ``exit_code``: what the command line exits with when this error ends a command."""

    exit_code: ExitCode = ExitCode.USAGE


class TrialError(BaxterPourError):
    """Root of the trial executor's own errors (bad configuration, a cell not ready)."""


class CellError(TrialError):
    """A cell that cannot be built or served (bad config, not started, sync lost)."""


class StoreError(BaxterPourError):
    """The trial store cannot be opened or written (path, schema, a row's state)."""


class RecordingError(BaxterPourError):
    """A trial recording that cannot be configured, written or read (path, size, format)."""


class CampaignError(BaxterPourError):
    """A campaign that cannot run (bad protocol or arguments, a store from elsewhere)."""


class CommandError(BaxterPourError):
    """A command cannot proceed; the message says what to do about it."""


class CellUnreachable(BaxterPourError):
    """No cell (or node) answered within the time the user gave; the message names the
    cell, the endpoints tried and how long it waited."""

    exit_code = ExitCode.UNREACHABLE
