"""Where a campaign's pours run: a cell's trial service over Zenoh (:class:`LinkRunner`,
found by :func:`wait_for_cell`), a simulated cell embedded in this process
(:func:`embedded_sim_cell`), the store's record of every pour (:func:`recorded_trial`), and
the check that a cell is the one its stored library was poured on
(:func:`check_cell_matches_library`)."""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, cast

import msgspec

from baxter_pour.campaign.seeds import NOISE_SEED_OPTION
from baxter_pour.cell import (
    CellController,
    SimCell,
    TrialExpired,
    describe_cell,
    outcome_from_result,
    request_trial,
    wait_for_info,
)
from baxter_pour.cell.recordings import recording_path
from baxter_pour.cell.service import RECORDINGS_DETAIL
from baxter_pour.errors import CampaignError, CellError, CellUnreachable
from baxter_pour.recording.writer import RecordingConfig
from baxter_pour.store import TrialStore, cell_digests
from baxter_pour.trial import ExecutorConfig, TrialOutcome
from drivers.link.errors import LinkError, SessionError
from drivers.link.messages import CellInfo, TrialRequest, TrialResult
from drivers.link.session import (
    LinkSession,
    SessionConfig,
    free_port,
    loopback_endpoint,
)

if TYPE_CHECKING:  # sim is imported when the cell starts
    from baxter_pour.campaign.pool import CellPool
    from sim.config import SimConfig

log = logging.getLogger(__name__)

__all__ = [
    "LinkRunner",
    "TrialRunner",
    "check_cell_matches_library",
    "embedded_sim_cell",
    "expected_recording",
    "format_params",
    "lease",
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
        self._info: CellInfo | None = None
        #: Told of every pour that came back (trial id, parameters, outcome), e.g. the
        #: live view's library; an error in it is logged, never the pour's.
        self.on_outcome: Callable[[str, Sequence[float], TrialOutcome], None] | None = None

    @property
    def info(self) -> CellInfo:
        """The cell's identity (``pour/<cell>/info``; asked once, then cached; see
        :func:`wait_for_cell` to wait for it)."""
        if self._info is None:
            self._info = describe_cell(self.session, self.cell)
        return self._info

    #: How many pours this runner can have in flight at once (one cell: one).
    concurrency = 1

    @contextlib.contextmanager
    def lease(self) -> Iterator[LinkRunner]:
        """The cell for one pour: this runner itself (one cell, nothing to choose; a
        :class:`~baxter_pour.campaign.pool.CellPool` leases one of its cells)."""
        yield self

    def describe(self) -> dict[str, Any]:
        """The cell's description now, as JSON values (what the store records of each
        pour: asked afresh each time, one query, since a cell's details change from trial
        to trial, e.g. a sim's seed; the first one if it does not answer); its identity
        (:attr:`info`) stays the cached one."""
        if self._info is None:
            return dict(msgspec.to_builtins(self.info))
        try:
            info = describe_cell(self.session, self.cell)
        except SessionError as exc:  # the trial itself says whether the cell is gone
            log.warning("cell %s: no fresh description (%s); recording its first one",
                        self.cell, exc)
            info = self._info
        return dict(msgspec.to_builtins(info))

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: Options) -> TrialOutcome:
        req = TrialRequest(trial_id=trial_id, tilt=[float(v) for v in params],
                           target_g=float(target_g), options=options)
        outcome = outcome_from_result(self._request(req), params)
        if self.on_outcome is not None:
            try:
                self.on_outcome(trial_id, params, outcome)
            except Exception:
                log.exception("cell %s: the pour's on_outcome hook failed", self.cell)
        return outcome


    def _request(self, req: TrialRequest) -> TrialResult:
        """The request's round trip (a subclass may time it: the pool's cells do)."""
        return request_trial(self.session, self.cell, req, timeout_s=self.timeout_s)


def wait_for_cell(runner: LinkRunner, timeout_s: float = 10.0) -> CellInfo:
    """Wait up to ``timeout_s`` for the cell to serve its identity and return it (cached
    in the runner); :class:`~baxter_pour.errors.CellUnreachable` if it does not appear,
    :class:`~baxter_pour.errors.CellError` if another cell answers."""
    if runner._info is None:
        runner._info = wait_for_info(runner.session, runner.cell, timeout_s)
        log.info("%s", runner._info.summary())
    return runner._info


def check_cell_matches_library(info: CellInfo | Mapping[str, Any], store: TrialStore) -> None:
    """Refuse (:class:`CampaignError`, exit 2) a cell whose geometry differs from the one
    the store's measured library pours *of the same cell name* were poured on (each row's
    ``geometry_digest``, :func:`~baxter_pour.store.cell_digests` of the cell's info). A
    description without a geometry (a runner that is not a cell) is not checked.

    Not called by the library itself (:func:`~baxter_pour.campaign.library.ensure_library`
    keeps one library per geometry in a store and pours a new one for a changed cell): a
    command that must not do that calls this first."""
    d = dict(msgspec.to_builtins(info) if isinstance(info, CellInfo) else info)
    name = str(d.get("name", ""))
    geometry, _ = cell_digests(d)
    if geometry is None:
        return
    others = Counter(str(row["geometry_digest"])
                     for row in store.trials(role="library", status="measured")
                     if row["cell"] == name and row["geometry_digest"] not in (None, geometry))
    if others:
        listed = ", ".join(f"{g[:8]}… ({n} pours)" for g, n in sorted(others.items()))
        log.warning("cell %s: geometry %s differs from its library's in %s: %s; refused",
                    name, geometry[:8], store.path, listed)
        raise CampaignError(
            f"cell {name} has geometry {geometry[:8]}…, but its library in {store.path} was "
            f"poured on geometry {listed}: pour with the cell it was poured on, or use "
            "another --store")


@contextlib.contextmanager
def embedded_sim_cell(name: str = "sim", *, seed: int = 0,
                      executor_config: ExecutorConfig | None = None,
                      sim_config: SimConfig | None = None,
                      recording: RecordingConfig | None = None,
                      stream_rate_hz: float | None = None) -> Iterator[LinkRunner]:
    """A simulated cell served in this process on a loopback Zenoh session, and a
    :class:`LinkRunner` whose own session reaches it through Zenoh (the embedded default
    of ``baxter-pour learn``). ``sim_config``: the cell's (None: the calibrated cell noise,
    :class:`~baxter_pour.cell.simulated.SimCell`'s default). ``recording``: the cell
    records each trial into ``<recording.directory>/<trial_id>.mcap`` (``learn`` and
    ``campaign`` record beside their store:
    :func:`~baxter_pour.cell.recordings.recordings_beside`); None: nothing recorded.
    ``stream_rate_hz``: publish the arm's and turntable's states as ``cell --sim`` does
    (for ``--view``; None: not published, the sim idles between trials)."""
    port = free_port()
    server = LinkSession(SessionConfig(listen=(loopback_endpoint(port),)),
                         cell=name, node="controller")
    client = LinkSession(SessionConfig(listen=(loopback_endpoint(free_port()),),
                                       connect=(loopback_endpoint(port),)),
                         cell=name, node="campaign")
    with server, SimCell(name, seed=seed, session=server, executor_config=executor_config,
                         sim_config=sim_config, stream_rate_hz=stream_rate_hz) as cell, \
            CellController(cell, server, recording=recording), client:
        runner = LinkRunner(client, name)
        wait_for_cell(runner)
        yield runner


def lease(runner: TrialRunner) -> contextlib.AbstractContextManager[TrialRunner]:
    """The runner that pours one pour of ``runner``: a cell it leases (a
    :class:`~baxter_pour.campaign.pool.CellPool`'s, a :class:`LinkRunner` itself), or the
    runner itself when it has no ``lease()`` (e.g. a test's fake cell)."""
    leased = getattr(runner, "lease", None)
    if leased is None:
        return contextlib.nullcontext(runner)
    return cast("contextlib.AbstractContextManager[TrialRunner]", leased())


def recorded_trial(store: TrialStore, runner: TrialRunner, params: Sequence[float], *,
                   role: str, campaign: str, search: str | None, target_g: float | None,
                   tol_g: float | None, noise_seed: int | None = None) -> TrialOutcome:
    """Lease a cell of ``runner`` (:func:`lease`), record a ``started`` row (with that
    cell's description of this trial: its name in the row's ``cell``), run the pour,
    record its outcome (or the error).

    ``noise_seed``: the pour's noise (:mod:`~baxter_pour.campaign.seeds`), sent in the
    request's options; a simulated cell resets its sim's noise with it.

    A pour whose result never came back is recorded as lost (``failed`` with a
    ``failure_kind`` of ``cell_lost`` when the cell stopped answering, ``link_lost``
    otherwise: a resume redoes it), and the campaign stops: no reply from the cell is a
    :class:`~baxter_pour.errors.CellUnreachable` (exit 3) naming the cell and the trial.
    On a :class:`~baxter_pour.campaign.pool.CellPool` instead, a pour whose cell died,
    left or stopped answering mid-trial is ``interrupted`` (never a measurement), the
    cell dropped from the pool, and the pour poured again on another cell: the same
    parameters and noise seed, a new trial id (so it is counted once).

    The row's ``recording`` is the path the cell will record the trial into, when its
    description advertises its recordings directory (:func:`expected_recording`), set
    before the request goes out; the result's path replaces it when it comes back."""
    from baxter_pour.campaign.pool import CellPool  # the pool stands on this module

    while True:
        with lease(runner) as cell:
            outcome = _recorded_pour(store, cell, params, role=role, campaign=campaign,
                                     search=search, target_g=target_g, tol_g=tol_g,
                                     noise_seed=noise_seed,
                                     pool=runner if isinstance(runner, CellPool) else None)
        if outcome is not None:
            return outcome


def _recorded_pour(store: TrialStore, runner: TrialRunner, params: Sequence[float], *,
                   role: str, campaign: str, search: str | None, target_g: float | None,
                   tol_g: float | None, noise_seed: int | None,
                   pool: CellPool | None) -> TrialOutcome | None:
    """One pour of :func:`recorded_trial` on one cell; None: a pool's cell was lost
    mid-trial (the row interrupted), the pour is to be poured again."""
    trial_id = uuid.uuid4().hex
    info = runner.describe()
    store.begin(trial_id=trial_id, params=params, cell=info,
                simulated=bool(info.get("simulated", False)), role=role, campaign=campaign,
                search=search, target_g=target_g, tol_g=tol_g,
                recording=expected_recording(info, trial_id))
    requested = time.monotonic()
    try:
        options: Options = {"campaign": campaign, "role": role}
        if noise_seed is not None:
            options[NOISE_SEED_OPTION] = int(noise_seed)
        outcome = runner.run(trial_id, params, target_g if target_g is not None else 0.0,
                             options)
    except TrialExpired as exc:  # the cell never started it: nothing moved
        store.expire(trial_id, str(exc))
        raise
    except (SessionError, CellUnreachable) as exc:
        if pool is not None:
            how = pool.cell_failed(runner.cell, exc)
            after_s = time.monotonic() - requested
            # Zenoh ends a query whose queryable vanished at once: "no reply within" the
            # timeout is then not what happened.
            what = (f"its query ended without a reply after {after_s:.1f} s"
                    if "no reply within" in str(exc) else f"{exc} (after {after_s:.1f} s)")
            store.interrupt(trial_id, f"interrupted: cell {runner.cell} {how}: {what}; "
                            f"poured again on another cell of {pool.cell}")
            return None
        if isinstance(exc, CellUnreachable):
            store.fail(trial_id, f"no result: the link was lost: {type(exc).__name__}: "
                       f"{exc}", kind="link_lost")
            raise
        store.fail(trial_id, f"no result: the cell stopped answering: {exc}",
                   kind="cell_lost")
        log.error("cell %s: no result of trial %s (%s); recorded as lost, a resume redoes "
                  "it", runner.cell, trial_id, exc)
        raise CellUnreachable(
            f"cell {runner.cell} gave no result of trial {trial_id} ({exc}): the cell or its "
            "link was lost; the trial is recorded as lost and a resume against a running "
            "cell redoes it") from exc
    except LinkError as exc:
        store.fail(trial_id, f"no result: the link was lost: {type(exc).__name__}: {exc}",
                   kind="link_lost")
        raise
    except BaseException as exc:
        store.fail(trial_id, f"no result: {type(exc).__name__}: {exc}", kind="link_lost")
        raise
    store.complete(trial_id, outcome)
    return outcome


def expected_recording(info: Mapping[str, Any], trial_id: str) -> str | None:
    """Where the cell of description ``info`` (its :class:`CellInfo` as JSON values)
    records trial ``trial_id``, on its host: ``<details.recordings>/<trial_id>.mcap``;
    None when it advertises no recordings directory (then only its result says)."""
    details = info.get("details")
    directory = details.get(RECORDINGS_DETAIL) if isinstance(details, Mapping) else None
    if not isinstance(directory, str) or not directory:
        return None
    try:
        return str(recording_path(directory, trial_id))
    except CellError as exc:  # not a link trial id: the cell refuses it anyway
        log.warning("trial %s: no expected recording path: %s", trial_id, exc)
        return None


def format_params(x: Sequence[float]) -> str:
    """The five tilt parameters, short, for progress lines."""
    short = ("t_f", "rate_f", "t_s", "t_r", "rate_r")
    return " ".join(f"{n}={v:.3f}" for n, v in zip(short, x, strict=True))
