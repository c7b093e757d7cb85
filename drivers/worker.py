"""A named background loop with a stop event: the one way drivers run a thread.

Constructing a :class:`Worker` starts nothing; :meth:`Worker.start` does, and
:meth:`Worker.stop` sets the event and joins. The loop reads :attr:`Worker.stop_event`
(``while not stop.is_set(): ...; stop.wait(dt)``), so a stop interrupts its waits.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

__all__ = ["Worker"]

logger = logging.getLogger(__name__)


class Worker:
    """Runs ``target`` on a daemon thread named ``name`` until :meth:`stop`."""

    def __init__(self, name: str, target: Callable[[], None]) -> None:
        self.name = name
        self._target = target
        self.stop_event = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        """Started and not yet stopped."""
        return self._thread is not None

    def start(self) -> None:
        self.stop_event.clear()
        self._thread = threading.Thread(target=self._target, name=self.name, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the loop to end and wait for it (at most ``timeout_s``)."""
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None
