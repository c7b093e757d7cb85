"""Cells found, not named: which cells are served, through a router or among the peers a
session reaches.

A cell is served while its controller's liveliness token ``pour/<cell>/alive/controller``
is alive (:class:`~baxter_pour.cell.service.CellController` holds it through its
session); who it is and what it is doing is its info record (``pour/<cell>/info``, a
:class:`~drivers.link.messages.CellInfo` with its ``state``).

- :func:`parse_cells` turns ``--cells`` text (``sim1,sim2``, ``sim*``, ``*``: key-expression
  style, one chunk per cell name) into a :class:`CellPattern`;
- :func:`find_cells`: the live controllers matching a pattern, each with its info record,
  sorted by name (one liveliness query, then the info queries at once);
- :class:`CellWatcher`: ``on_join(name)`` for every matching cell alive at the start and
  every one that appears, ``on_leave(name)`` when its token goes (a liveliness subscriber
  with history; the callbacks run on Zenoh's thread and must be cheap).

Matching is Zenoh's own: a name matches when ``pour/<name>`` intersects ``pour/<chunk>``
(:func:`~drivers.link.keys.cell_pattern` spells the chunk).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Self

import zenoh

from baxter_pour.cell.client import CONTROLLER_NODE, describe_cell
from baxter_pour.errors import CellError, CommandError
from drivers.link import KeyNameError, LinkError, keys
from drivers.link.messages import CellInfo
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["ANY_CELL", "CellPattern", "CellWatcher", "find_cells", "parse_cells"]

#: The pattern of every cell.
ANY_CELL = "*"
#: At most this many info queries run at once (:func:`find_cells`).
MAX_PARALLEL_INFO_QUERIES = 16


@dataclass(frozen=True)
class CellPattern:
    """Which cells: ``text`` as given (``sim1,sim2``, ``sim*``), ``chunks`` its
    comma-separated parts (each a name, ``*`` or a name with ``*``; duplicates dropped).
    Build it with :func:`parse_cells` (which checks every chunk)."""

    text: str
    chunks: tuple[str, ...]
    _roots: tuple[zenoh.KeyExpr, ...] = field(init=False, repr=False, compare=False,
                                              default=())

    def __post_init__(self) -> None:
        if not self.chunks:
            raise CommandError(f"cell pattern {self.text!r} names no cell")
        try:
            roots = tuple(zenoh.KeyExpr(keys.cell_pattern_root(c)) for c in self.chunks)
        except (KeyNameError, zenoh.ZError) as exc:
            raise CommandError(f"cell pattern {self.text!r}: {exc}") from None
        object.__setattr__(self, "_roots", roots)

    def matches(self, name: str) -> bool:
        """Whether cell ``name`` is one of the pattern's (False for a string that is not a
        cell name)."""
        try:
            key = zenoh.KeyExpr(keys.cell_root(name))
        except (KeyNameError, zenoh.ZError):
            return False
        return any(root.intersects(key) for root in self._roots)

    def alive_keys(self) -> tuple[str, ...]:
        """The key expressions of the matching controllers' liveliness tokens
        (``pour/<chunk>/alive/controller``, one per chunk)."""
        return tuple(keys.controller_alive_pattern(c, CONTROLLER_NODE) for c in self.chunks)

    @property
    def is_any(self) -> bool:
        """Whether the pattern matches every cell."""
        return ANY_CELL in self.chunks

    def __str__(self) -> str:
        return self.text


def parse_cells(text: str) -> CellPattern:
    """``--cells`` text → :class:`CellPattern`: comma-separated chunks, each a cell name,
    ``*`` (any cell) or a name with ``*`` inside (``sim*``); spaces around the commas are
    ignored. :class:`~baxter_pour.errors.CommandError` (exit 2) naming the text and the
    bad chunk for an empty text, an empty chunk or a chunk that is not a pattern."""
    if not isinstance(text, str) or not text.strip():
        raise CommandError(f"cell pattern {text!r} is empty: give cell names or globs, "
                           "e.g. --cells sim1,sim2 or --cells 'sim*'")
    chunks: list[str] = []
    for raw in text.split(","):
        chunk = raw.strip()
        if not chunk:
            raise CommandError(f"cell pattern {text!r} has an empty part (two commas, or one "
                               "at an end)")
        try:
            keys.cell_pattern(chunk)
        except KeyNameError as exc:
            raise CommandError(f"cell pattern {text!r}: {exc}") from None
        if chunk not in chunks:
            chunks.append(chunk)
    return CellPattern(text=text, chunks=tuple(chunks))


def _pattern(pattern: CellPattern | str | None) -> CellPattern:
    if pattern is None:
        return parse_cells(ANY_CELL)
    if isinstance(pattern, CellPattern):
        return pattern
    return parse_cells(pattern)


def _cell_of_token(key: str) -> str | None:
    """The cell of a controller's token key (None: not one)."""
    try:
        if keys.node_of_alive(key) != CONTROLLER_NODE:
            return None
        return keys.cell_of_alive(key)
    except KeyNameError:
        return None


def live_cells(session: LinkSession, pattern: CellPattern | str | None = None, *,
               timeout_s: float = 1.0) -> list[str]:
    """The names of the cells matching ``pattern`` (None: every cell) whose controller is
    alive among what ``session`` reaches, sorted (no info queries)."""
    pat = _pattern(pattern)
    # Every chunk's query goes out before any is read: they run at once.
    handlers = [session.raw.liveliness().get(key, timeout=timeout_s)
                for key in pat.alive_keys()]
    found: set[str] = set()
    for handler in handlers:
        for reply in handler:
            if reply.ok is None:
                continue
            name = _cell_of_token(str(reply.ok.key_expr))
            if name is not None and pat.matches(name):
                found.add(name)
    return sorted(found)


def find_cells(session: LinkSession, pattern: CellPattern | str | None = None, *,
               timeout_s: float = 1.0) -> list[CellInfo]:
    """The live controllers matching ``pattern`` (None: every cell), each with its info
    record (:func:`~baxter_pour.cell.client.describe_cell`), sorted by name.

    ``timeout_s`` bounds the liveliness query and then each info query (they run at
    once): a cell whose info does not answer in time, answers with an error or as another
    cell is left out, with a log line saying why."""
    names = live_cells(session, pattern, timeout_s=timeout_s)
    if not names:
        return []

    def describe(name: str) -> CellInfo | None:
        try:
            return describe_cell(session, name, timeout_s=timeout_s)
        except (LinkError, CellError) as exc:
            log.warning("cell %s is alive but its info did not answer: %s (left out)",
                        name, exc)
            return None

    if len(names) == 1:
        infos = [describe(names[0])]
    else:
        with ThreadPoolExecutor(max_workers=min(len(names), MAX_PARALLEL_INFO_QUERIES),
                                thread_name_prefix="find-cells") as pool:
            infos = list(pool.map(describe, names))
    found = [info for info in infos if info is not None]
    log.debug("found %d cell(s) matching %s: %s", len(found), pattern or ANY_CELL,
              ", ".join(i.name for i in found) or "none")
    return found


class CellWatcher:
    """Follow the live cells matching ``pattern`` through ``session``: ``on_join(name)``
    for every matching cell alive when it starts and every one that appears later,
    ``on_leave(name)`` when its controller's token goes (the cell closed, died or is cut
    off). Each cell joins once until it leaves (a pattern whose chunks overlap reports it
    once). Both callbacks run on Zenoh's thread, one at a time: keep them cheap (set an
    event, put on a queue), never block on the link.

    A context manager (or :meth:`start`/:meth:`close`): one liveliness subscriber with
    history per chunk of the pattern, undeclared on close; no thread of its own. The
    history arrives asynchronously: :meth:`alive` right after :meth:`start` may not have
    every cell yet (wait on ``on_join``)."""

    def __init__(self, session: LinkSession, pattern: CellPattern | str | None = None,
                 on_join: Callable[[str], Any] | None = None,
                 on_leave: Callable[[str], Any] | None = None) -> None:
        self.session = session
        self.pattern = _pattern(pattern)
        self._on_join = on_join
        self._on_leave = on_leave
        # Reentrant: a callback may ask alive(); the callbacks run under it, in order.
        self._lock = threading.RLock()
        self._alive: set[str] = set()
        self._subscribers: list[zenoh.Subscriber] = []

    def alive(self) -> frozenset[str]:
        """The matching cells alive now (as far as the samples have arrived)."""
        with self._lock:
            return frozenset(self._alive)

    def _sample(self, key: str, alive: bool) -> None:
        name = _cell_of_token(key)
        if name is None or not self.pattern.matches(name):
            return
        with self._lock:
            if alive == (name in self._alive):
                return
            if alive:
                self._alive.add(name)
                log.info("cell %s joined (%s)", name, self.pattern)
                callback = self._on_join
            else:
                self._alive.discard(name)
                log.info("cell %s left (%s)", name, self.pattern)
                callback = self._on_leave
            if callback is not None:
                try:
                    callback(name)
                except Exception:  # a callback's bug must not stop the others
                    log.exception("cell watcher %s: callback for %s failed", self.pattern,
                                  name)

    def start(self) -> Self:
        if self._subscribers:
            return self
        try:
            for key in self.pattern.alive_keys():
                self._subscribers.append(
                    self.session.watch_liveliness(key, self._sample, history=True))
        except BaseException:
            self.close()
            raise
        log.debug("watching cells %s on %s", self.pattern, ", ".join(self.pattern.alive_keys()))
        return self

    def close(self) -> None:
        subscribers, self._subscribers = self._subscribers, []
        if self.session.is_open:
            for sub in subscribers:
                with contextlib.suppress(zenoh.ZError):
                    self.session.undeclare(sub)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
