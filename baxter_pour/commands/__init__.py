"""The ``baxter-pour`` commands, one module each exposing ``register(subparsers)``
(collected by :mod:`baxter_pour.cli`; their shared option groups are in
:mod:`baxter_pour.options`):

- :mod:`.plan`: ``plan`` (one pour's joint trajectory: JSON, CSV, PNG);
- :mod:`.sim`: ``sim render``;
- :mod:`.status`: ``status`` (a cell's live nodes and the age of its readings);
- :mod:`.scale`: ``scale`` (the CAN scale as a node of a cell);
- :mod:`.loop`: the closed loop: ``cell``, ``trial``, ``learn``, ``campaign``, ``trials``;
- :mod:`.home`: ``home`` (a running cell's arm home) and ``confirm`` (its operator step).

The ``bench`` commands are in :mod:`baxter_pour.bench`.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading

log = logging.getLogger(__name__)

__all__ = ["serve_until_stopped"]


def serve_until_stopped(duration_s: float | None) -> None:
    """Wait until Ctrl-C, SIGTERM or ``duration_s`` seconds (None: no limit): how a
    serving command (``cell``, ``router``) runs; SIGTERM's previous handler comes back
    afterwards."""
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with contextlib.suppress(KeyboardInterrupt):
            stop.wait(duration_s)
    finally:
        signal.signal(signal.SIGTERM, previous)
