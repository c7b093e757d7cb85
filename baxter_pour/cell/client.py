"""The client side of a cell's trial service: request a trial, ask for the cell's
description, turn a link result back into the executor's outcome."""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import Any

from baxter_pour.errors import CellError
from baxter_pour.trial import TrialOutcome, TrialStatus
from drivers.link import keys
from drivers.link.messages import TrialRequest, TrialResult, decode_json, encode_json
from drivers.link.session import LinkSession

log = logging.getLogger(__name__)

__all__ = ["describe_cell", "outcome_from_result", "request_trial"]


def request_trial(session: LinkSession, cell: str, req: TrialRequest, *,
                  timeout_s: float = 120.0) -> TrialResult:
    """Ask ``cell`` for one trial over the link and wait for its result."""
    reply = session.query(keys.trial(cell), encode_json(req), timeout_s=timeout_s)
    return decode_json(reply, TrialResult)


def describe_cell(session: LinkSession, cell: str, *, timeout_s: float = 5.0) -> dict[str, Any]:
    """The description a running cell controller gives of itself."""
    reply = session.query(keys.cell_info(cell), timeout_s=timeout_s)
    try:
        info = json.loads(reply)
    except ValueError as exc:
        raise CellError(f"cell {cell!r} sent an undecodable description: {exc}") from exc
    if not isinstance(info, dict):
        raise CellError(f"cell {cell!r} sent a description that is not an object: {info!r}")
    return info


def outcome_from_result(result: TrialResult, params: Sequence[float]) -> TrialOutcome:
    """The executor's :class:`TrialOutcome` as seen through the link."""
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
    )
