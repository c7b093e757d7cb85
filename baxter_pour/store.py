"""The trial store: every trial in an embedded SQLite database (WAL, one transaction per
write), recorded *before* anything moves.

A row is inserted with status ``started`` (parameters, cell and its configuration, the
software version, real or simulated, the owning process) before the trial request goes
out; it is completed as ``measured`` (with the grams) or ``failed`` (with the reason)
when the result comes back. A row left ``started`` by a process that no longer runs (a
crash, ``kill -9``) is marked ``interrupted`` when the store is next opened: never a
measurement, never counted as a pour of a search. Campaigns resume from the measured
rows (see :mod:`baxter_pour.campaign`), so nothing is lost and nothing counted twice.

Every row also carries what the pour's outcome depends on, so that a library belongs to
its cell and not to one campaign: ``geometry_digest`` (the cell's
:meth:`~trajectories.cell.CellGeometry.digest`, from its description) and
``library_digest`` (the geometry digest with whatever else of the description decides a
pour, :data:`LIBRARY_INFO_KEYS`, e.g. a real cell's bottle and liquid as configured); see
:func:`cell_digests`. Stores written before these columns existed are migrated in place
when opened (the columns are added, their old rows have NULL there: a pour of an unknown
cell, never used as a library pour of a known one).

Export: :meth:`TrialStore.export_csv`, :meth:`TrialStore.export_json` (strict JSON,
:mod:`baxter_pour.jsonio`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
import socket
import sqlite3
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self

from baxter_pour import __version__, jsonio
from baxter_pour.errors import StoreError
from baxter_pour.inputs import positive_grams
from drivers import resources
from trajectories.cell import CellGeometry
from trajectories.errors import CellConfigError

if TYPE_CHECKING:
    from baxter_pour.trial import TrialOutcome

log = logging.getLogger(__name__)

__all__ = ["LIBRARY_INFO_KEYS", "TRIAL_COLUMNS", "StoreError", "TrialRow", "TrialStore",
           "cell_digests"]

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
        CHECK (status IN ('started', 'measured', 'failed', 'interrupted')),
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
    library_digest TEXT
);
CREATE INDEX IF NOT EXISTS trials_campaign ON trials (campaign, role, search, status);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

#: Columns added after the first schema, with their SQL types: a store without them is
#: migrated when opened (``ALTER TABLE ... ADD COLUMN``; old rows read NULL).
_ADDED_COLUMNS: tuple[tuple[str, str], ...] = (
    ("geometry_digest", "TEXT"),
    ("library_digest", "TEXT"),
)
_INDEX_LIBRARY = ("CREATE INDEX IF NOT EXISTS trials_library "
                  "ON trials (library_digest, role, search, status)")
#: The schema version written to ``meta`` (1: the first; 2: the digests).
SCHEMA_VERSION = 2

#: Entries of a cell's description, besides its geometry, that decide how a pour turns
#: out: a library poured with other values of them is another cell's library.
LIBRARY_INFO_KEYS = ("bottle", "liquid")

TRIAL_COLUMNS: tuple[str, ...] = (
    "id", "trial_id", "campaign", "role", "search", "target_g", "tol_g", *PARAM_COLUMNS,
    "cell", "cell_config", "simulated", "software_version", "status", "result_status",
    "reason", "measured_g", "scale_state", "tracking_error_rad", "plan_digest",
    "plan_duration_s", "timings_s", "owner_host", "owner_pid", "created_ns",
    "trial_started_ns", "trial_finished_ns", "completed_ns", "geometry_digest",
    "library_digest",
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
    def params(self) -> tuple[float, ...]:
        return tuple(float(self.values[c]) for c in PARAM_COLUMNS)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class TrialStore:
    """``with TrialStore(path) as store: row = store.begin(...); store.complete(row, o)``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._db: sqlite3.Connection | None = None
        self.recovered: list[str] = []
        """trial_ids marked ``interrupted`` when this store was opened."""

    # -- lifecycle -------------------------------------------------------------------
    def open(self) -> Self:
        if self._db is not None:
            return self
        if self.path.parent and not self.path.parent.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            db = sqlite3.connect(self.path, timeout=30.0, isolation_level=None,
                                 check_same_thread=False)
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the trial store {self.path}: {exc}") from exc
        try:
            db.row_factory = sqlite3.Row
            mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode != "wal":
                raise StoreError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")
            db.execute("PRAGMA synchronous=FULL")
            db.execute("PRAGMA foreign_keys=ON")
            db.executescript(_SCHEMA)
            self._migrate(db)
        except sqlite3.DatabaseError as exc:
            db.close()
            raise StoreError(f"{self.path} is not a usable trial store: {exc}") from exc
        except BaseException:
            db.close()
            raise
        self._db = db
        resources.track(self, "trial-store", str(self.path))
        self._recover()
        return self

    def _migrate(self, db: sqlite3.Connection) -> None:
        """Add the columns a store of an older schema lacks (its rows keep their values;
        the new columns read NULL)."""
        have = {r["name"] for r in db.execute("PRAGMA table_info(trials)")}
        missing = [(c, t) for c, t in _ADDED_COLUMNS if c not in have]
        if missing:
            with self._tx(db):
                for col, sql_type in missing:
                    db.execute(f"ALTER TABLE trials ADD COLUMN {col} {sql_type}")
            log.info("trial store %s: migrated to schema %d (added %s)", self.path,
                     SCHEMA_VERSION, ", ".join(c for c, _ in missing))
        db.execute(_INDEX_LIBRARY)
        db.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?) "
                   "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                   (json.dumps(SCHEMA_VERSION),))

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
            self.db.execute("COMMIT" if exc_type is None else "ROLLBACK")

    @staticmethod
    def _tx(db: sqlite3.Connection) -> TrialStore._Tx:
        return TrialStore._Tx(db)

    def _recover(self) -> None:
        """Mark ``started`` rows of processes that are gone as ``interrupted``."""
        host = socket.gethostname()
        with self._tx(self.db) as db:
            rows = db.execute(
                "SELECT trial_id, owner_host, owner_pid FROM trials WHERE status = 'started'"
            ).fetchall()
            dead = [r["trial_id"] for r in rows
                    if r["owner_host"] == host and (r["owner_pid"] == os.getpid()
                                                    or not _pid_alive(r["owner_pid"]))]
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

    # -- writes ----------------------------------------------------------------------
    def begin(self, *, trial_id: str, params: Sequence[float], cell: dict[str, Any],
              simulated: bool, role: str, campaign: str | None = None,
              search: str | None = None, target_g: float | None = None,
              tol_g: float | None = None) -> str:
        """Insert a ``started`` row (committed before returning); its trial_id.

        ``target_g`` and ``tol_g``, when given, must be finite and > 0 (:class:`StoreError`
        naming the value otherwise), except that a ``target_g`` of exactly 0 is no target
        (the link's :class:`~drivers.link.messages.TrialRequest` has no null: a library
        pour's request says 0 g) and is recorded as NULL; the cell's digests are taken
        from ``cell`` (see :func:`cell_digests`)."""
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
        values = {
            "trial_id": trial_id, "campaign": campaign, "role": role, "search": search,
            "target_g": target_g, "tol_g": tol_g, **dict(zip(PARAM_COLUMNS, p, strict=True)),
            "cell": str(cell.get("name", "")),
            "cell_config": jsonio.dumps(cell, sort_keys=True),
            "simulated": int(bool(simulated)), "software_version": __version__,
            "status": "started", "owner_host": socket.gethostname(), "owner_pid": os.getpid(),
            "created_ns": time.time_ns(), "geometry_digest": geometry_digest,
            "library_digest": library_digest,
        }
        cols = ", ".join(values)
        marks = ", ".join("?" for _ in values)
        try:
            with self._tx(self.db) as db:
                db.execute(f"INSERT INTO trials ({cols}) VALUES ({marks})", list(values.values()))
        except sqlite3.IntegrityError as exc:
            raise StoreError(f"trial {trial_id!r} is already in the store: {exc}") from exc
        return trial_id

    def complete(self, trial_id: str, outcome: TrialOutcome) -> None:
        """Record the :class:`~baxter_pour.trial.TrialOutcome` of a started trial."""
        measured = outcome.ok and outcome.measured_g is not None
        err = outcome.tracking_error_rad
        dur = outcome.plan_duration_s
        self._finish(trial_id, {
            "status": "measured" if measured else "failed",
            "result_status": str(outcome.status.value),
            "reason": outcome.reason or None,
            "measured_g": outcome.measured_g if measured else None,
            "scale_state": outcome.scale_state or None,
            "tracking_error_rad": err if err == err else None,
            "plan_digest": outcome.plan_digest or None,
            "plan_duration_s": dur if dur == dur else None,
            "timings_s": jsonio.dumps(outcome.timings_s),
            "trial_started_ns": outcome.started_ns or None,
            "trial_finished_ns": outcome.finished_ns or None,
        })

    def fail(self, trial_id: str, reason: str) -> None:
        """Record that a started trial failed without an outcome (cell or link error)."""
        log.warning("trial %s failed without an outcome: %s", trial_id, reason)
        self._finish(trial_id, {"status": "failed", "result_status": "failed",
                                "reason": reason})

    def _finish(self, trial_id: str, values: dict[str, Any]) -> None:
        values = {**values, "completed_ns": time.time_ns()}
        sets = ", ".join(f"{k} = ?" for k in values)
        with self._tx(self.db) as db:
            cur = db.execute(f"UPDATE trials SET {sets} WHERE trial_id = ? AND status = 'started'",
                             [*values.values(), trial_id])
            if cur.rowcount != 1:
                row = db.execute("SELECT status FROM trials WHERE trial_id = ?",
                                 (trial_id,)).fetchone()
                raise StoreError(
                    f"trial {trial_id!r} cannot be completed: "
                    + ("not in the store" if row is None else f"its status is {row['status']!r}")
                )

    def set_meta(self, key: str, value: Any) -> None:
        with self._tx(self.db) as db:
            db.execute("INSERT INTO meta (key, value) VALUES (?, ?) "
                       "ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                       (key, jsonio.dumps(value)))

    def get_meta(self, key: str, default: Any = None) -> Any:
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return default if row is None else json.loads(row["value"])

    # -- reads -----------------------------------------------------------------------
    def trials(self, *, campaign: str | None = None, role: str | None = None,
               search: str | None = None, status: str | None = None,
               library_digest: str | None = None) -> list[TrialRow]:
        """Trials in insertion order, filtered by every argument that is not None."""
        where, args = [], []
        for col, val in (("campaign", campaign), ("role", role), ("search", search),
                         ("status", status), ("library_digest", library_digest)):
            if val is not None:
                where.append(f"{col} = ?")
                args.append(val)
        sql = "SELECT * FROM trials" + (" WHERE " + " AND ".join(where) if where else "")
        return [TrialRow(dict(r)) for r in self.db.execute(sql + " ORDER BY id", args)]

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

    def _count_by(self, column: str, role: str) -> dict[str | None, int]:
        if column not in ("library_digest", "geometry_digest"):
            raise StoreError(f"cannot count trials by {column!r}")
        rows = self.db.execute(
            f"SELECT {column} AS d, COUNT(*) AS n FROM trials WHERE role = ? AND "
            f"status = 'measured' GROUP BY {column} ORDER BY MIN(id)", (role,))
        return {r["d"]: int(r["n"]) for r in rows}

    def _rows(self) -> Iterator[dict[str, Any]]:
        for r in self.db.execute("SELECT * FROM trials ORDER BY id"):
            yield dict(r)

    def export_csv(self, path: str | Path) -> Path:
        p = Path(path)
        with p.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=TRIAL_COLUMNS)
            w.writeheader()
            for r in self._rows():
                w.writerow(r)
        return p

    def export_json(self, path: str | Path) -> Path:
        p = Path(path)
        rows = []
        for r in self._rows():
            r["cell_config"] = json.loads(r["cell_config"])
            r["timings_s"] = json.loads(r["timings_s"]) if r["timings_s"] else None
            r["simulated"] = bool(r["simulated"])
            rows.append(r)
        return jsonio.write_json(p, {"store": str(self.path), "trials": rows})
