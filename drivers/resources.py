"""A registry of open long-lived resources (Zenoh sessions, CAN buses, simulators).

Every component that opens something which must be closed registers it here on open
and unregisters it on close. The test suite checks after every test that the registry
is empty, so a leaked session or bus fails the test that leaked it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

__all__ = ["OpenResource", "open_resources", "track", "untrack"]


@dataclass(frozen=True)
class OpenResource:
    """One open resource: what kind it is and a human-readable description."""

    kind: str
    description: str


_lock = threading.Lock()
_open: dict[int, OpenResource] = {}


def track(obj: object, kind: str, description: str = "") -> None:
    """Record ``obj`` as open (idempotent)."""
    with _lock:
        _open[id(obj)] = OpenResource(kind, description or repr(obj))


def untrack(obj: object) -> None:
    """Record ``obj`` as closed (idempotent)."""
    with _lock:
        _open.pop(id(obj), None)


def open_resources() -> list[OpenResource]:
    """The resources currently open, in no particular order."""
    with _lock:
        return list(_open.values())
