"""Progress bars for long work (benchmarks, campaigns), one place for their settings."""

from __future__ import annotations

from typing import Any

from tqdm import tqdm


def progress(**kwargs: Any) -> tqdm:
    """A tqdm bar on stderr without tqdm's monitor thread (it outlives the bar, which
    the test suite's leak check would rightly flag; bars here are updated often enough)."""
    tqdm.monitor_interval = 0
    return tqdm(**kwargs)
