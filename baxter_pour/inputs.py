"""Checks of the numbers a user gives (grams, tolerances, counts), one place for all of
them, run before anything pours. Each raises the caller's error type (a
:class:`~baxter_pour.errors.BaxterPourError`, exit code 2) naming the option and the
value."""

from __future__ import annotations

import logging
import math

from baxter_pour.errors import BaxterPourError, CampaignError

log = logging.getLogger(__name__)

__all__ = ["at_least", "positive_grams"]


def positive_grams(what: str, value: float | str, *,
                   error: type[BaxterPourError] = CampaignError) -> float:
    """``value`` (a mass or a tolerance, grams) if it is a finite number > 0."""
    try:
        g = float(value)
    except (TypeError, ValueError):
        raise error(f"{what} {value!r}: not a number of grams") from None
    if not (math.isfinite(g) and g > 0):
        raise error(f"{what} {value!r}: must be a finite number of grams > 0")
    return g


def at_least(what: str, value: int, minimum: int, *, why: str = "",
             error: type[BaxterPourError] = CampaignError) -> int:
    """``value`` if it is an integer >= ``minimum``; ``why`` says where the minimum comes
    from."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise error(f"{what} {value!r}: must be at least {minimum}"
                    + (f" ({why})" if why else ""))
    return value
