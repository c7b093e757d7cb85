"""The cell service: a cell's trials on ``pour/<cell>/trial``, its identity on
``pour/<cell>/info``.

:class:`CellController` runs one trial at a time on a worker thread (never on a Zenoh
callback thread), answers each query with the result, records every trial it runs in an
optional :class:`~baxter_pour.store.TrialStore` (``started`` before anything moves, role
``served``, no campaign: the request's options are the client's bookkeeping, never the
cell's), answers ``pour/<cell>/info`` with the cell's
:class:`~drivers.link.messages.CellInfo` (:func:`cell_info`), and holds the liveliness
token ``pour/<cell>/alive/controller`` through its session. ``pour/<cell>/home`` moves the
arm home (:meth:`~baxter_pour.cell.interface.Cell.home`), queued as a job on the same
worker, so never beside a trial; its reply is a :class:`~drivers.link.messages.HomeReply`.

The service is bounded. On the Zenoh callback, before anything waits: a request over
``max_request_bytes`` (default :data:`MAX_REQUEST_BYTES`) is refused before it is decoded;
one that does not decode or validate (see :class:`~drivers.link.messages.TrialRequest`'s
field limits), whose ``deadline_ns`` has passed, or whose ``trial_id`` is already waiting
is answered at once; so is one that arrives while the cell prepares the next pour or waits
for the operator (:class:`CellPreparing`, saying what to do: the client waits, not times
out); beyond ``max_waiting`` (default :data:`MAX_WAITING`) trials waiting
behind the running one, the reply is "busy". A trial whose deadline passes while it waits
is never started (result status ``expired``): the deadline is also how a client that went
away is dropped. Every query is finalised (an explicit ``drop``) on every path, and errors
are kept as short records (:class:`ServiceError`) in a ring of the newest
:data:`ERROR_RING` — never the exception, its traceback or the payload.

Recordings: with a ``recording`` config, each trial the cell runs is recorded into
``<directory>/<trial_id>.mcap`` (:func:`~baxter_pour.cell.recordings.recording_path`) by a
:class:`~baxter_pour.recording.writer.TrialRecorder` given to the cell as the trial's
observer; the result's ``recording`` (and the cell's store row) is that path. The cell's
info advertises the directory (``details["recordings"]``) so that a client can record the
expected path before its request goes out. A recorder that cannot open (an unwritable
directory, a full disk) never stops the pour: it is logged and the trial runs unrecorded
(``recording`` None).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import msgspec
import zenoh

from baxter_pour import __version__
from baxter_pour.cell.interface import Cell, noise_seed_option
from baxter_pour.cell.recordings import DEFAULT_DIRECTORY, recording_path, recordings_beside
from baxter_pour.errors import CellError, RecordingError
from baxter_pour.recording.process import WriterProcess
from baxter_pour.recording.writer import RecordingConfig, TrialRecorder
from baxter_pour.store import RECORDING_EXTRA, TrialStore
from baxter_pour.trial import TrialOutcome
from drivers import resources
from drivers.link import MessageError, keys
from drivers.link.messages import (
    CellInfo,
    HomeReply,
    TrialRequest,
    TrialResult,
    decode_json,
    encode_json,
)
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["ERROR_RING", "MAX_REQUEST_BYTES", "MAX_WAITING", "RECORDINGS_DETAIL",
           "SERVED_ROLE", "CellBusy",
           "CellController", "CellPreparing", "RequestRefused", "ServiceError", "cell_info",
           "config_digest"]

#: Default limit of a trial request's payload, bytes (checked before it is decoded).
MAX_REQUEST_BYTES = 64 * 1024
#: Default number of trials that may wait behind the running one (beyond: "busy").
MAX_WAITING = 1
#: How many :class:`ServiceError` records a controller keeps (the newest).
ERROR_RING = 64
#: An error record's message is cut to this many characters.
ERROR_MESSAGE_MAX_CHARS = 200
#: The role the cell's store records the trials it served under.
SERVED_ROLE = "served"
#: The key of a cell info's ``details`` naming its recordings directory (on its host).
RECORDINGS_DETAIL = "recordings"


class RequestRefused(CellError):
    """A trial request the service answers without running it (too large, malformed,
    a duplicate ``trial_id``, the cell closing)."""


class CellBusy(RequestRefused):
    """A trial request refused because ``max_waiting`` trials already wait."""


class CellPreparing(RequestRefused):
    """A trial request refused at once because the cell is preparing the next pour
    (moving home) or waiting for the operator (:meth:`~baxter_pour.cell.interface.Cell.
    busy` says which and what to do): not a timeout; the client waits on
    ``pour/<cell>/operator/status`` and asks again (:func:`~baxter_pour.cell.client.
    request_trial` does)."""


#: The id a move-home job takes in the queue (one at a time).
_HOME_JOB = "home"


@dataclass(frozen=True)
class ServiceError:
    """A short record of one request that ended in an error: the exception's type name,
    its message (at most :data:`ERROR_MESSAGE_MAX_CHARS` characters), when (wall clock)."""

    kind: str
    message: str
    time_ns: int

    @classmethod
    def of(cls, exc: BaseException) -> ServiceError:
        text = str(exc)
        if len(text) > ERROR_MESSAGE_MAX_CHARS:
            text = text[:ERROR_MESSAGE_MAX_CHARS - 1] + "…"
        return cls(type(exc).__name__, text, time.time_ns())


@dataclass(frozen=True)
class _Job:
    query: zenoh.Query
    request: TrialRequest | None
    """None: a move home (``pour/<cell>/home``)."""
    received_ns: int

    @property
    def id(self) -> str:
        return self.request.trial_id if self.request is not None else _HOME_JOB


def config_digest(cell: Cell) -> str:
    """sha256 of the cell's :meth:`~baxter_pour.cell.interface.Cell.config_record`
    (canonical JSON: sorted keys, values that are not JSON as their ``str``)."""
    text = json.dumps(cell.config_record(), sort_keys=True, separators=(",", ":"),
                      default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cell_info(cell: Cell, recordings: str | os.PathLike[str] | None = None) -> CellInfo:
    """The identity ``cell`` answers ``pour/<cell>/info`` with (served by this process);
    ``recordings``: the directory its trials are recorded in (``details`` key
    :data:`RECORDINGS_DETAIL`; None: not recorded)."""
    described = cell.describe()
    details = {k: v for k, v in described.items()
               if k not in ("name", "simulated", "geometry")}
    if recordings is not None:
        details[RECORDINGS_DETAIL] = os.fspath(recordings)
    return CellInfo(name=cell.name, simulated=bool(cell.simulated),
                    geometry_digest=cell.geometry.digest(), config_digest=config_digest(cell),
                    version=__version__, host=socket.gethostname(), pid=os.getpid(),
                    geometry=cell.geometry.to_dict(), details=details)


class CellController:
    """Serve ``cell``'s trials on ``pour/<cell>/trial`` through ``session``.

    ``store``: a :class:`~baxter_pour.store.TrialStore` recording every trial run
    (``started`` before the motion, then completed). Trials run one at a time, in arrival
    order, on the controller's worker thread; at most ``max_waiting`` wait behind the
    running one; a request's payload may have at most ``max_request_bytes`` bytes.
    ``errors``: the newest :data:`ERROR_RING` :class:`ServiceError` records;
    ``error_count``: every error since the start. ``recording``: record each trial into
    ``<recording.directory>/<trial_id>.mcap`` (None, or not ``enabled``: no recordings;
    the directory is made when the first trial starts; a ``directory`` of None: beside
    ``store``, ``<store>.recordings``, else ``./recordings``; made absolute).
    """

    def __init__(self, cell: Cell, session: LinkSession, store: TrialStore | None = None,
                 *, max_request_bytes: int = MAX_REQUEST_BYTES,
                 max_waiting: int = MAX_WAITING,
                 recording: RecordingConfig | None = None) -> None:
        if max_request_bytes <= 0:
            raise CellError(f"max_request_bytes = {max_request_bytes!r} is not positive")
        if max_waiting < 0:
            raise CellError(f"max_waiting = {max_waiting!r} is negative")
        self.cell = cell
        self.session = session
        self.store = store
        self.max_request_bytes = max_request_bytes
        self.max_waiting = max_waiting
        if recording is not None and recording.enabled and recording.directory is None:
            recording = dataclasses.replace(recording, directory=(
                recordings_beside(store.path) if store is not None else DEFAULT_DIRECTORY))
        if recording is not None and recording.enabled:
            # Absolute: the path in the results and the rows is the file's wherever they
            # are read (a relative one would be relative to where this cell runs).
            recording = dataclasses.replace(
                recording, directory=Path(recording.directory or ".").absolute())
        self.recording = recording if recording is not None and recording.enabled else None
        #: The child process writing the recordings (``recording.writer`` "process"),
        #: started with the controller.
        self._writer: WriterProcess | None = None
        self._cv = threading.Condition()
        #: Recorders of trials served (their reply not yet sent), closed after the reply.
        self._unclosed: list[tuple[TrialRecorder, str]] = []
        self._waiting: collections.deque[_Job] = collections.deque()
        self._ids: set[str] = set()  # the trials waiting or running
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._qbl: zenoh.Queryable | None = None
        self._info: zenoh.Queryable | None = None
        self._home: zenoh.Queryable | None = None
        self.served = 0
        self.expired = 0
        self.error_count = 0
        self.errors: collections.deque[ServiceError] = collections.deque(maxlen=ERROR_RING)

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._stopping = False
        if self.recording is not None and self.recording.writer == "process":
            try:
                self._writer = WriterProcess().start()
            except RecordingError as exc:  # a recording never stops a pour
                self._record(exc, logging.WARNING, "recordings written by a thread instead")
        self._thread = threading.Thread(target=self._work, name=f"cell-{self.cell.name}",
                                        daemon=True)
        resources.track(self, "cell-controller", self.cell.name)
        self._thread.start()
        self._qbl = self.session.queryable(keys.trial(self.cell.name), self._on_trial)
        self._home = self.session.queryable(keys.home(self.cell.name), self._on_home)
        # Last: a client that finds the info queryable finds the trial service too.
        self._info = self.session.queryable(keys.cell_info(self.cell.name), self._on_info)
        log.info("cell %s: serving %s and %s (requests up to %d bytes, %d waiting)",
                 self.cell.name, keys.trial(self.cell.name), keys.cell_info(self.cell.name),
                 self.max_request_bytes, self.max_waiting)
        return self

    @property
    def state(self) -> str:
        """What the cell is doing now (:data:`~drivers.link.messages.CELL_STATES`): its
        info record says it, so that a dispatcher picks idle cells."""
        with self._cv:
            if self._stopping:
                return "closing"
            if self._ids:
                return "busy"
        return "preparing" if self.cell.busy() else "idle"

    def _on_info(self, query: zenoh.Query) -> None:
        try:
            payload = encode_json(msgspec.structs.replace(
                cell_info(self.cell, self.recordings_dir), state=self.state))
        except Exception as exc:  # the client reports it; the cell goes on serving
            self._refuse(query, exc, logging.ERROR, "cannot describe itself")
        else:
            # Its own key, not the query's: a query for many cells' info (pour/sim$*/info,
            # find_cells) gets each cell's reply under that cell's key.
            with contextlib.suppress(zenoh.ZError):
                query.reply(keys.cell_info(self.cell.name), payload)
        finally:
            query.drop()

    @property
    def recordings_dir(self) -> Path | None:
        """Where this controller records its trials (None: it does not)."""
        if self.recording is None or self.recording.directory is None:
            return None
        return Path(self.recording.directory)

    def close(self) -> None:
        """Stop serving: new requests are refused at once (the cell is closing), the
        trial and home services go, the running and waiting jobs finish, then the info
        record goes last: until then it says ``closing``, so a dispatcher sends nothing
        more (:attr:`state`)."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        if self.session.is_open:
            for entity in (self._qbl, self._home):
                if entity is not None:
                    self.session.undeclare(entity)
        self._qbl = self._home = None
        if self._thread is not None:
            self.cell.interrupt()  # a wait for the operator ends: the service closes
            self._thread.join(timeout=60.0)
            self._thread = None
        if self.session.is_open and self._info is not None:
            self.session.undeclare(self._info)
        self._info = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- admission (on the Zenoh callback: O(1) checks and a bounded decode) -------------
    def _record(self, exc: BaseException, level: int, what: str) -> ServiceError:
        """Keep ``exc`` as a short record and log it. Neither keeps the exception: its
        traceback holds the query and its payload (a logging handler that keeps records,
        as pytest's does, would keep them all)."""
        record = ServiceError.of(exc)
        self.error_count += 1
        self.errors.append(record)
        log.log(level, "cell %s: %s: %s: %s", self.cell.name, what, record.kind,
                record.message)
        return record

    def _refuse(self, query: zenoh.Query, exc: BaseException, level: int,
                what: str) -> None:
        """Answer ``query`` with ``exc`` (logged, recorded); the caller drops it."""
        record = self._record(exc, level, what)
        with contextlib.suppress(zenoh.ZError):
            query.reply_err(f"cell {self.cell.name}: {record.kind}: {record.message}"
                            .encode())

    def _on_trial(self, query: zenoh.Query) -> None:
        queued = False
        try:
            queued = self._admit(query)
        except MessageError as exc:
            self._refuse(query, exc, logging.WARNING,
                         "rejected a query that is not a trial request")
        except RequestRefused as exc:
            self._refuse(query, exc, logging.WARNING, "trial request refused")
        except Exception as exc:  # answered, never left to time out
            self._refuse(query, exc, logging.ERROR, "trial request failed")
        finally:
            if not queued:
                query.drop()

    def _on_home(self, query: zenoh.Query) -> None:
        """A move home, queued as a job (after the running trial, never beside it)."""
        queued = False
        try:
            with self._cv:
                if self._stopping:
                    raise RequestRefused("move home refused: the cell is closing")
                if _HOME_JOB in self._ids:
                    raise RequestRefused("a move home is already waiting or running")
                if len(self._ids) > self.max_waiting:
                    raise CellBusy(f"busy: move home refused, {len(self._waiting)} job(s) "
                                   "already wait behind the running one; retry later")
                self._waiting.append(_Job(query, None, time.time_ns()))
                self._ids.add(_HOME_JOB)
                self._cv.notify_all()
            queued = True
        except RequestRefused as exc:
            self._refuse(query, exc, logging.WARNING, "move home refused")
        finally:
            if not queued:
                query.drop()

    def _admit(self, query: zenoh.Query) -> bool:
        """Queue ``query``'s trial (True), or answer it now (False; raises to refuse)."""
        payload = query.payload
        size = len(payload) if payload is not None else 0
        if size > self.max_request_bytes:
            raise RequestRefused(f"request of {size} bytes is over this cell's limit of "
                                 f"{self.max_request_bytes} bytes (not decoded)")
        req = decode_json(payload.to_bytes() if payload is not None else b"", TrialRequest)
        now = time.time_ns()
        if req.deadline_ns is not None and req.deadline_ns <= now:
            self._expire(query, req, now)
            return False
        busy = self.cell.busy()
        if busy:
            raise CellPreparing(f"trial {req.trial_id} not started: {busy}; ask again when "
                                f"{keys.operator_status(self.cell.name)} says ready")
        with self._cv:
            if self._stopping:
                raise RequestRefused(f"trial {req.trial_id}: the cell is closing")
            if req.trial_id in self._ids:
                raise RequestRefused(f"trial {req.trial_id} is already waiting or running")
            if len(self._ids) > self.max_waiting:  # the running one + max_waiting
                raise CellBusy(f"busy: trial {req.trial_id} refused, {len(self._waiting)} "
                               f"trial(s) already wait behind the running one (at most "
                               f"{self.max_waiting}); retry later")
            self._waiting.append(_Job(query, req, now))
            self._ids.add(req.trial_id)
            self._cv.notify_all()
        return True

    def _expire(self, query: zenoh.Query, req: TrialRequest, now_ns: int) -> None:
        """Answer ``req`` as ``expired`` (never started; the caller drops the query)."""
        assert req.deadline_ns is not None
        late_s = (now_ns - req.deadline_ns) / 1e9
        detail = f"not started: its deadline passed {late_s:.3f} s before it could start"
        log.warning("cell %s: trial %s expired: %s", self.cell.name, req.trial_id, detail)
        self.expired += 1
        with contextlib.suppress(zenoh.ZError):  # its client is most likely gone
            query.reply(query.key_expr, encode_json(
                TrialResult(trial_id=req.trial_id, status="expired", detail=detail,
                            simulated=bool(self.cell.simulated))))

    # -- the worker ----------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: bool(self._waiting) or self._stopping)
                if not self._waiting:
                    return
                job = self._waiting.popleft()
            try:
                self._serve(job)
            finally:
                # Dropping the query sends its final response: a client consolidating the
                # replies (Zenoh's default for get) receives the result only then, so this
                # comes before anything else the cell does.
                job.query.drop()
                with self._cv:
                    self._ids.discard(job.id)
                while self._unclosed:  # the recording is finished while the result travels
                    self._close_recorder(*self._unclosed.pop())
            was_trial = job.request is not None
            del job
            if not was_trial:
                continue
            try:
                # The next pour gets ready while the result travels.
                self.cell.after_trial()
            except Exception as exc:  # the next trial reports the cell as broken
                self._record(exc, logging.ERROR, "after-trial work failed")

    def _serve(self, job: _Job) -> None:
        req, query = job.request, job.query
        if req is None:
            self._serve_home(query)
            return
        now = time.time_ns()
        if req.deadline_ns is not None and req.deadline_ns <= now:
            self._expire(query, req, now)
            return
        try:
            result = self.execute(req, close_after_reply=True)
        except Exception as exc:  # reported to the client, recorded for the operator
            self._refuse(query, exc, logging.ERROR, f"trial {req.trial_id} failed")
            return
        with contextlib.suppress(zenoh.ZError):
            query.reply(query.key_expr, encode_json(result))
        self.served += 1

    def _serve_home(self, query: zenoh.Query) -> None:
        name = self.cell.name
        log.info("cell %s: move home requested", name)
        try:
            reply = HomeReply(cell=name, ok=True, detail=self.cell.home()[:500])
        except Exception as exc:  # reported to the client, recorded for the operator
            record = self._record(exc, logging.ERROR, "move home failed")
            reply = HomeReply(cell=name, ok=False, detail=f"{record.kind}: {record.message}")
        with contextlib.suppress(zenoh.ZError):
            query.reply(query.key_expr, encode_json(reply))

    def execute(self, req: TrialRequest, *, close_after_reply: bool = False) -> TrialResult:
        """Run one requested trial (recorded in the store when there is one, as what the
        cell ran: role :data:`SERVED_ROLE`, no campaign; the request's options are not
        recorded). The option :data:`~baxter_pour.cell.interface.NOISE_SEED_OPTION` is
        the trial's seed (:meth:`~baxter_pour.cell.interface.Cell.run_trial`); one that
        is not a non-negative integer fails the trial, saying so, before anything moves.

        ``close_after_reply`` (the worker's): the trial's recording is finished (its last
        messages, summary and footer written) after the reply went out, not before it
        (a few ms less in the round trip); otherwise before this returns."""
        store = self.store
        log.info("cell %s: trial %s requested", self.cell.name, req.trial_id)
        directory = self.recordings_dir
        path = None if directory is None else recording_path(directory, req.trial_id)
        if store is not None:
            store.begin(
                trial_id=req.trial_id, params=req.tilt, target_g=req.target_g,
                cell=self.cell.describe(), simulated=self.cell.simulated,
                campaign=None, role=SERVED_ROLE, recording=path,
            )
        try:
            seed = noise_seed_option(req.options)
        except CellError as exc:
            log.warning("cell %s: trial %s refused before it moved: %s", self.cell.name,
                        req.trial_id, exc)
            outcome = _with_recording(
                TrialOutcome.failed(req.tilt, f"bad request option: {exc}",
                                    simulated=bool(self.cell.simulated)), None)
            if store is not None:
                store.complete(req.trial_id, outcome)
            return outcome.to_result(req.trial_id)
        recorder = None if path is None else self._open_recorder(path, req.trial_id)
        try:
            try:
                kwargs: dict[str, Any] = {}
                if seed is not None:
                    kwargs["seed"] = seed
                if recorder is not None:
                    kwargs["observer"] = recorder
                started_wall_ns = time.time_ns()
                outcome = self.cell.run_trial(req.tilt, **kwargs)
            except BaseException as exc:
                if store is not None:
                    store.fail(req.trial_id, f"cell error: {type(exc).__name__}: {exc}")
                raise
            if recorder is not None and not recorder.finished:
                # The executor closes a trial with its outcome; a cell that failed the
                # trial before its executor ran did not: the summary comes from here.
                recorder.finish(outcome)
        except BaseException:
            if recorder is not None:
                self._close_recorder(recorder, req.trial_id)
            raise
        if recorder is not None:
            if close_after_reply:
                self._unclosed.append((recorder, req.trial_id))
            else:
                self._close_recorder(recorder, req.trial_id)
        recorded = None if recorder is None else path
        outcome = _with_recording(outcome, recorded)
        if store is not None:
            store.complete(req.trial_id, outcome)
        return msgspec.structs.replace(outcome.to_result(req.trial_id), recording=(
            None if recorded is None else os.fspath(recorded)),
            started_wall_ns=started_wall_ns)

    def _open_recorder(self, path: Path, trial_id: str) -> TrialRecorder | None:
        """A recorder of trial ``trial_id`` into ``path``; None (logged) if it cannot
        open: the pour goes on unrecorded."""
        assert self.recording is not None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            return TrialRecorder(path, self.recording, trial_id=trial_id,
                                 process=self._writer)
        except Exception as exc:  # a recording never stops a pour
            self._record(exc, logging.WARNING,
                         f"trial {trial_id}: not recorded, its recorder cannot open {path}")
            return None

    def _close_recorder(self, recorder: TrialRecorder, trial_id: str) -> None:
        try:
            recorder.close()
        except Exception as exc:  # the trial's result stands; its file may be cut short
            self._record(exc, logging.WARNING,
                         f"trial {trial_id}: its recording did not close cleanly")


def _with_recording(outcome: TrialOutcome, path: Path | None) -> TrialOutcome:
    """``outcome`` with its recording's path in its ``extras`` (what the store records)."""
    return dataclasses.replace(outcome, extras={
        **outcome.extras, RECORDING_EXTRA: None if path is None else os.fspath(path)})
