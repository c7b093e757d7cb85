"""The scale as a link node: readings on ``pour/<cell>/scale/weight`` (every reading,
faults included, with its state), tare/zero/clear on the ``pour/<cell>/scale/tare``
queryable (:class:`~drivers.link.messages.TareRequest` →
:class:`~drivers.link.messages.TareReply`).

While a trial runs (:meth:`ScaleNode.trial_running`, entered by the cell around each
trial) the queryable refuses every request with a reply saying so: only the trial's own
controller may tare then, and it does so in process, on the driver. A request already
being carried out when the trial starts is not undone, but its tare changes the tare
identity the trial compares every reading with, so that trial aborts instead of
measuring (:mod:`baxter_pour.trial`).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from typing import Self

import zenoh

from drivers.errors import ScaleError
from drivers.link import MessageError, keys
from drivers.link.messages import TareReply, TareRequest, WeightReading, decode, encode
from drivers.link.session import STATE_QOS, LinkSession
from drivers.scale.driver import ScaleConfig, ScaleDriver

__all__ = ["ScaleNode"]

# Refusals and faults are logged by the driver; the node logs what reaches it.
logger = logging.getLogger(__name__)


class ScaleNode:
    def __init__(self, config: ScaleConfig, session: LinkSession, cell: str,
                 on_reading: Callable[[WeightReading], None] | None = None, *,
                 receive_thread: bool = True,
                 stamp_ns: Callable[[], int] = time.time_ns,
                 serve_device: Callable[[], AbstractContextManager[object]] | None = None
                 ) -> None:
        """``on_reading``: also called (receive thread) with every reading published.
        ``receive_thread=False``: the owner calls ``node.driver.poll()`` (see
        :class:`ScaleDriver`, also for ``serve_device``). ``stamp_ns()``: the readings'
        stamps (ns; default the wall clock)."""
        self.session = session
        self.on_reading = on_reading
        self.cell = keys.validate_name(cell, "cell")
        self.driver = ScaleDriver(config, on_reading=self._publish,
                                  receive_thread=receive_thread, stamp_ns=stamp_ns,
                                  serve_device=serve_device)
        self.published = 0
        self._trial: str | None = None
        self._trial_lock = threading.Lock()
        self.tares_refused = 0
        """Tare requests refused because a trial was running."""

    @contextlib.contextmanager
    def trial_running(self, what: str) -> Iterator[None]:
        """While the block runs, refuse every tare, zero and clear asked over the link
        (``what``: the trial, named in the refusal)."""
        with self._trial_lock:
            self._trial = what
        try:
            yield
        finally:
            with self._trial_lock:
                self._trial = None

    def start(self) -> Self:
        self._pub = self.session.publisher(keys.scale_weight(self.cell), STATE_QOS)
        self._qbl = self.session.queryable(keys.scale_tare(self.cell), self._on_tare)
        self.driver.connect()
        return self

    def close(self) -> None:
        self.driver.close()
        if self.session.is_open:
            self.session.undeclare(self._qbl)
            self.session.undeclare(self._pub)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _publish(self, reading: WeightReading) -> None:
        self._pub.put(encode(reading))
        self.published += 1
        if self.on_reading is not None:
            self.on_reading(reading)

    def _on_tare(self, query: zenoh.Query) -> None:
        payload = query.payload
        try:
            req = decode(payload.to_bytes() if payload is not None else b"", TareRequest)
        except MessageError as exc:
            logger.warning("scale node %s: malformed tare request rejected: %s", self.cell, exc)
            query.reply_err(str(exc).encode())
            return
        with self._trial_lock:
            trial = self._trial
            if trial is not None:
                self.tares_refused += 1
        if trial is not None:
            detail = (f"{req.action} refused: {trial} is running on cell {self.cell}; only "
                      "the trial's own controller may tare, zero or clear the scale until "
                      "it ends")
            logger.warning("scale node %s: %s", self.cell, detail)
            query.reply(query.key_expr, encode(TareReply(req.action, False, detail)))
            return
        action = {"tare": self.driver.tare, "zero": self.driver.zero,
                  "clear": self.driver.clear_tare}[req.action]
        try:
            r = action(req.timeout_s)
            reply = TareReply(req.action, True, f"confirmed at {r.grams:.2f} g (seq {r.seq})")
        except ScaleError as exc:
            reply = TareReply(req.action, False, str(exc))
        query.reply(query.key_expr, encode(reply))
