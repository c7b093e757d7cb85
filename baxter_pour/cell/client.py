"""The client side of a cell's services: wait for a cell to appear and ask who it is
(:func:`wait_for_info`, :func:`describe_cell`), request a trial (:func:`request_trial`),
turn a link result back into the executor's outcome (:func:`outcome_from_result`)."""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import time
from collections.abc import Sequence
from typing import Any

import msgspec

from baxter_pour.cell.operator import confirm_command
from baxter_pour.cell.service import CellPreparing
from baxter_pour.errors import CellError, CellUnreachable, ExitCode
from baxter_pour.store import RECORDING_EXTRA
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link import KeyNameError, MessageError, SessionError, keys
from drivers.link.messages import (
    CellInfo,
    HomeReply,
    OperatorConfirm,
    OperatorStatus,
    TrialRequest,
    TrialResult,
    decode_json,
    encode_json,
)
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

#: The node that serves a cell's trials and identity (``baxter-pour cell``).
CONTROLLER_NODE = "controller"
#: A trial refused because the cell is between pours names this error kind.
_PREPARING = CellPreparing.__name__

__all__ = ["TrialExpired", "cells_alive", "confirm_operator", "describe_cell",
           "operator_status", "outcome_from_result", "request_home", "request_trial",
           "unreachable", "wait_for_info", "wait_for_queryable", "wait_until_ready"]


class TrialExpired(CellError):
    """The cell did not start the trial: its deadline passed while it waited (nothing
    moved; the pour may be asked for again). The cell did not serve it in time: exit 3."""

    exit_code = ExitCode.UNREACHABLE


def cells_alive(session: LinkSession, *, timeout_s: float = 0.5) -> list[str]:
    """The cells with a controller alive among the peers ``session`` reaches, sorted."""
    found: set[str] = set()
    for reply in session.raw.liveliness().get(keys.alive_any_cell(), timeout=timeout_s):
        if reply.ok is not None:
            key = str(reply.ok.key_expr)
            with contextlib.suppress(KeyNameError):
                if keys.node_of_alive(key) == CONTROLLER_NODE:
                    found.add(keys.cell_of_alive(key))
    return sorted(found)


def unreachable(session: LinkSession, cell: str, reason: str, waited_s: float,
                wait_option: str) -> CellUnreachable:
    """The error of a cell not found: ``no cell NAME at ENDPOINTS: why within S s``, and
    the cells that are there instead, if any."""
    endpoints = ", ".join(session.config.connect) or "no --connect endpoint"
    others = [c for c in cells_alive(session) if c != cell]
    there = (f"; cells there: {', '.join(others)} (pass --cell {others[0]}?)" if others
             else f" (start one with `baxter-pour cell --sim --cell {cell}`, or wait longer "
                  f"with {wait_option} S)")
    log.info("cell %s unreachable at %s after %.1f s: %s", cell, endpoints, waited_s, reason)
    return CellUnreachable(f"no cell {cell} at {endpoints}: {reason} within {waited_s:.1f} s"
                           f"{there}")


def request_trial(session: LinkSession, cell: str, req: TrialRequest, *,
                  timeout_s: float = 120.0) -> TrialResult:
    """Ask ``cell`` for one trial over the link and wait up to ``timeout_s`` for its
    result. A request without a deadline gets one: now + ``timeout_s`` (wall clock), so
    the cell never starts the pour after this client stopped waiting. A cell between
    pours (moving home, waiting for the operator) refuses at once with
    :class:`~baxter_pour.cell.service.CellPreparing`: this waits until it is ready
    (:func:`wait_until_ready`, logging what the operator must do) and asks again.

    :class:`TrialExpired` if the cell answers that the deadline passed before it could
    start; :class:`~drivers.link.SessionError` on no reply or an error reply (e.g. the
    cell is busy)."""
    own_deadline = req.deadline_ns is None
    while True:
        if own_deadline:
            req = msgspec.structs.replace(
                req, deadline_ns=time.time_ns() + round(timeout_s * 1e9))
        try:
            reply = session.query(keys.trial(cell), encode_json(req), timeout_s=timeout_s)
            break
        except SessionError as exc:
            if _PREPARING not in str(exc):
                raise
            # The cell is between pours (moving home, or the operator empties the cup and
            # refills the bottle): wait for it, however long the operator takes, then ask
            # again (with a fresh deadline when it is ours).
            wait_until_ready(session, cell)
    result = decode_json(reply, TrialResult)
    if result.status == "expired":
        log.warning("cell %s: trial %s expired: %s", cell, req.trial_id, result.detail)
        raise TrialExpired(f"cell {cell}: trial {req.trial_id} was not started: "
                           f"{result.detail}")
    return result


def operator_status(session: LinkSession, cell: str, *,
                    timeout_s: float = 5.0) -> OperatorStatus:
    """What ``cell`` is doing between pours (``pour/<cell>/operator/status``)."""
    return decode_json(session.query(keys.operator_status(cell), timeout_s=timeout_s),
                       OperatorStatus)


def wait_until_ready(session: LinkSession, cell: str, *, poll_s: float = 0.5,
                     timeout_s: float = math.inf) -> OperatorStatus:
    """Block until ``cell`` is ready for a trial (its operator status says ``ready``),
    polling every ``poll_s``; the wait for the operator is logged with what to do (once
    per step). :class:`~drivers.link.SessionError` if the cell stops answering or
    ``timeout_s`` passes."""
    t0 = time.monotonic()
    said = ""
    while True:
        st = operator_status(session, cell)
        if st.state == "ready":
            if said:
                log.info("cell %s is ready again after %.1f s", cell, time.monotonic() - t0)
            return st
        if st.state == "waiting" and st.step_id != said:
            said = st.step_id
            log.warning("cell %s waits for the operator (%s): %s; confirm at the cell or "
                        "run `%s`", cell, st.reason, st.instructions, confirm_command(cell))
        if time.monotonic() - t0 > timeout_s:
            raise SessionError(f"cell {cell} still {st.state} after {timeout_s} s")
        time.sleep(poll_s)


def confirm_operator(session: LinkSession, cell: str, *, operator: str = "",
                     step_id: str = "", timeout_s: float = 5.0) -> OperatorStatus:
    """Answer ``cell``'s operator step (``pour/<cell>/operator/confirm``): the step
    confirmed; :class:`~drivers.link.SessionError` naming why if the cell refuses (e.g.
    nothing to confirm)."""
    reply = session.query(keys.operator_confirm(cell),
                          encode_json(OperatorConfirm(step_id=step_id, operator=operator)),
                          timeout_s=timeout_s)
    return decode_json(reply, OperatorStatus)


def request_home(session: LinkSession, cell: str, *, timeout_s: float = 120.0) -> HomeReply:
    """Ask ``cell`` to move its arm home (``pour/<cell>/home``, after any running trial)."""
    return decode_json(session.query(keys.home(cell), timeout_s=timeout_s), HomeReply)


def describe_cell(session: LinkSession, cell: str, *, timeout_s: float = 5.0) -> CellInfo:
    """The identity a running cell gives of itself (``pour/<cell>/info``), checked to be
    the cell asked for (:class:`CellError` otherwise)."""
    reply = session.query(keys.cell_info(cell), timeout_s=timeout_s)
    try:
        info = decode_json(reply, CellInfo)
    except MessageError as exc:
        raise CellError(f"cell {cell!r} sent an undecodable info record: {exc}") from exc
    if info.name != cell:
        log.error("cell %s: answered as cell %r (%s)", cell, info.name, info.summary())
        raise CellError(f"asked for cell {cell!r}, but {info.name!r} answered "
                        f"({info.summary()})")
    return info


def wait_for_queryable(session: LinkSession, key: str, timeout_s: float) -> bool:
    """Block until a queryable serves ``key`` (True) or ``timeout_s`` passes (False).

    A query nobody serves returns at once with no reply, so waiting by querying in a loop
    spins; a querier's matching status changes when a matching queryable appears."""
    querier = session.raw.declare_querier(key)
    events: queue.Queue[bool] = queue.Queue()
    listener = querier.declare_matching_listener(lambda status: events.put(status.matching))
    try:
        status: Any = querier.matching_status  # a MatchingStatus (zenoh 1.10's stub: bool)
        if status.matching:
            return True
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if events.get(timeout=max(deadline - time.monotonic(), 0.0)):
                    return True
            except queue.Empty:
                return False
    finally:
        listener.undeclare()
        querier.undeclare()


def wait_for_info(session: LinkSession, cell: str, timeout_s: float, *,
                  wait_option: str = "--connect-timeout") -> CellInfo:
    """Wait up to ``timeout_s`` for ``cell`` to serve its info record, then ask for it.

    :class:`~baxter_pour.errors.CellUnreachable` (exit 3) if nothing serves it by then,
    naming the cell, the endpoints tried and the time waited."""
    t0 = time.monotonic()
    key = keys.cell_info(cell)
    if wait_for_queryable(session, key, timeout_s):
        remaining = timeout_s - (time.monotonic() - t0)
        try:
            return describe_cell(session, cell, timeout_s=max(remaining, 2.0))
        except SessionError as exc:  # it went away again, or answered with an error
            reason = f"{key} found but its query failed: {exc}"
    else:
        reason = f"nothing served {key}"
    raise unreachable(session, cell, reason, time.monotonic() - t0, wait_option)


def outcome_from_result(result: TrialResult, params: Sequence[float]) -> TrialOutcome:
    """The executor's :class:`TrialOutcome` as seen through the link
    (:class:`TrialExpired` for a trial the cell never started); the result's
    ``recording`` is in its ``extras`` as :data:`~baxter_pour.store.RECORDING_EXTRA`."""
    if result.status == "expired":
        raise TrialExpired(f"trial {result.trial_id} was not started: {result.detail}")
    return TrialOutcome(
        status=TrialStatus(result.status), reason=result.detail,
        params=tuple(float(v) for v in params), measured_g=result.measured_g,
        scale_state=result.scale_state,
        tracking_error_rad=(result.tracking_error_rad
                            if result.tracking_error_rad is not None else float("nan")),
        plan_digest=result.plan_digest,
        plan_duration_s=(result.plan_duration_s
                         if result.plan_duration_s is not None else float("nan")),
        started_ns=result.started_ns, finished_ns=result.finished_ns,
        timings_s=dict(result.timings_s), simulated=result.simulated,
        deviations=tuple(result.deviations), bottle_left_g=result.bottle_left_g,
        bottle_left_se_g=result.bottle_left_se_g,
        # The cell's recording of it (None: none), for the store's row (TrialStore.complete).
        extras={RECORDING_EXTRA: result.recording},
    )
