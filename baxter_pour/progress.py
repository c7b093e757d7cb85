"""Progress display for long work (benchmarks, campaigns), one place for its settings.

Bars and progress notes go to stderr (above any bar), so a command's own output on stdout
stays its result.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

from tqdm import tqdm

log = logging.getLogger(__name__)

__all__ = ["note", "progress"]


def progress(**kwargs: Any) -> tqdm:
    """A tqdm bar on stderr without tqdm's monitor thread (it outlives the bar, which
    the test suite's leak check would rightly flag; bars here are updated often enough)."""
    tqdm.monitor_interval = 0
    return tqdm(**kwargs)


def note(message: str) -> None:
    """A progress line for the operator (stderr, above any running bar)."""
    tqdm.write(message, file=sys.stderr)
