"""The cell service: a cell's trials on ``pour/<cell>/trial``, its identity on
``pour/<cell>/info``.

:class:`CellController` runs one trial at a time on a worker thread (never on a Zenoh
callback thread), answers each query with the result, records every trial in an optional
:class:`~baxter_pour.store.TrialStore` (``started`` before anything moves), answers
``pour/<cell>/info`` with the cell's :class:`~drivers.link.messages.CellInfo`
(:func:`cell_info`), and holds the liveliness token ``pour/<cell>/alive/controller``
through its session.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import queue
import socket
import threading
from typing import Self

import zenoh

from baxter_pour import __version__
from baxter_pour.cell.interface import Cell
from baxter_pour.store import TrialStore
from drivers import resources
from drivers.link import MessageError, keys
from drivers.link.messages import CellInfo, TrialRequest, TrialResult, decode_json, encode_json
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["CellController", "cell_info", "config_digest"]


def config_digest(cell: Cell) -> str:
    """sha256 of the cell's :meth:`~baxter_pour.cell.interface.Cell.config_record`
    (canonical JSON: sorted keys, values that are not JSON as their ``str``)."""
    text = json.dumps(cell.config_record(), sort_keys=True, separators=(",", ":"),
                      default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cell_info(cell: Cell) -> CellInfo:
    """The identity ``cell`` answers ``pour/<cell>/info`` with (served by this process)."""
    described = cell.describe()
    details = {k: v for k, v in described.items()
               if k not in ("name", "simulated", "geometry")}
    return CellInfo(name=cell.name, simulated=bool(cell.simulated),
                    geometry_digest=cell.geometry.digest(), config_digest=config_digest(cell),
                    version=__version__, host=socket.gethostname(), pid=os.getpid(),
                    geometry=cell.geometry.to_dict(), details=details)


class CellController:
    """Serve ``cell``'s trials on ``pour/<cell>/trial`` through ``session``.

    ``store``: a :class:`~baxter_pour.store.TrialStore` recording every trial served
    (``started`` before the motion, then completed). Trials run one at a time, in arrival
    order, on the controller's worker thread.
    """

    def __init__(self, cell: Cell, session: LinkSession,
                 store: TrialStore | None = None) -> None:
        self.cell = cell
        self.session = session
        self.store = store
        self._queue: queue.Queue[zenoh.Query | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._qbl: zenoh.Queryable | None = None
        self._info: zenoh.Queryable | None = None
        self.served = 0
        self.errors: list[BaseException] = []

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._work, name=f"cell-{self.cell.name}",
                                        daemon=True)
        resources.track(self, "cell-controller", self.cell.name)
        self._thread.start()
        self._qbl = self.session.queryable(keys.trial(self.cell.name), self._queue.put)
        # Last: a client that finds the info queryable finds the trial service too.
        self._info = self.session.queryable(keys.cell_info(self.cell.name), self._on_info)
        log.info("cell %s: serving %s and %s", self.cell.name, keys.trial(self.cell.name),
                 keys.cell_info(self.cell.name))
        return self

    def _on_info(self, query: zenoh.Query) -> None:
        try:
            payload = encode_json(cell_info(self.cell))
        except Exception as exc:  # the client reports it; the cell goes on serving
            log.error("cell %s: cannot describe itself: %s: %s", self.cell.name,
                      type(exc).__name__, exc)
            query.reply_err(f"cell {self.cell.name}: no info: {exc}".encode())
            return
        query.reply(query.key_expr, payload)

    def close(self) -> None:
        if self.session.is_open:
            for entity in (self._qbl, self._info):
                if entity is not None:
                    self.session.undeclare(entity)
        self._qbl = self._info = None
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=60.0)
            self._thread = None
        resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _work(self) -> None:
        while True:
            query = self._queue.get()
            if query is None:
                return
            try:
                self._serve(query)
            except Exception as exc:  # reported to the client, kept for the operator
                log.error("cell %s: trial request failed: %s: %s", self.cell.name,
                          type(exc).__name__, exc)
                self.errors.append(exc)
                with contextlib.suppress(zenoh.ZError):
                    query.reply_err(f"cell {self.cell.name}: {type(exc).__name__}: {exc}"
                                    .encode())
            finally:
                # Dropping the query sends its final response: a client consolidating the
                # replies (Zenoh's default for get) receives the result only then, so this
                # comes before anything else the cell does.
                del query
            try:
                # The next pour gets ready while the result travels.
                self.cell.after_trial()
            except Exception as exc:  # the next trial reports the cell as broken
                log.error("cell %s: after-trial work failed: %s: %s", self.cell.name,
                          type(exc).__name__, exc)
                self.errors.append(exc)

    def _serve(self, query: zenoh.Query) -> None:
        payload = query.payload
        try:
            req = decode_json(payload.to_bytes() if payload is not None else b"", TrialRequest)
        except MessageError as exc:
            log.warning("cell %s: rejected a query that is not a trial request: %s",
                        self.cell.name, exc)
            query.reply_err(f"not a trial request: {exc}".encode())
            return
        result = self.execute(req)
        query.reply(query.key_expr, encode_json(result))
        self.served += 1

    def execute(self, req: TrialRequest) -> TrialResult:
        """Run one requested trial (recorded in the store when there is one)."""
        store = self.store
        log.info("cell %s: trial %s requested (%s)", self.cell.name, req.trial_id,
                 req.options.get("role", "teleop"))
        if store is not None:
            store.begin(
                trial_id=req.trial_id, params=req.tilt, target_g=req.target_g,
                cell=self.cell.describe(), simulated=self.cell.simulated,
                campaign=str(req.options.get("campaign", "")) or None,
                role=str(req.options.get("role", "teleop")),
            )
        try:
            outcome = self.cell.run_trial(req.tilt)
        except BaseException as exc:
            if store is not None:
                store.fail(req.trial_id, f"cell error: {type(exc).__name__}: {exc}")
            raise
        if store is not None:
            store.complete(req.trial_id, outcome)
        return outcome.to_result(req.trial_id)
