"""A registry of open long-lived resources (Zenoh sessions, CAN buses, simulators).

Every component that opens something which must be closed registers it here on open
and unregisters it on close. The test suite checks after every test that the registry
is empty, so a leaked session or bus fails the test that leaked it.

Components may also record *what* they opened with (:func:`record_opened`): an audit of
settings that outlives the resource, e.g. every Zenoh session's effective scouting and
endpoints, so that the suite can prove no session ever enabled multicast.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = ["OpenRecord", "OpenResource", "open_resources", "opened", "record_opened", "track",
           "untrack"]

logger = logging.getLogger(__name__)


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


@dataclass(frozen=True)
class OpenRecord:
    """One resource as it was opened: kind, description and the settings it used."""

    kind: str
    description: str
    settings: Mapping[str, Any]


_opened: list[OpenRecord] = []


def record_opened(kind: str, description: str, settings: Mapping[str, Any]) -> None:
    """Append to the audit of opened resources (kept until the process ends)."""
    record = OpenRecord(kind, description, MappingProxyType(dict(settings)))
    with _lock:
        _opened.append(record)


def opened(kind: str | None = None) -> list[OpenRecord]:
    """The audit so far, oldest first (of one ``kind`` if given)."""
    with _lock:
        return [r for r in _opened if kind is None or r.kind == kind]
