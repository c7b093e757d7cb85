"""The trial store: every trial in an embedded SQLite database (WAL, one transaction per
write), recorded *before* anything moves.

A row is inserted with status ``started`` (parameters, cell and its configuration, the
software version, real or simulated, the owning process) before the trial request goes
out; it is completed as ``measured`` (with the grams) or ``failed`` (with the reason)
when the result comes back. A row left ``started`` by a process that no longer runs (a
crash, ``kill -9``) is marked ``interrupted`` when the store is next opened: never a
measurement, never counted as a pour of a search (and so is a row whose cell died or left
mid-trial, :meth:`TrialStore.interrupt`). Campaigns resume from the measured
rows (see :mod:`baxter_pour.campaign`), so nothing is lost and nothing counted twice.

Every row also carries what the pour's outcome depends on, so that a library belongs to
its cell and not to one campaign: ``geometry_digest`` (the cell's
:meth:`~trajectories.cell.CellGeometry.digest`, from its description) and
``library_digest`` (the geometry digest with whatever else of the description decides a
pour, :data:`LIBRARY_INFO_KEYS`, e.g. a real cell's bottle and liquid as configured); see
:func:`cell_digests`. Stores written before these columns existed are migrated in place
when opened (the columns are added, their old rows have NULL there: a pour of an unknown
cell, never used as a library pour of a known one).

Statuses (:data:`STATUSES`): ``started``, ``measured``, ``failed``, ``interrupted`` and
``expired`` (the cell never started it: its request's deadline had passed). A ``failed``
row says why in ``failure_kind`` (:data:`FAILURE_KINDS`): ``pour_failed`` (the cell ran it
and the pour was bad: aborted, infeasible, missed), ``cell_lost`` (the cell stopped
answering) or ``link_lost`` (the link or this process gave up first). A lost trial's
outcome is unknown, so it is never a pour of the campaign: a resume redoes it
(:data:`REDONE_KINDS`).

Nothing measured is lost: the final write is retried (``busy_timeout_s`` per attempt,
``write_attempts`` attempts with a doubling backoff); a database that stays unwritable (a
lock held longer, a full disk) gets the result appended to the *journal* next to it
(``<store>.journal``, one JSON line per result, fsync'd), which the next writable open (or
the next write of this one) replays into the database, idempotently; until then this
process's reads, and a read-only open's, see the journalled result. A ``started`` row is
recovered as ``interrupted`` only when its process is gone: same host, and the pid is not
running, or is a zombie, or runs a process started at another time (``/proc/<pid>/stat``
field 22) or under another boot (the boot id).

Opening: ``read_only=True`` (``trials list``, ``trials export``) opens an existing store
with SQLite's ``mode=ro`` (no lock taken, no schema, recovery or journal writes). Every
open runs ``PRAGMA quick_check``; a 0-byte file that this open did not just create is
refused. Every database error is one :class:`StoreError` naming the file: exit code 2
(:attr:`~baxter_pour.errors.ExitCode.USAGE`: a file that is missing, empty, corrupt, not a
store) or 1 (:class:`StoreWriteError`, ``FAILED``: a store locked past the busy timeout
when opened or when a trial is to start, a result that could not be written nor journalled;
a journalled result is no error, it is logged).

Recordings: a row's ``recording`` is the path of its trial's MCAP recording on the cell's
host (:mod:`baxter_pour.recording`): the expected path when it starts (so that an
``interrupted`` row points to what the killed trial left), the path the cell's result gives
when it completes (None: nothing was recorded).

Threads: one store may be shared by several threads (a campaign pouring on several cells at
once): every read and write of its one connection holds the store's lock.

Export: :meth:`TrialStore.export_csv`, :meth:`TrialStore.export_json` (strict JSON,
:mod:`baxter_pour.jsonio`).
"""

from __future__ import annotations

import contextlib
import csv
import functools
import hashlib
import json
import logging
import os
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self, TypeVar

from baxter_pour import __version__, jsonio
from baxter_pour.errors import ExitCode, StoreError
from baxter_pour.inputs import positive_grams
from drivers import resources
from trajectories.cell import CellGeometry
from trajectories.errors import CellConfigError

if TYPE_CHECKING:
    from baxter_pour.trial import TrialOutcome

log = logging.getLogger(__name__)

__all__ = ["FAILURE_KINDS", "LIBRARY_INFO_KEYS", "RECORDING_EXTRA", "REDONE_KINDS", "STATUSES",
           "TRIAL_COLUMNS",
           "StoreError", "StoreWriteError", "TrialRow", "TrialStore", "cell_digests",
           "journal_path"]

#: A stored trial's statuses (the schema's CHECK, ``trials list --status``).
STATUSES = ("started", "measured", "failed", "interrupted", "expired")
#: Why a ``failed`` row failed (its ``failure_kind``).
FAILURE_KINDS = ("pour_failed", "cell_lost", "link_lost")
#: The failure kinds whose outcome is unknown: a resume redoes those trials.
REDONE_KINDS = frozenset({"cell_lost", "link_lost"})
#: The SQLite errors a write retries and then journals (locked, busy, full, I/O).
_RETRIED = (sqlite3.OperationalError,)

_F = TypeVar("_F", bound=Callable[..., Any])


def _locked(method: _F) -> _F:
    """Run a :class:`TrialStore` method holding the store's lock (an RLock: a locked
    method calls others): its one connection, its transactions and its journalled results
    are shared by every thread that uses the store (a campaign on several cells records
    pours from several threads at once)."""
    @functools.wraps(method)
    def wrapper(self: TrialStore, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class StoreWriteError(StoreError):
    """A write to the store failed after its retries and could not be journalled either
    (exit 1: the command ran and failed)."""

    exit_code = ExitCode.FAILED


#: The key of a :class:`~baxter_pour.trial.TrialOutcome`'s ``extras`` that carries the
#: path of its trial's recording (:meth:`TrialStore.complete` stores it).
RECORDING_EXTRA = "recording"


def _recording_value(value: Any) -> str | None:
    return None if value is None else str(value)


def journal_path(path: str | Path) -> Path:
    """Where the store at ``path`` journals the results it could not write."""
    p = Path(path)
    return p.with_name(p.name + ".journal")

PARAM_COLUMNS = ("t_f_s", "rate_f_rad_s", "t_s_s", "t_r_s", "rate_r_rad_s")

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS trials (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trial_id TEXT NOT NULL UNIQUE,
    campaign TEXT,
    role TEXT NOT NULL,
    search TEXT,
    target_g REAL,
    tol_g REAL,
    {", ".join(f"{c} REAL NOT NULL" for c in PARAM_COLUMNS)},
    cell TEXT NOT NULL,
    cell_config TEXT NOT NULL,
    simulated INTEGER NOT NULL,
    software_version TEXT NOT NULL,
    status TEXT NOT NULL
        CHECK (status IN ({", ".join(f"'{x}'" for x in STATUSES)})),
    result_status TEXT,
    reason TEXT,
    measured_g REAL,
    scale_state TEXT,
    tracking_error_rad REAL,
    plan_digest TEXT,
    plan_duration_s REAL,
    timings_s TEXT,
    owner_host TEXT NOT NULL,
    owner_pid INTEGER NOT NULL,
    created_ns INTEGER NOT NULL,
    trial_started_ns INTEGER,
    trial_finished_ns INTEGER,
    completed_ns INTEGER,
    geometry_digest TEXT,
    library_digest TEXT,
    failure_kind TEXT,
    owner_start_ticks INTEGER,
    owner_boot_id TEXT,
    deviations TEXT,
    bottle_left_g REAL,
    bottle_left_se_g REAL,
    recording TEXT
);
CREATE INDEX IF NOT EXISTS trials_campaign ON trials (campaign, role, search, status);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

#: Columns added after the first schema, with their SQL types: a store without them is
#: migrated when opened (``ALTER TABLE ... ADD COLUMN``; old rows read NULL).
_ADDED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("geometry_digest", "TEXT"),
    ("library_digest", "TEXT"),
    ("failure_kind", "TEXT"),
    ("owner_start_ticks", "INTEGER"),
    ("owner_boot_id", "TEXT"),
    ("deviations", "TEXT"),
    ("bottle_left_g", "REAL"),
    ("bottle_left_se_g", "REAL"),
    ("recording", "TEXT"),
)
_INDEX_LIBRARY = ("CREATE INDEX IF NOT EXISTS trials_library "
                  "ON trials (library_digest, role, search, status)")
#: The schema version written to ``meta`` (1: the first; 2: the digests; 3: the
#: ``expired`` status, ``failure_kind``, the owner's start time and boot id; 4: the plan's
#: ``deviations`` (a JSON list of sentences, NULL when none) and the bottle's remaining
#: liquid ``bottle_left_g`` ± ``bottle_left_se_g`` weighed by the arm; 5: ``recording``,
#: the path of the trial's MCAP recording on the cell's host).
SCHEMA_VERSION = 5

#: Entries of a cell's description, besides its geometry, that decide how a pour turns
#: out: a library poured with other values of them is another cell's library.
LIBRARY_INFO_KEYS = ("bottle", "liquid")

TRIAL_COLUMNS: tuple[str, ...] = (
    "id", "trial_id", "campaign", "role", "search", "target_g", "tol_g", *PARAM_COLUMNS,
    "cell", "cell_config", "simulated", "software_version", "status", "result_status",
    "reason", "measured_g", "scale_state", "tracking_error_rad", "plan_digest",
    "plan_duration_s", "timings_s", "owner_host", "owner_pid", "created_ns",
    "trial_started_ns", "trial_finished_ns", "completed_ns", "geometry_digest",
    "library_digest", "failure_kind", "owner_start_ticks", "owner_boot_id", "deviations",
    "bottle_left_g", "bottle_left_se_g", "recording",
)


def cell_digests(info: dict[str, Any]) -> tuple[str | None, str | None]:
    """``(geometry_digest, library_digest)`` of a cell's description (its info record or
    ``describe()``): the geometry digest as the cell gives it (``geometry_digest``) or of
    its ``geometry`` mapping; the library digest a sha256 of that with the
    :data:`LIBRARY_INFO_KEYS` the description has. ``(None, None)`` for a description
    without a geometry (its pours cannot be matched to a cell)."""
    geometry = info.get("geometry_digest")
    if not geometry and isinstance(info.get("geometry"), dict):
        try:
            geometry = CellGeometry.from_mapping(info["geometry"]).digest()
        except CellConfigError as exc:
            log.warning("cell %s: its description's geometry is not readable (%s); its "
                        "pours are recorded without a geometry digest", info.get("name"), exc)
            geometry = None
    if not geometry:
        return None, None
    decided = {"geometry_digest": str(geometry),
               **{k: info[k] for k in LIBRARY_INFO_KEYS if k in info}}
    text = jsonio.dumps(decided, sort_keys=True, separators=(",", ":"))
    return str(geometry), hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class TrialRow:
    """One stored trial (the columns of :data:`TRIAL_COLUMNS`)."""

    values: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    @property
    def lost(self) -> bool:
        """Its trial's outcome is unknown (``failed`` as :data:`REDONE_KINDS`: the cell or
        the link was lost): a resume redoes it."""
        return self.values["status"] == "failed" and self.values.get(
            "failure_kind") in REDONE_KINDS

    @property
    def params(self) -> tuple[float, ...]:
        return tuple(float(self.values[c]) for c in PARAM_COLUMNS)


def _proc_stat(pid: int | str) -> tuple[str, int] | None:
    """``(state, start time in clock ticks since boot)`` of a process, from
    ``/proc/<pid>/stat`` (fields 3 and 22); None if there is no such process (or no
    ``/proc``)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rfind(")") + 2:].split()  # after "pid (comm) ": field 3 on
    try:
        return fields[0], int(fields[19])
    except (IndexError, ValueError):
        return None


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def _pid_alive(pid: int, start_ticks: int | None = None, boot_id: str | None = None) -> bool:
    """Whether the process that recorded (pid, start time, boot id) still runs: not when
    the machine rebooted since, the pid is free, a zombie, or another process's (another
    start time). Without ``/proc``: whether the pid exists."""
    if boot_id is not None and _boot_id() not in (None, boot_id):
        return False
    stat = _proc_stat(pid)
    if stat is None:
        if Path("/proc/self/stat").exists():
            return False
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    state, started = stat
    if state in ("Z", "X"):
        return False
    return start_ticks is None or started == start_ticks


class TrialStore:
    """``with TrialStore(path) as store: row = store.begin(...); store.complete(row, o)``.

    ``read_only``: open an existing store without writing anything (see the module);
    ``busy_timeout_s``, ``write_attempts``, ``backoff_s``: how long a write waits for a
    lock, how often it is tried, the first pause between tries (doubling), before a
    result goes to the journal."""

    def __init__(self, path: str | Path, *, read_only: bool = False,
                 busy_timeout_s: float = 10.0, write_attempts: int = 3,
                 backoff_s: float = 0.25) -> None:
        self.path = Path(path)
        self.journal = journal_path(self.path)
        self.read_only = read_only
        self.busy_timeout_s = busy_timeout_s
        self.write_attempts = max(1, int(write_attempts))
        self.backoff_s = backoff_s
        self._db: sqlite3.Connection | None = None
        self._lock = threading.RLock()
        self._pending: dict[str, dict[str, Any]] = {}
        self.recovered: list[str] = []
        """trial_ids marked ``interrupted`` when this store was opened."""
        self.replayed: list[str] = []
        """trial_ids whose journalled results this store wrote into the database."""

    # -- lifecycle -------------------------------------------------------------------
    @_locked
    def open(self) -> Self:
        if self._db is not None:
            return self
        creating = not self.path.exists()
        if creating and self.read_only:
            raise StoreError(f"no trial store at {self.path}; run a campaign first or pass "
                             "--store PATH")
        if not creating and self.path.is_file() and self.path.stat().st_size == 0:
            raise StoreError(f"{self.path} is empty (0 bytes), not a trial store: remove it "
                             "to start a new store there, or pass another --store")
        if creating and self.path.parent and not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            if self.read_only:
                db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                                     timeout=self.busy_timeout_s, isolation_level=None,
                                     check_same_thread=False)
            else:
                db = sqlite3.connect(self.path, timeout=self.busy_timeout_s,
                                     isolation_level=None, check_same_thread=False)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the trial store {self.path}: {exc}") from exc
        try:
            db.row_factory = sqlite3.Row
            check = db.execute("PRAGMA quick_check").fetchall()
            if [tuple(r) for r in check] != [("ok",)]:
                problems = [p for r in check for p in str(r[0]).splitlines() if p.strip()]
                raise StoreError(f"{self.path} fails SQLite's integrity check "
                                 f"({len(problems)} problem(s), first: {problems[0]}): "
                                 "restore it from a copy or pass another --store")
            if not self.read_only:
                mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if mode != "wal":
                    raise StoreError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")
                db.execute("PRAGMA synchronous=FULL")
                db.execute("PRAGMA foreign_keys=ON")
                db.executescript(_SCHEMA)
                self._migrate(db)
            elif db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND "
                            "name = 'trials'").fetchone() is None:
                raise StoreError(f"{self.path} is not a usable trial store: it has no "
                                 "trials table")
        except sqlite3.OperationalError as exc:
            db.close()
            if "locked" in str(exc) or "busy" in str(exc):
                raise StoreWriteError(f"trial store {self.path}: {exc} (another process "
                                      f"held it for over {self.busy_timeout_s:g} s)") from exc
            raise StoreError(f"{self.path} is not a usable trial store: {exc}") from exc
        except sqlite3.DatabaseError as exc:
            db.close()
            raise StoreError(f"{self.path} is not a usable trial store: {exc}") from exc
        except BaseException:
            db.close()
            raise
        self._db = db
        resources.track(self, "trial-store", str(self.path))
        try:
            self._pending = self._read_journal()
            if not self.read_only:
                self._open_writes()
        except BaseException:
            self.close()
            raise
        return self

    def _open_writes(self) -> None:
        """Replay the journal and recover the rows of processes that are gone; a database
        that stays locked defers both to the next open (logged; reads and the journal
        still work)."""
        for what, step in (("journal replay", self._replay),
                           ("recovery", lambda: self._write(self._recover))):
            try:
                step()
            except sqlite3.Error as exc:
                log.warning("trial store %s: %s deferred to the next open: %s", self.path,
                            what, exc)

    def _migrate(self, db: sqlite3.Connection) -> None:
        """Bring a store of an older schema up to date: add the columns it lacks (its rows
        keep their values; the new columns read NULL) and rebuild its table when its
        status check lacks a status (the rows are copied as they are)."""
        have = {r["name"] for r in db.execute("PRAGMA table_info(trials)")}
        missing = [(c, t) for c, t in _ADDED_COLUMNS if c not in have]
        sql = db.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND "
                         "name = 'trials'").fetchone()["sql"]
        stale_check = any(f"'{x}'" not in sql for x in STATUSES)
        if missing or stale_check:
            with self._tx(db):
                for col, sql_type in missing:
                    db.execute(f"ALTER TABLE trials ADD COLUMN {col} {sql_type}")
                if stale_check:
                    create = _SCHEMA.split(";")[0].replace(
                        "CREATE TABLE IF NOT EXISTS trials", "CREATE TABLE trials_new")
                    cols = ", ".join(TRIAL_COLUMNS)
                    db.execute(create)
                    db.execute(f"INSERT INTO trials_new ({cols}) SELECT {cols} FROM trials")
                    db.execute("DROP TABLE trials")
                    db.execute("ALTER TABLE trials_new RENAME TO trials")
                    db.execute(_SCHEMA.split(";")[1])
            log.info("trial store %s: migrated to schema %d (%s)", self.path, SCHEMA_VERSION,
                     ", ".join([f"added {c}" for c, _ in missing]
                               + (["statuses " + "/".join(STATUSES)] if stale_check else [])))
        db.execute(_INDEX_LIBRARY)
        db.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?) "
                   "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                   (json.dumps(SCHEMA_VERSION),))

    @_locked
    def close(self) -> None:
        db, self._db = self._db, None
        if db is not None:
            db.close()
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def db(self) -> sqlite3.Connection:
        if self._db is None:
            raise StoreError(f"trial store {self.path} is not open (use `with TrialStore(...)`)")
        return self._db

    class _Tx:
        def __init__(self, db: sqlite3.Connection) -> None:
            self.db = db

        def __enter__(self) -> sqlite3.Connection:
            self.db.execute("BEGIN IMMEDIATE")
            return self.db

        def __exit__(self, exc_type: object, *exc: object) -> None:
            try:
                if exc_type is None:
                    self.db.execute("COMMIT")
            finally:
                if self.db.in_transaction:
                    self.db.execute("ROLLBACK")

    @staticmethod
    def _tx(db: sqlite3.Connection) -> TrialStore._Tx:
        return TrialStore._Tx(db)

    @_locked
    def _write(self, fn: Any, *args: Any) -> Any:
        """``fn(*args)`` (one transaction), retried on a locked, busy or full database
        with a doubling backoff; the last error if every attempt failed."""
        if self.read_only:
            raise StoreError(f"trial store {self.path} is open read-only")
        pause = self.backoff_s
        for attempt in range(1, self.write_attempts + 1):
            try:
                return fn(*args)
            except _RETRIED as exc:
                if attempt == self.write_attempts:
                    raise
                log.warning("trial store %s: write failed (%s), retry %d of %d in %.2f s",
                            self.path, exc, attempt, self.write_attempts - 1, pause)
                time.sleep(pause)
                pause *= 2
        raise AssertionError("unreachable")  # pragma: no cover

    @_locked
    def _recover(self) -> None:
        """Mark ``started`` rows of processes that are gone as ``interrupted``."""
        host = socket.gethostname()
        with self._tx(self.db) as db:
            rows = db.execute(
                "SELECT trial_id, owner_host, owner_pid, owner_start_ticks, owner_boot_id "
                "FROM trials WHERE status = 'started'"
            ).fetchall()
            dead = [r["trial_id"] for r in rows
                    if r["owner_host"] == host and r["trial_id"] not in self._pending
                    and (r["owner_pid"] == os.getpid()
                         or not _pid_alive(r["owner_pid"], r["owner_start_ticks"],
                                           r["owner_boot_id"]))]
            for tid in dead:
                db.execute(
                    "UPDATE trials SET status = 'interrupted', reason = ?, completed_ns = ? "
                    "WHERE trial_id = ? AND status = 'started'",
                    ("interrupted: the process running it ended before the result was "
                     "recorded", time.time_ns(), tid),
                )
        self.recovered = dead
        for tid in dead:
            log.warning("trial store %s: trial %s marked interrupted (its process ended "
                        "before the result was recorded; not a measurement)", self.path, tid)

    # -- the journal ---------------------------------------------------------------------
    def _journal_files(self) -> list[Path]:
        """The journal and the journals claimed by a replay that has not finished (a
        replay first renames the journal, so that a line appended meanwhile goes to a new
        journal, not into the one being removed)."""
        claimed = sorted(self.journal.parent.glob(self.journal.name + ".replay-*"))
        return [*claimed, *([self.journal] if self.journal.exists() else [])]

    def _read_journal(self, files: Sequence[Path] | None = None) -> dict[str, dict[str, Any]]:
        """The journalled results by trial_id (the last line of a trial wins; a torn last
        line, from a crash while appending, and any column that is not a trial column
        are skipped)."""
        pending: dict[str, dict[str, Any]] = {}
        writable = set(TRIAL_COLUMNS) - {"id", "trial_id"}
        for path in self._journal_files() if files is None else files:
            try:
                lines = path.read_text().splitlines()
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise StoreError(f"cannot read the store's journal {path}: {exc}") from exc
            for n, line in enumerate(lines, 1):
                try:
                    entry = json.loads(line)
                    values = dict(entry["values"])
                    tid = str(entry["trial_id"])
                except (ValueError, KeyError, TypeError) as exc:
                    log.warning("trial store journal %s: line %d skipped (%s)", path, n, exc)
                    continue
                bad = sorted(set(values) - writable)
                if bad:
                    log.warning("trial store journal %s: line %d: not trial columns, "
                                "skipped: %s", path, n, ", ".join(bad))
                pending[tid] = {k: v for k, v in values.items() if k in writable}
        return pending

    def _append_journal(self, trial_id: str, values: dict[str, Any]) -> None:
        line = jsonio.dumps({"trial_id": trial_id, "values": values}) + "\n"
        new = not self.journal.exists()
        fd = os.open(self.journal, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        if new:
            dir_fd = os.open(self.journal.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)

    @_locked
    def _replay(self) -> None:
        """Write the journalled results into the database (one transaction; a row already
        completed is left as it is), then remove the journal."""
        if self.journal.exists():
            claimed = self.journal.with_name(
                f"{self.journal.name}.replay-{os.getpid()}-{time.time_ns()}")
            with contextlib.suppress(FileNotFoundError):
                os.replace(self.journal, claimed)
        files = self._journal_files()
        self._pending = {**self._read_journal(files), **self._pending}
        if not self._pending:
            return

        def apply() -> tuple[list[str], list[str]]:
            done, orphans = [], []
            with self._tx(self.db) as db:
                for tid, values in self._pending.items():
                    sets = ", ".join(f"{k} = ?" for k in values)
                    cur = db.execute(f"UPDATE trials SET {sets} WHERE trial_id = ? AND "
                                     "status IN ('started', 'interrupted')",
                                     [*values.values(), tid])
                    if cur.rowcount == 1:
                        done.append(tid)
                    elif db.execute("SELECT 1 FROM trials WHERE trial_id = ?",
                                    (tid,)).fetchone() is None:
                        orphans.append(tid)
            return done, orphans

        done, orphans = self._write(apply)
        self.replayed = [*self.replayed, *done]
        for tid in orphans:  # never dropped: kept for a database that has the row
            log.warning("trial store %s: journalled result of trial %s kept in %s: the "
                        "database has no such trial", self.path, tid, self.journal)
            self._append_journal(tid, self._pending[tid])
        self._pending = {}
        for path in files:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        log.info("trial store %s: %d journalled result(s) written from %s", self.path,
                 len(self.replayed), ", ".join(str(f) for f in files))

    # -- writes ----------------------------------------------------------------------
    @_locked
    def begin(self, *, trial_id: str, params: Sequence[float], cell: dict[str, Any],
              simulated: bool, role: str, campaign: str | None = None,
              search: str | None = None, target_g: float | None = None,
              tol_g: float | None = None, recording: str | Path | None = None) -> str:
        """Insert a ``started`` row (committed before returning); its trial_id.

        ``target_g`` and ``tol_g``, when given, must be finite and > 0 (:class:`StoreError`
        naming the value otherwise), except that a ``target_g`` of exactly 0 is no target
        (the link's :class:`~drivers.link.messages.TrialRequest` has no null: a library
        pour's request says 0 g) and is recorded as NULL; the cell's digests are taken
        from ``cell`` (see :func:`cell_digests`). ``recording``: where the cell is expected
        to write the trial's MCAP recording (on the cell's host), recorded before anything
        moves so that an ``interrupted`` row points to it; :meth:`complete` replaces it by
        the path the result gives. A store that stays unwritable is a
        :class:`StoreWriteError`: nothing moves without its row."""
        p = [float(v) for v in params]
        if len(p) != len(PARAM_COLUMNS):
            raise StoreError(f"params has {len(p)} values, expected {len(PARAM_COLUMNS)}")
        if target_g is not None and target_g != 0.0:
            target_g = positive_grams("target_g", target_g, error=StoreError)
        else:
            target_g = None
        if tol_g is not None:
            tol_g = positive_grams("tol_g", tol_g, error=StoreError)
        geometry_digest, library_digest = cell_digests(cell)
        me = _proc_stat("self")
        values = {
            "trial_id": trial_id, "campaign": campaign, "role": role, "search": search,
            "target_g": target_g, "tol_g": tol_g, **dict(zip(PARAM_COLUMNS, p, strict=True)),
            "cell": str(cell.get("name", "")),
            "cell_config": jsonio.dumps(cell, sort_keys=True),
            "simulated": int(bool(simulated)), "software_version": __version__,
            "status": "started", "owner_host": socket.gethostname(), "owner_pid": os.getpid(),
            "owner_start_ticks": me[1] if me else None, "owner_boot_id": _boot_id(),
            "created_ns": time.time_ns(), "geometry_digest": geometry_digest,
            "library_digest": library_digest,
            "recording": None if recording is None else str(recording),
        }
        cols = ", ".join(values)
        marks = ", ".join("?" for _ in values)

        def insert() -> None:
            with self._tx(self.db) as db:
                db.execute(f"INSERT INTO trials ({cols}) VALUES ({marks})",
                           list(values.values()))

        try:
            self._flush_journal()
            self._write(insert)
        except sqlite3.IntegrityError as exc:
            raise StoreError(f"trial {trial_id!r} is already in the store: {exc}") from exc
        except sqlite3.Error as exc:
            log.error("trial store %s: trial %s not started, its row cannot be written: %s",
                      self.path, trial_id, exc)
            raise StoreWriteError(f"trial store {self.path}: cannot record trial "
                                  f"{trial_id!r} before it starts ({exc}); nothing "
                                  "moved") from exc
        return trial_id

    def complete(self, trial_id: str, outcome: TrialOutcome) -> None:
        """Record the :class:`~baxter_pour.trial.TrialOutcome` of a started trial (an
        ``expired`` one as ``expired``, a failed one as ``pour_failed``). An outcome whose
        ``extras`` has :data:`RECORDING_EXTRA` (the result's ``recording``: a path, or None
        when the cell recorded nothing) sets the ``recording`` column; without it the
        column keeps what :meth:`begin` recorded."""
        measured = outcome.ok and outcome.measured_g is not None
        err = outcome.tracking_error_rad
        dur = outcome.plan_duration_s
        result_status = str(outcome.status.value)
        status = ("measured" if measured else
                  "expired" if result_status == "expired" else "failed")
        self._finish(trial_id, {
            "status": status,
            "failure_kind": "pour_failed" if status == "failed" else None,
            "result_status": result_status,
            "reason": outcome.reason or None,
            "measured_g": outcome.measured_g if measured else None,
            "scale_state": outcome.scale_state or None,
            "tracking_error_rad": err if err == err else None,
            "plan_digest": outcome.plan_digest or None,
            "plan_duration_s": dur if dur == dur else None,
            "timings_s": jsonio.dumps(outcome.timings_s),
            "deviations": (jsonio.dumps(list(outcome.deviations)) if outcome.deviations
                           else None),
            "bottle_left_g": outcome.bottle_left_g if measured else None,
            "bottle_left_se_g": outcome.bottle_left_se_g if measured else None,
            "trial_started_ns": outcome.started_ns or None,
            "trial_finished_ns": outcome.finished_ns or None,
            **({"recording": _recording_value(outcome.extras[RECORDING_EXTRA])}
               if RECORDING_EXTRA in outcome.extras else {}),
        })

    def fail(self, trial_id: str, reason: str, *, kind: str = "cell_lost") -> None:
        """Record that a started trial failed without an outcome; ``kind``: one of
        :data:`FAILURE_KINDS` (a lost cell or link by default: redone on resume)."""
        if kind not in FAILURE_KINDS:
            raise StoreError(f"failure kind {kind!r} is not one of {', '.join(FAILURE_KINDS)}")
        log.warning("trial %s failed without an outcome (%s): %s", trial_id, kind, reason)
        self._finish(trial_id, {"status": "failed", "result_status": "failed",
                                "failure_kind": kind, "reason": reason})

    def expire(self, trial_id: str, reason: str) -> None:
        """Record that the cell never started a started trial (its request's deadline passed
        while it waited): ``expired``, nothing moved, and a resume asks for it again."""
        log.warning("trial %s expired: %s", trial_id, reason)
        self._finish(trial_id, {"status": "expired", "result_status": "expired",
                                "reason": reason})

    @_locked
    def interrupt(self, trial_id: str, reason: str) -> None:
        """Record that a started trial will never give its result because the cell running
        it is gone (it died or left mid-trial): ``interrupted`` with ``reason``, as the
        store's recovery marks the rows of a process that ended. Never a measurement, never
        a pour of a search or a library: the campaign pours it again (a new trial) on
        another cell."""
        log.warning("trial %s: %s", trial_id, reason)
        self._finish(trial_id, {"status": "interrupted", "reason": reason})

    def _flush_journal(self) -> None:
        """Replay what this store journalled, if the database takes it now (it stays
        journalled otherwise)."""
        if self._pending and not self.read_only:
            try:
                self._replay()
            except sqlite3.Error as exc:
                log.warning("trial store %s: journal %s not replayed yet (%s)", self.path,
                            self.journal, exc)

    @_locked
    def _finish(self, trial_id: str, values: dict[str, Any]) -> None:
        values = {**values, "completed_ns": time.time_ns()}
        sets = ", ".join(f"{k} = ?" for k in values)

        def update() -> None:
            with self._tx(self.db) as db:
                cur = db.execute(
                    f"UPDATE trials SET {sets} WHERE trial_id = ? AND status = 'started'",
                    [*values.values(), trial_id])
                if cur.rowcount != 1:
                    row = db.execute("SELECT status FROM trials WHERE trial_id = ?",
                                     (trial_id,)).fetchone()
                    raise StoreError(
                        f"trial {trial_id!r} cannot be completed: "
                        + ("not in the store" if row is None
                           else f"its status is {row['status']!r}"))

        self._flush_journal()
        try:
            self._write(update)
        except sqlite3.Error as exc:
            try:
                self._append_journal(trial_id, values)
            except OSError as jexc:
                log.error("trial store %s: result of trial %s lost: the database refused it "
                          "(%s) and so did its journal %s (%s); the result was %s", self.path,
                          trial_id, exc, self.journal, jexc, jsonio.dumps(values))
                raise StoreWriteError(
                    f"trial store {self.path}: the result of trial {trial_id!r} could not be "
                    f"written ({exc}) nor journalled to {self.journal} ({jexc}); it was "
                    f"{jsonio.dumps(values)}") from exc
            self._pending[trial_id] = values
            log.warning("trial store %s: result of trial %s journalled to %s (the database "
                        "refused it after %d attempts: %s); the next open writes it",
                        self.path, trial_id, self.journal, self.write_attempts, exc)

    @_locked
    def set_meta(self, key: str, value: Any) -> None:
        def put() -> None:
            with self._tx(self.db) as db:
                db.execute("INSERT INTO meta (key, value) VALUES (?, ?) "
                           "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                           (key, jsonio.dumps(value)))

        try:
            self._write(put)
        except sqlite3.Error as exc:
            raise StoreWriteError(f"trial store {self.path}: cannot write {key!r}: "
                                  f"{exc}") from exc

    def get_meta(self, key: str, default: Any = None) -> Any:
        rows = self._query("SELECT value FROM meta WHERE key = ?", (key,))
        return default if not rows else json.loads(rows[0]["value"])

    @_locked
    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[sqlite3.Row]:
        """The rows of a read; a database error is a :class:`StoreError` naming the file."""
        try:
            return self.db.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise StoreError(f"trial store {self.path}: cannot read it: {exc}") from exc

    def _row(self, r: sqlite3.Row) -> dict[str, Any]:
        """A row as a dict, with this store's journalled result of it, if any."""
        d = dict(r)
        return {**d, **self._pending[d["trial_id"]]} if d["trial_id"] in self._pending else d

    # -- reads -----------------------------------------------------------------------
    @_locked
    def trials(self, *, campaign: str | None = None, role: str | None = None,
               search: str | None = None, status: str | None = None,
               library_digest: str | None = None) -> list[TrialRow]:
        """Trials in insertion order, filtered by every argument that is not None (with
        the results this store journalled and has not written yet)."""
        where, args = [], []
        for col, val in (("campaign", campaign), ("role", role), ("search", search),
                         ("status", None if self._pending else status),
                         ("library_digest", library_digest)):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        sql = "SELECT * FROM trials" + (" WHERE " + " AND ".join(where) if where else "")
        rows = [TrialRow(self._row(r)) for r in self._query(sql + " ORDER BY id", args)]
        return [r for r in rows if status is None or r["status"] == status]

    def count(self, **filters: str | None) -> int:
        return len(self.trials(**filters))

    def library_digests(self, *, role: str = "library") -> dict[str | None, int]:
        """How many measured rows of ``role`` each library digest has, first recorded
        first (None: rows of a store from before the digests, or of a cell without a
        geometry)."""
        return self._count_by("library_digest", role)

    def geometry_digests(self, *, role: str = "library") -> dict[str | None, int]:
        """Like :meth:`library_digests`, by the cells' geometry digests (what a cell's
        identity check compares: :func:`cell_digests` of its info)."""
        return self._count_by("geometry_digest", role)

    @_locked
    def _count_by(self, column: str, role: str) -> dict[str | None, int]:
        if column not in ("library_digest", "geometry_digest"):
            raise StoreError(f"cannot count trials by {column!r}")
        rows = self._query(
            f"SELECT {column} AS d, COUNT(*) AS n FROM trials WHERE role = ? AND "
            f"status = 'measured' GROUP BY {column} ORDER BY MIN(id)", (role,))
        return {r["d"]: int(r["n"]) for r in rows}

    def _rows(self) -> Iterator[dict[str, Any]]:
        for r in self._query("SELECT * FROM trials ORDER BY id"):
            yield self._row(r)

    @_locked
    def export_csv(self, path: str | Path) -> Path:
        p = Path(path)
        with p.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=TRIAL_COLUMNS, extrasaction="ignore")
            w.writeheader()
            for r in self._rows():
                w.writerow(r)
        return p

    @_locked
    def export_json(self, path: str | Path) -> Path:
        p = Path(path)
        rows = []
        for r in self._rows():
            r["cell_config"] = json.loads(r["cell_config"])
            r["timings_s"] = json.loads(r["timings_s"]) if r["timings_s"] else None
            r["simulated"] = bool(r["simulated"])
            rows.append(r)
        return jsonio.write_json(p, {"store": str(self.path), "trials": rows})
