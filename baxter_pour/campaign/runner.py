"""Where a campaign's pours run: a cell's trial service over Zenoh (:class:`LinkRunner`),
a simulated cell embedded in this process (:func:`embedded_sim_cell`), and the store's
record of every pour (:func:`recorded_trial`)."""

from __future__ import annotations

import contextlib
import logging
import uuid
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

from baxter_pour.cell import (
    CellController,
    SimCell,
    describe_cell,
    outcome_from_result,
    request_trial,
)
from baxter_pour.errors import CampaignError
from baxter_pour.store import TrialStore
from baxter_pour.trial import ExecutorConfig, TrialOutcome
from drivers.link import SessionError
from drivers.link.messages import TrialRequest
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint

log = logging.getLogger(__name__)

__all__ = [
    "LinkRunner",
    "TrialRunner",
    "embedded_sim_cell",
    "format_params",
    "recorded_trial",
    "wait_for_cell",
]

#: A trial request's options (JSON scalars).
Options = dict[str, str | float | int | bool]


class TrialRunner(Protocol):
    """Runs one pour somewhere and returns its outcome."""

    cell: str

    def describe(self) -> dict[str, Any]: ...

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: Options) -> TrialOutcome: ...


class LinkRunner:
    """Pours through a cell's trial service over a :class:`LinkSession`."""

    def __init__(self, session: LinkSession, cell: str, *, timeout_s: float = 300.0) -> None:
        self.session = session
        self.cell = cell
        self.timeout_s = timeout_s
        self._info: dict[str, Any] | None = None

    def describe(self, *, timeout_s: float = 5.0) -> dict[str, Any]:
        """The cell's description (asked once, then cached)."""
        if self._info is None:
            self._info = describe_cell(self.session, self.cell, timeout_s=timeout_s)
        return self._info

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: Options) -> TrialOutcome:
        req = TrialRequest(trial_id=trial_id, tilt=[float(v) for v in params],
                           target_g=float(target_g), options=options)
        result = request_trial(self.session, self.cell, req, timeout_s=self.timeout_s)
        return outcome_from_result(result, params)


def wait_for_cell(runner: LinkRunner, timeout_s: float = 10.0) -> None:
    """Block until the cell answers its info query (the link is up), or raise
    :class:`CampaignError`."""
    tries = max(1, int(timeout_s / 0.5))
    last: Exception | None = None
    for attempt in range(tries):
        try:
            runner.describe(timeout_s=0.5)
            return
        except SessionError as exc:  # no reply yet: the peers are still connecting
            last = exc
            log.debug("cell %s: no answer yet (try %d of %d): %s", runner.cell, attempt + 1,
                      tries, exc)
    log.error("cell %s did not answer within %s s: %s", runner.cell, timeout_s, last)
    raise CampaignError(f"cell {runner.cell!r} did not answer within {timeout_s} s: {last}")


@contextlib.contextmanager
def embedded_sim_cell(name: str = "sim", *, seed: int = 0,
                      executor_config: ExecutorConfig | None = None
                      ) -> Iterator[LinkRunner]:
    """A simulated cell served in this process on a loopback Zenoh session, and a
    :class:`LinkRunner` whose own session reaches it through Zenoh (the embedded default
    of ``baxter-pour learn``)."""
    port = free_port()
    server = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)),
                         cell=name, node="controller")
    client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(port),)),
                         cell=name, node="campaign")
    with server, SimCell(name, seed=seed, session=server,
                         executor_config=executor_config) as cell, \
            CellController(cell, server), client:
        runner = LinkRunner(client, name)
        wait_for_cell(runner)
        yield runner


def recorded_trial(store: TrialStore, runner: TrialRunner, params: Sequence[float], *,
                   role: str, campaign: str, search: str | None, target_g: float | None,
                   tol_g: float | None) -> TrialOutcome:
    """Record a ``started`` row, run the pour, record its outcome (or the error)."""
    trial_id = uuid.uuid4().hex
    info = runner.describe()
    store.begin(trial_id=trial_id, params=params, cell=info,
                simulated=bool(info.get("simulated", False)), role=role, campaign=campaign,
                search=search, target_g=target_g, tol_g=tol_g)
    try:
        outcome = runner.run(trial_id, params, target_g if target_g is not None else 0.0,
                             {"campaign": campaign, "role": role})
    except BaseException as exc:
        store.fail(trial_id, f"no result: {type(exc).__name__}: {exc}")
        raise
    store.complete(trial_id, outcome)
    return outcome


def format_params(x: Sequence[float]) -> str:
    """The five tilt parameters, short, for progress lines."""
    short = ("t_f", "rate_f", "t_s", "t_r", "rate_r")
    return " ".join(f"{n}={v:.3f}" for n, v in zip(short, x, strict=True))
