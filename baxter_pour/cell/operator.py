"""The operator step between pours on a real cell: "empty the cup, refill the bottle,
confirm", blocking until someone confirms.

:class:`OperatorDesk` is the cell's side. :meth:`OperatorDesk.wait_for_operator` blocks
the cell (its trial worker) until the step is confirmed, from either place:

- the terminal the cell runs in, when its stdin is a terminal: press Enter;
- over Zenoh: ``pour/<cell>/operator/confirm`` (a queryable; ``baxter-pour confirm
  --cell NAME`` sends an :class:`~drivers.link.messages.OperatorConfirm`), so a campaign
  running on another host waits for the operator at the robot.

``pour/<cell>/operator/status`` answers what the cell is doing between pours
(:class:`~drivers.link.messages.OperatorStatus`: ready, preparing — moving home — or
waiting, with the instructions), which is how a client learns that the cell waits for the
operator rather than timing out. The wait is logged (WARNING) with what to do, and again
every :data:`REMIND_S` seconds while it lasts.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
import uuid
from collections.abc import Callable
from typing import Self, TextIO

import zenoh

from baxter_pour.errors import CellError
from drivers.link import MessageError, keys
from drivers.link.messages import OperatorConfirm, OperatorStatus, decode_json, encode_json
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["INSTRUCTIONS", "REMIND_S", "OperatorDesk", "confirm_command"]

#: What the operator does between two pours of a real cell.
INSTRUCTIONS = "empty the cup, refill the bottle, then confirm"
#: While the cell waits, the log says so again this often, s.
REMIND_S = 60.0
#: How often a waiting cell looks at its terminal, s.
_POLL_S = 0.2


def confirm_command(cell: str) -> str:
    """The command line that answers a cell's operator step from anywhere on the link."""
    return f"baxter-pour confirm --cell {cell}"


class OperatorDesk:
    """The operator step of cell ``cell``: serves its status and confirm keys on
    ``session`` (if any) and reads Enter from ``terminal`` (if it is a terminal; default
    none). ``state`` is what :attr:`status` reports between steps (the cell sets
    ``preparing`` while it moves home)."""

    def __init__(self, cell: str, session: LinkSession | None = None, *,
                 terminal: TextIO | None = None) -> None:
        self.cell = keys.validate_name(cell, "cell")
        self.session = session
        self.terminal = terminal
        self._cv = threading.Condition()
        self._state = "ready"
        self._step: OperatorStatus | None = None
        self._confirmed_by = ""
        self._closed = False
        self._entities: list[zenoh.Queryable] = []
        self.steps_confirmed = 0
        #: Called with the step when a wait starts (progress displays, tests); must not
        #: block.
        self.on_wait: Callable[[OperatorStatus], None] | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> Self:
        if self.session is not None and not self._entities:
            self._entities = [
                self.session.queryable(keys.operator_status(self.cell), self._on_status),
                self.session.queryable(keys.operator_confirm(self.cell), self._on_confirm),
            ]
        self._closed = False
        return self

    def cancel(self) -> None:
        """End a wait for the operator (it raises :class:`CellError`): the cell is
        closing."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def close(self) -> None:
        self.cancel()
        entities, self._entities = self._entities, []
        if self.session is not None and self.session.is_open:
            for e in entities:
                self.session.undeclare(e)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state -------------------------------------------------------------------------
    @property
    def status(self) -> OperatorStatus:
        """What the cell is doing now (the pending step while it waits)."""
        with self._cv:
            return self._step or OperatorStatus(cell=self.cell, state=self._state)

    def set_state(self, state: str) -> None:
        """``ready`` or ``preparing`` (between steps)."""
        with self._cv:
            self._state = state
            OperatorStatus(cell=self.cell, state=state)  # validates the name

    def busy(self) -> str:
        """Why the cell cannot take a trial now ("" when it can): preparing the next pour
        or waiting for the operator, with what to do."""
        st = self.status
        if st.state == "waiting":
            return (f"cell {self.cell} is waiting for the operator ({st.reason}): "
                    f"{st.instructions} (press Enter at the cell or run "
                    f"`{confirm_command(self.cell)}`)")
        if st.state == "preparing":
            return f"cell {self.cell} is preparing the next pour (moving home)"
        return ""

    # -- the step ----------------------------------------------------------------------
    def wait_for_operator(self, reason: str, *, instructions: str = INSTRUCTIONS) -> str:
        """Block until the operator confirms the step (Enter on the terminal, or over
        Zenoh); returns who confirmed. :class:`CellError` if the desk closes first."""
        step = OperatorStatus(cell=self.cell, state="waiting", step_id=uuid.uuid4().hex[:16],
                              instructions=instructions, reason=reason,
                              since_ns=time.time_ns())
        with self._cv:
            self._step, self._confirmed_by = step, ""
        where = "press Enter here, or run" if self._tty() else "run"
        log.warning("cell %s waits for the operator (%s): %s; %s `%s`", self.cell, reason,
                    instructions, where, confirm_command(self.cell))
        if self.on_wait is not None:
            self.on_wait(step)
        if self._tty():
            assert self.terminal is not None
            print(f"cell {self.cell}: {instructions}; press Enter when done", flush=True)
        t0 = last_said = time.monotonic()
        try:
            while True:
                with self._cv:
                    if self._confirmed_by:
                        who = self._confirmed_by
                        break
                    if self._closed:
                        raise CellError(f"cell {self.cell}: closed while waiting for the "
                                        f"operator ({reason})")
                    if not self._tty():
                        self._cv.wait(timeout=_POLL_S)
                if self._tty() and self._enter_pressed():
                    self.confirm(step.step_id, "terminal")
                now = time.monotonic()
                if now - last_said >= REMIND_S:
                    last_said = now
                    log.warning("cell %s still waits for the operator (%.0f s): %s; run `%s`",
                                self.cell, now - t0, instructions, confirm_command(self.cell))
        finally:
            with self._cv:
                self._step = None
        self.steps_confirmed += 1
        log.info("cell %s: operator step confirmed by %s after %.1f s", self.cell, who,
                 time.monotonic() - t0)
        return who

    def confirm(self, step_id: str = "", operator: str = "") -> OperatorStatus:
        """Confirm the pending step (``step_id`` "" = whichever is pending); the status
        confirmed. :class:`CellError` if nothing waits or another step does."""
        with self._cv:
            step = self._step
            if step is None or self._confirmed_by:
                raise CellError(f"cell {self.cell}: nothing to confirm (the cell is "
                                f"{self._state}, not waiting for the operator)")
            if step_id and step_id != step.step_id:
                raise CellError(f"cell {self.cell}: step {step_id} is not the pending one "
                                f"({step.step_id})")
            self._confirmed_by = operator or "anonymous"
            self._cv.notify_all()
            return OperatorStatus(cell=step.cell, state="waiting", step_id=step.step_id,
                                  instructions=step.instructions, reason=step.reason,
                                  since_ns=step.since_ns, confirmed_by=self._confirmed_by)

    # -- the terminal ------------------------------------------------------------------
    def _tty(self) -> bool:
        t = self.terminal
        return t is not None and not t.closed and t.isatty()

    def _enter_pressed(self) -> bool:
        assert self.terminal is not None
        ready, _, _ = select.select([self.terminal], [], [], _POLL_S)
        if ready:
            self.terminal.readline()
            return True
        return False

    # -- the link ----------------------------------------------------------------------
    def _on_status(self, query: zenoh.Query) -> None:
        try:
            with contextlib.suppress(zenoh.ZError):
                query.reply(query.key_expr, encode_json(self.status))
        finally:
            query.drop()

    def _on_confirm(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            try:
                req = decode_json(payload.to_bytes() if payload is not None else b"",
                                  OperatorConfirm)
                confirmed = self.confirm(req.step_id, req.operator)
            except (MessageError, CellError) as exc:
                log.warning("cell %s: operator confirmation refused: %s", self.cell, exc)
                with contextlib.suppress(zenoh.ZError):
                    query.reply_err(f"cell {self.cell}: {exc}".encode())
                return
            with contextlib.suppress(zenoh.ZError):
                query.reply(query.key_expr, encode_json(confirmed))
        finally:
            query.drop()
