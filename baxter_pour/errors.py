"""The application's exceptions: one root, :class:`BaxterPourError`.

Every error the application raises for the user (a bad argument, a cell that cannot be
served, a store from elsewhere, a campaign that cannot run) derives from it, so the
command line reports them all as one line (see :func:`baxter_pour.cli.main`); the lower
layers have roots of their own (``LearnerError``, ``PlanningError``, ``DriverError``,
``LinkError``, ``SimError``).
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

__all__ = [
    "BaxterPourError",
    "CampaignError",
    "CellError",
    "CommandError",
    "StoreError",
    "TrialError",
]


class BaxterPourError(Exception):
    """Root of the application's errors; the message is meant for the user."""


class TrialError(BaxterPourError):
    """Root of the trial executor's own errors (bad configuration, a cell not ready)."""


class CellError(TrialError):
    """A cell that cannot be built or served (bad config, not started, sync lost)."""


class StoreError(BaxterPourError):
    """The trial store cannot be opened or written (path, schema, a row's state)."""


class CampaignError(BaxterPourError):
    """A campaign that cannot run (bad protocol or arguments, a store from elsewhere)."""


class CommandError(BaxterPourError):
    """A command cannot proceed; the message says what to do about it."""
