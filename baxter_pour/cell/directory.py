"""Cells found, not named: which cells are served, through a router or among the peers a
session reaches.

A cell is served while its controller's liveliness token ``pour/<cell>/alive/controller``
is alive (:class:`~baxter_pour.cell.service.CellController` holds it through its
session); who it is and what it is doing is its info record (``pour/<cell>/info``, a
:class:`~drivers.link.messages.CellInfo` with its ``state``).

- :func:`parse_cells` turns ``--cells`` text (``sim1,sim2``, ``sim*``, ``*``: key-expression
  style, one chunk per cell name) into a :class:`CellPattern`;
- :func:`find_cells`: the live controllers matching a pattern, each with its info record,
  sorted by name (per chunk a liveliness query and one query for every matching cell's
  info, all at once); :func:`live_cells`: their names only (the tokens);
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

from baxter_pour.cell.client import CONTROLLER_NODE, describe_cell, wait_for_queryable
from baxter_pour.errors import CellError, CommandError
from drivers.link import KeyNameError, LinkError, MessageError, keys
from drivers.link.messages import CellInfo, decode_json
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["ANY_CELL", "CellPattern", "CellWatcher", "find_cells", "live_cells", "parse_cells"]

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


def _alive_names(handlers: list[Any], pattern: CellPattern) -> set[str]:
    found: set[str] = set()
    for handler in handlers:
        for reply in handler:
            if reply.ok is None:
                continue
            name = _cell_of_token(str(reply.ok.key_expr))
            if name is not None and pattern.matches(name):
                found.add(name)
    return found


def live_cells(session: LinkSession, pattern: CellPattern | str | None = None, *,
               timeout_s: float = 1.0) -> list[str]:
    """The names of the cells matching ``pattern`` (None: every cell) whose controller's
    token is alive among what ``session`` reaches, sorted (one liveliness query per
    chunk, no info queries; see :func:`find_cells` for what it may miss)."""
    pat = _pattern(pattern)
    # Every chunk's query goes out before any is read: they run at once.
    handlers = [session.raw.liveliness().get(key, timeout=timeout_s)
                for key in pat.alive_keys()]
    return sorted(_alive_names(handlers, pat))


def _infos(handlers: list[Any], pattern: CellPattern) -> dict[str, CellInfo]:
    """The info records among the replies of the chunks' info queries, by cell (a reply
    that does not decode, or names another cell than its key, is logged and dropped)."""
    infos: dict[str, CellInfo] = {}
    for handler in handlers:
        for reply in handler:
            if reply.ok is None:
                err = reply.err
                log.warning("a cell's info query failed: %s",
                            err.payload.to_string() if err is not None else "?")
                continue
            key = str(reply.ok.key_expr)
            try:
                name = keys.cell_of_info(key)
                info = decode_json(bytes(reply.ok.payload.to_bytes()), CellInfo)
            except (KeyNameError, MessageError) as exc:
                log.warning("%s: not a cell's info record: %s (left out)", key, exc)
                continue
            if info.name != name:
                log.error("%s answered as cell %r (%s) (left out)", key, info.name,
                          info.summary())
                continue
            if pattern.matches(name):
                infos[name] = info
    return infos


def find_cells(session: LinkSession, pattern: CellPattern | str | None = None, *,
               timeout_s: float = 1.0) -> list[CellInfo]:
    """The live controllers matching ``pattern`` (None: every cell), each with its info
    record (``state`` included), sorted by name.

    Per chunk of the pattern, all at once: a liveliness query for the controllers'
    tokens and one query for every matching cell's info (``pour/<chunk>/info``; each
    controller replies under its own key). A cell that serves its info is live. A cell
    whose token is alive but whose info is not among the replies (it is starting: the
    token comes with its session, the info queryable with its controller) is waited for
    (:func:`~baxter_pour.cell.client.wait_for_queryable`) and asked
    (:func:`~baxter_pour.cell.client.describe_cell`), those cells at once.
    ``timeout_s`` bounds each of these steps: a cell whose info is not served or does not
    answer in time, answers with an error or as another cell is left out, with a log line
    saying why.

    Why both queries: in client mode, behind a router, a liveliness query from a session
    that also holds a liveliness subscriber (a :class:`CellWatcher`) sometimes misses
    tokens for a few ms after another token came or went (zenoh 1.10; seen 5-7 times in
    300 queries here, the plain queries never), so the info replies make up for it."""
    pat = _pattern(pattern)
    alive_handlers = [session.raw.liveliness().get(key, timeout=timeout_s)
                      for key in pat.alive_keys()]
    info_handlers = [session.raw.get(keys.cell_info_pattern(chunk), timeout=timeout_s,
                                     consolidation=zenoh.ConsolidationMode.NONE)
                     for chunk in pat.chunks]
    alive = _alive_names(alive_handlers, pat)
    infos = _infos(info_handlers, pat)
    starting = sorted(alive - infos.keys())

    def describe(name: str) -> CellInfo | None:
        # A controller's token comes with its session, its info queryable a moment later
        # (when the controller starts): a cell found starting is waited for, not missed.
        if not wait_for_queryable(session, keys.cell_info(name), timeout_s):
            log.warning("cell %s is alive but nothing served %s within %.1f s (left out)",
                        name, keys.cell_info(name), timeout_s)
            return None
        try:
            return describe_cell(session, name, timeout_s=timeout_s)
        except (LinkError, CellError) as exc:
            log.warning("cell %s is alive but its info did not answer: %s (left out)",
                        name, exc)
            return None

    if len(starting) == 1:
        late = [describe(starting[0])]
    elif starting:
        with ThreadPoolExecutor(max_workers=min(len(starting), MAX_PARALLEL_INFO_QUERIES),
                                thread_name_prefix="find-cells") as pool:
            late = list(pool.map(describe, starting))
    else:
        late = []
    for info in late:
        if info is not None:
            infos[info.name] = info
    found = [infos[name] for name in sorted(infos)]
    log.debug("found %d cell(s) matching %s: %s", len(found), pat,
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
