"""Pours dispatched across the live cells that match a pattern (:class:`CellPool`).

A pool is a :class:`~baxter_pour.campaign.runner.TrialRunner` over many cells: the
controllers whose liveliness tokens match its pattern (``sim1,sim2`` or ``sim*``; found
through the router or the peers the session reaches, :mod:`baxter_pour.cell.directory`)
and whose info record says the pool's library digest (the first admitted cell's: every
pour of a pool joins one library, :func:`~baxter_pour.store.cell_digests`). A cell of
another digest, or one ``admit`` refuses (a real robot without ``--real``), is warned of
once and never used.

:meth:`CellPool.lease` hands one live, idle cell to one pour (a
:class:`~baxter_pour.campaign.runner.LinkRunner` of it), blocking while there is none and
saying every ``say_every_s`` what it waits for; many threads lease at once (the
protocols' tasks, :mod:`baxter_pour.campaign.dispatch`), each gets another cell. A cell
joins when its token appears and leaves when its token goes; a cell whose pour got no
result is dropped (:meth:`CellPool.cell_failed`) and its pour poured again elsewhere by
:func:`~baxter_pour.campaign.runner.recorded_trial`. Every lease is a
:class:`DispatchRecord` in :attr:`CellPool.dispatch` (the dispatch overhead of ``bench
campaign``).

Liveliness runs on Zenoh's threads (the watcher's callbacks only note the change and wake
the waiters); every query (a joining cell's info, a busy cell's state) is asked by a
leasing thread, outside the pool's lock: the pool has no thread of its own.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import msgspec

from baxter_pour.campaign.runner import LinkRunner, Options
from baxter_pour.cell import describe_cell
from baxter_pour.cell.directory import CellPattern, CellWatcher, parse_cells
from baxter_pour.errors import CampaignError, CellError, CommandError
from baxter_pour.progress import note
from baxter_pour.store import cell_digests
from baxter_pour.trial import TrialOutcome
from drivers.link.errors import LinkError, SessionError
from drivers.link.messages import CellInfo, TrialRequest, TrialResult
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["CellPool", "DispatchRecord"]

#: How often a waiting lease says what it waits for, seconds.
SAY_EVERY_S = 10.0
#: How often a waiting lease re-asks the state of a live cell that was not idle, seconds.
POLL_S = 1.0
#: How long a cell whose pour got no result may take to drop its token before the pool
#: calls it alive but unanswering, seconds (Zenoh finalises the query of a vanished
#: queryable and drops its token within milliseconds on loopback, through a router too).
LEAVE_GRACE_S = 1.0
#: The error kinds of a cell's reply that refuses a trial it never started (see
#: :mod:`baxter_pour.cell.service`): the cell stays in the pool.
_REFUSALS = ("CellBusy", "RequestRefused")
#: How long a joining cell's info query may take, seconds.
INFO_TIMEOUT_S = 5.0


@dataclasses.dataclass
class DispatchRecord:
    """One lease of a cell for one pour, wall clock (``time.time_ns``; ``started_ns`` is
    the cell's own: its result's ``started_wall_ns``); 0: did not happen (no request, no
    result)."""

    cell: str
    trial_id: str = ""
    leased_ns: int = 0
    requested_ns: int = 0
    started_ns: int = 0
    result_ns: int = 0
    released_ns: int = 0


class _CellRunner(LinkRunner):
    """A pool cell's runner: a :class:`LinkRunner` that fills the dispatch record of its
    current lease."""

    record: DispatchRecord | None = None

    def _request(self, req: TrialRequest) -> TrialResult:
        record = self.record
        if record is not None:
            record.trial_id = req.trial_id
            record.requested_ns = time.time_ns()
        result = super()._request(req)
        if record is not None:
            record.result_ns = time.time_ns()
            record.started_ns = result.started_wall_ns
        return result


@dataclasses.dataclass
class _Member:
    """A live cell of the pool's pattern, as the pool knows it."""

    name: str
    #: "joined" (its info not asked yet), "asking", "admitted", "refused", "failed" (a
    #: pour of it got no result: unusable until its token goes and comes back).
    status: str = "joined"
    info: CellInfo | None = None
    runner: _CellRunner | None = None
    #: Its last known state (CellInfo.state), "" before its info answered.
    state: str = ""
    leased: bool = False
    checking: bool = False
    checked_at: float = 0.0  # monotonic time of its last info
    released_at: float = 0.0  # monotonic time its last lease ended
    retry_at: float = 0.0  # an unanswered info: when to ask again


class CellPool:
    """Pours on the live, idle cells matching ``pattern``, through ``session``.

    ``admit(info)``: called once per cell before it is used (e.g. say who it is, refuse a
    real robot: any :class:`~baxter_pour.errors.CommandError`, ``CampaignError`` or
    ``CellError`` it raises refuses the cell, warned once); ``trial_timeout_s``: a pour's
    result timeout; ``say``: where a waiting lease says what it waits for (every
    ``say_every_s``; also logged); ``poll_s``: how often it re-asks a busy cell's state.

    ``with CellPool(session, "sim*") as pool: ...`` (or :meth:`start` / :meth:`close`)."""

    def __init__(self, session: LinkSession, pattern: CellPattern | str, *,
                 admit: Callable[[CellInfo], object] | None = None,
                 trial_timeout_s: float = 300.0, say: Callable[[str], None] = note,
                 say_every_s: float = SAY_EVERY_S, poll_s: float = POLL_S,
                 leave_grace_s: float = LEAVE_GRACE_S) -> None:
        self.session = session
        self.pattern = pattern if isinstance(pattern, CellPattern) else parse_cells(pattern)
        self.cell = self.pattern.text
        self.admit = admit
        self.trial_timeout_s = trial_timeout_s
        self.say = say
        self.say_every_s = say_every_s
        self.poll_s = poll_s
        self.leave_grace_s = leave_grace_s
        #: Every lease so far, in the order they ended.
        self.dispatch: list[DispatchRecord] = []
        #: The cells seen and not used, with why (another library digest, or ``admit``
        #: refused them).
        self.refused: dict[str, str] = {}
        # A plain lock: a waiting lease releases it around its queries (one level).
        self._cv = threading.Condition(threading.Lock())
        self._members: dict[str, _Member] = {}
        self._first: CellInfo | None = None
        self._digest: str | None = None
        self._warned: set[tuple[str, str]] = set()
        self._left: set[str] = set()  # cells whose token went while the pool ran
        self._said_at = 0.0
        self._closed = False
        self._watcher: CellWatcher | None = None

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> CellPool:
        if self._watcher is None:
            self._closed = False
            self._said_at = time.monotonic()
            self._watcher = CellWatcher(self.session, self.pattern, on_join=self._on_join,
                                        on_leave=self._on_leave)
            self._watcher.start()
        return self

    def close(self) -> None:
        watcher, self._watcher = self._watcher, None
        if watcher is not None:
            watcher.close()
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def __enter__(self) -> CellPool:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- membership (on Zenoh's thread: note and wake, nothing else) ---------------------
    def _on_join(self, name: str) -> None:
        with self._cv:
            if name not in self._members:
                self._members[name] = _Member(name)
                log.info("cell pool %s: cell %s joined", self.cell, name)
            self._cv.notify_all()

    def _on_leave(self, name: str) -> None:
        with self._cv:
            member = self._members.pop(name, None)
            self._left.add(name)
            if member is not None:
                log.info("cell pool %s: cell %s left%s", self.cell, name,
                         " mid-trial" if member.leased else "")
            self._cv.notify_all()

    # -- the TrialRunner protocol --------------------------------------------------------
    @property
    def concurrency(self) -> int:
        """How many pours the pool can run at once now: its usable live cells (admitted,
        or joined and not asked yet), at least 1."""
        with self._cv:
            n = sum(1 for m in self._members.values()
                    if m.status in ("admitted", "joined", "asking"))
        return max(1, n)

    @property
    def info(self) -> CellInfo:
        """The first admitted cell's identity (waits for one, as :meth:`lease` does)."""
        with self._cv:
            while self._first is None:
                self._step(lambda: self._first is not None)
            return self._first

    def describe(self) -> dict[str, Any]:
        """The first admitted cell's info record as JSON values: every cell of the pool
        has its library digest."""
        return dict(msgspec.to_builtins(self.info))

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: Options) -> TrialOutcome:
        """One pour on a leased cell (what :func:`recorded_trial` does per pour, without
        the store)."""
        with self.lease() as runner:
            return runner.run(trial_id, params, target_g, options)

    @contextlib.contextmanager
    def lease(self) -> Iterator[LinkRunner]:
        """A live, idle cell of the pool's library digest for one pour (blocks while there
        is none); released (idle again for the pool) when the block ends."""
        member = self._acquire()
        runner = member.runner
        assert runner is not None
        record = DispatchRecord(cell=member.name, leased_ns=time.time_ns())
        runner.record = record
        try:
            yield runner
        finally:
            runner.record = None
            record.released_ns = time.time_ns()
            with self._cv:
                self.dispatch.append(record)
                member.leased = False
                member.released_at = time.monotonic()
                if member.status == "admitted":
                    # Its pour is done. A simulated cell takes the next one at once (a
                    # request that arrives while it still finishes this one waits in its
                    # queue); a real one prepares the next pour (home, the operator):
                    # asked again before it is used, so that an idle cell goes first.
                    simulated = member.info is not None and member.info.simulated
                    member.state = "idle" if simulated else "released"
                    member.checked_at = 0.0
                self._cv.notify_all()

    def cell_failed(self, name: str, error: BaseException) -> str:
        """A pour on cell ``name`` got no result (``error``); what happened, for the row's
        reason: the cell ``"left mid-trial"`` (its token went within ``leave_grace_s``),
        ``"refused it"`` (it answered that it is busy or closing: another client's, used
        again once idle) or ``"is alive but gave no result"`` (dropped: never leased
        again until its token goes and comes back)."""
        refused = any(kind in str(error) for kind in _REFUSALS)
        deadline = time.monotonic() + self.leave_grace_s
        with self._cv:
            member = self._members.get(name)
            if member is not None:
                if refused:
                    member.state, member.checked_at = "busy", time.monotonic()
                else:
                    member.status = "failed"
                self._cv.notify_all()
            while not refused and name in self._members:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cv.wait(remaining)
            left = name in self._left and name not in self._members
        if left:
            log.warning("cell pool %s: cell %s left mid-trial (%s); its pour is poured "
                        "again on another cell", self.cell, name, error)
            return "left mid-trial"
        if refused:
            log.warning("cell pool %s: cell %s refused a pour (%s); it is poured on the "
                        "next idle cell", self.cell, name, error)
            return "refused it"
        log.error("cell pool %s: cell %s is alive but gave no result (%s): not used "
                  "again until it restarts; its pour is poured again on another cell",
                  self.cell, name, error)
        return "is alive but gave no result"

    # -- leasing -------------------------------------------------------------------------
    def _acquire(self) -> _Member:
        with self._cv:
            while True:
                idle = [m for m in self._members.values()
                        if m.status == "admitted" and not m.leased and m.state == "idle"]
                if idle:  # the one idle longest: work spreads over the cells
                    m = min(idle, key=lambda m: m.released_at)
                    m.leased = True
                    return m
                self._step(None)

    def _step(self, done: Callable[[], bool] | None) -> None:
        """One step of a wait (holding the lock, which it releases around any query):
        ask a joined cell's info, or re-ask a busy cell's state, or wait for a change;
        say what it waits for every ``say_every_s``."""
        if self._closed:
            raise CampaignError(f"cell pool {self.cell} is closed")
        now = time.monotonic()
        joined = next((m for m in self._members.values()
                       if m.status == "joined" and m.retry_at <= now), None)
        if joined is not None:
            self._ask(joined)
            return
        stale = next((m for m in self._members.values()
                      if m.status == "admitted" and not m.leased and not m.checking
                      and m.state != "idle" and now - m.checked_at >= self.poll_s), None)
        if stale is not None:
            self._recheck(stale)
            return
        if done is not None and done():
            return
        if now - self._said_at >= self.say_every_s:
            self._said_at = now
            message = self._waiting_message()
            members = list(self._members.values())
            if members and all(m.status == "admitted" and m.leased for m in members):
                # Every cell pours for this campaign: more work than cells, as it should
                # be, not something to warn the operator about.
                log.debug("%s", message)
            else:
                log.warning("%s", message)
                self.say(message)
        wakes = [self._said_at + self.say_every_s]
        wakes += [m.retry_at for m in self._members.values() if m.status == "joined"]
        wakes += [m.checked_at + self.poll_s for m in self._members.values()
                  if m.status == "admitted" and not m.leased and m.state != "idle"]
        self._cv.wait(max(min(wakes) - now, 0.01))

    def _ask(self, member: _Member) -> None:
        """Ask a joined cell's info (outside the lock) and admit or refuse it."""
        member.status = "asking"
        name = member.name
        self._cv.release()
        try:
            try:
                info: CellInfo | None = describe_cell(self.session, name,
                                                      timeout_s=INFO_TIMEOUT_S)
                problem = ""
            except (SessionError, CellError, LinkError) as exc:
                info, problem = None, str(exc)
        finally:
            self._cv.acquire()
        if self._members.get(name) is not member:  # it left meanwhile
            return
        if info is None:
            member.status = "joined"
            member.retry_at = time.monotonic() + self.poll_s
            self._warn_once(name, "info", f"cell pool {self.cell}: cell {name} is alive "
                            f"but its info does not answer ({problem}); asked again "
                            "while the pool waits")
            return
        _, digest = cell_digests(dict(msgspec.to_builtins(info)))
        if self._first is not None and digest != self._digest:
            member.status = "refused"
            self._refuse(name, "digest", f"cell pool {self.cell}: cell {name} is not "
                            f"used: its library digest {str(digest)[:8]}… (geometry "
                            f"{info.geometry_digest[:8]}…) is not the pool's "
                            f"{str(self._digest)[:8]}… (cell {self._first.name}, geometry "
                            f"{self._first.geometry_digest[:8]}…): one library per pool")
            return
        if self.admit is not None:
            self._cv.release()
            try:
                try:
                    self.admit(info)
                    refusal = ""
                except (CommandError, CampaignError, CellError) as exc:
                    refusal = str(exc)
            finally:
                self._cv.acquire()
            if refusal:
                member.status = "refused"
                self._refuse(name, "admit", f"cell pool {self.cell}: cell {name} is "
                                f"not used: {refusal}")
                return
            if self._members.get(name) is not member:
                return
            if self._first is not None and digest != self._digest:  # admitted meanwhile
                member.status = "joined"
                return
        if self._first is None:
            self._digest, self._first = digest, info
        member.info = info
        member.state = info.state
        member.checked_at = time.monotonic()
        member.runner = _CellRunner(self.session, name, timeout_s=self.trial_timeout_s)
        member.runner._info = info
        member.status = "admitted"
        log.info("cell pool %s: cell %s admitted (%s, %s)", self.cell, name,
                 info.summary(), info.state)
        self._cv.notify_all()

    def _recheck(self, member: _Member) -> None:
        """Re-ask the state of an admitted cell that was not idle (outside the lock)."""
        member.checking = True
        self._cv.release()
        try:
            try:
                state = describe_cell(self.session, member.name,
                                      timeout_s=INFO_TIMEOUT_S).state
            except (SessionError, CellError, LinkError) as exc:
                log.info("cell pool %s: cell %s: state not known (%s)", self.cell,
                         member.name, exc)
                state = member.state
        finally:
            self._cv.acquire()
        member.checking = False
        member.checked_at = time.monotonic()
        member.state = state
        self._cv.notify_all()

    def _refuse(self, name: str, what: str, message: str) -> None:
        self.refused[name] = message
        self._warn_once(name, what, message)

    def _warn_once(self, name: str, what: str, message: str) -> None:
        if (name, what) not in self._warned:
            self._warned.add((name, what))
            log.warning("%s", message)

    def _waiting_message(self) -> str:
        geometry = (f" (geometry {self._first.geometry_digest[:8]}…)"
                    if self._first is not None else "")
        head = f"waiting for a live idle cell matching {self.cell!r}{geometry}: "
        members = list(self._members.values())
        usable = [m for m in members if m.status == "admitted"]
        if not usable:
            config = self.session.config
            if config.mode == "client":  # through a router
                via = " ".join(f"--router {e}" for e in config.connect) or "--router ENDPOINT"
            else:  # peers: a cell this campaign connects to
                via = ("--listen ENDPOINT (one of this campaign's --connect: "
                       f"{', '.join(config.connect)})" if config.connect
                       else "--connect ENDPOINT (one this campaign listens on: "
                       f"{', '.join(config.listen)})")
            refused = [m.name for m in members if m.status in ("refused", "failed")]
            asking = [m.name for m in members if m.status in ("joined", "asking")]
            why = ("none alive" if not members else
                   ", ".join(filter(None, [
                       f"not usable: {', '.join(refused)}" if refused else "",
                       f"not answering yet: {', '.join(asking)}" if asking else ""])))
            return (f"{head}{why}; start one with `baxter-pour cell --sim --cell NAME "
                    f"{via}`")
        mine = sum(1 for m in usable if m.leased)
        return (f"{head}{len(usable)} alive, all busy ({mine} pouring for this campaign; "
                "the others: " + (", ".join(f"{m.name} {m.state}" for m in usable
                                            if not m.leased) or "none") + ")")
