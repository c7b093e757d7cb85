"""Progress display for long work (library pours, searches, campaigns, benchmarks), one
place for its settings.

Bars and progress notes go to stderr (above any bar), so a command's own output on stdout
stays its result. On a terminal a bar is tqdm's; anywhere else (a log file, a pipe, CI)
tqdm would still redraw its bar with carriage returns, so :func:`progress` gives plain
lines instead, one per step (``library pours: 3/8 pours``), and never a ``\\r``.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import IO, Any, Self

from tqdm import tqdm

log = logging.getLogger(__name__)

__all__ = ["PlainProgress", "is_terminal", "note", "progress"]


def is_terminal(stream: IO[str] | None) -> bool:
    """Whether ``stream`` is a terminal (a closed or odd stream is not)."""
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError):
        return False


#: Plain progress lines: at most one per this many seconds (the first step and the last
#: always get theirs), so a log is not flooded where a terminal's bar would redraw.
PLAIN_MIN_INTERVAL_S = 5.0


class PlainProgress:
    """The part of tqdm's interface the application uses, as plain lines
    ``desc: n/total unit`` (with the postfix, if set): on the first :meth:`update`, then at
    most every ``min_interval_s``, and when the total is reached."""

    def __init__(self, *, total: int | None = None, initial: int = 0, desc: str = "",
                 unit: str = "it", file: IO[str] | None = None, disable: bool = False,
                 min_interval_s: float = PLAIN_MIN_INTERVAL_S, **_: Any) -> None:
        self.min_interval_s = min_interval_s
        self._printed_s: float | None = None
        self.total = total
        self.n = initial
        self.desc = desc
        self.unit = unit
        self.file = file
        self.disable = disable
        self.postfix = ""

    def _line(self) -> str:
        of = f"/{self.total}" if self.total is not None else ""
        post = f" ({self.postfix})" if self.postfix else ""
        return f"{self.desc}: {self.n}{of} {self.unit}{post}"

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        due = (self._printed_s is None or now - self._printed_s >= self.min_interval_s
               or (self.total is not None and self.n >= self.total))
        if due and not self.disable:
            self._printed_s = now
            print(self._line(), file=self.file or sys.stderr, flush=True)

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = s

    def close(self) -> None:
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress(**kwargs: Any) -> tqdm | PlainProgress:
    """A progress display on ``file`` (default stderr): a tqdm bar on a terminal (without
    tqdm's monitor thread: it outlives the bar, which the test suite's leak check would
    rightly flag; bars here are updated often enough), plain lines elsewhere."""
    file = kwargs.get("file") or sys.stderr
    if not is_terminal(file):
        return PlainProgress(**kwargs)
    kwargs.pop("min_interval_s", None)
    tqdm.monitor_interval = 0
    return tqdm(**kwargs)


def note(message: str) -> None:
    """A progress line for the operator (stderr, above any running bar)."""
    tqdm.write(message, file=sys.stderr)
