"""Learning campaigns: the initial random library, searches for targets, the paper's
Fig. 2 and Fig. 3 protocols. Every pour goes through the trial service over Zenoh and is
recorded in the :class:`~baxter_pour.store.TrialStore` before it is requested.

Resuming: a library draw or a search pour is identified in the store by its campaign,
role and search key. On restart the measured (and failed) rows are replayed in order and
the campaign goes on from there; a row left ``started`` by a killed process is
``interrupted``, is not a measurement, and the deterministic learner proposes that pour
again. So nothing is lost and nothing is counted twice.

Counting pours of a search: the measured pours of that search (0 when the library already
holds a hit, as in the paper). A failed trial (e.g. a scale fault) is retried once with the
same parameters; a second failure ends the search as failed with the reason.
"""

from __future__ import annotations

import contextlib
import json
import math
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from baxter_pour.store import TrialStore
from baxter_pour.trial import TrialOutcome
from drivers.link.messages import TrialRequest
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.tilt import TILT_PARAM_BOUNDS, TILT_PARAM_NAMES

__all__ = [
    "CampaignError",
    "LibraryConfig",
    "LinkRunner",
    "SearchOutcome",
    "embedded_sim_cell",
    "ensure_library",
    "run_search",
]

FloatArray = NDArray[np.float64]


class CampaignError(Exception):
    """A campaign that cannot run (bad protocol or arguments, a store from elsewhere)."""


class TrialRunner(Protocol):
    """Runs one pour somewhere and returns its outcome."""

    cell: str

    def describe(self) -> dict[str, Any]: ...

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: dict[str, str | float | int | bool]) -> TrialOutcome: ...


class LinkRunner:
    """Pours through a cell's trial service over a :class:`LinkSession`."""

    def __init__(self, session: LinkSession, cell: str, *, timeout_s: float = 300.0) -> None:
        self.session = session
        self.cell = cell
        self.timeout_s = timeout_s
        self._info: dict[str, Any] | None = None

    def describe(self) -> dict[str, Any]:
        from baxter_pour.cell import describe_cell

        if self._info is None:
            self._info = describe_cell(self.session, self.cell)
        return self._info

    def run(self, trial_id: str, params: Sequence[float], target_g: float,
            options: dict[str, str | float | int | bool]) -> TrialOutcome:
        from baxter_pour.cell import outcome_from_result, request_trial

        req = TrialRequest(trial_id=trial_id, tilt=[float(v) for v in params],
                           target_g=float(target_g), options=options)
        result = request_trial(self.session, self.cell, req, timeout_s=self.timeout_s)
        return outcome_from_result(result, params)


@contextlib.contextmanager
def embedded_sim_cell(name: str = "sim", *, seed: int = 0,
                      executor_config: Any = None) -> Iterator[LinkRunner]:
    """A simulated cell served in this process on a loopback Zenoh session, and a
    :class:`LinkRunner` whose own session reaches it through Zenoh (the embedded default
    of ``baxter-pour learn``)."""
    from baxter_pour.cell import CellController, SimCell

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
        _wait_for_cell(runner)
        yield runner


def _wait_for_cell(runner: LinkRunner, timeout_s: float = 10.0) -> None:
    """Block until the cell answers its info query (the link is up), or raise."""
    from drivers.link import SessionError

    deadline_tries = max(1, int(timeout_s / 0.5))
    last: Exception | None = None
    for _ in range(deadline_tries):
        try:
            runner._info = None
            from baxter_pour.cell import describe_cell

            runner._info = describe_cell(runner.session, runner.cell, timeout_s=0.5)
            return
        except SessionError as exc:  # no reply yet: the peers are still connecting
            last = exc
    raise CampaignError(f"cell {runner.cell!r} did not answer within {timeout_s} s: {last}")


# --------------------------------------------------------------------------- recording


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


def _fmt_params(x: Sequence[float]) -> str:
    short = ("t_f", "rate_f", "t_s", "t_r", "rate_r")
    return " ".join(f"{n}={v:.3f}" for n, v in zip(short, x, strict=True))


# --------------------------------------------------------------------------- library


@dataclass(frozen=True)
class LibraryConfig:
    """The initial random library.

    ``pours``: random pours to draw (the paper: 40); ``keep``: if set, draw until this
    many are kept instead (at most ``max_pours``). A pour is dropped when it poured
    nothing (``measured_g < nothing_g``) or everything (``measured_g > everything_g``), as
    the paper dropped pours of 0 or all 450 g. ``seed``: the draws' random stream.
    """

    name: str = "library"
    pours: int = 40
    keep: int | None = None
    max_pours: int = 400
    nothing_g: float = 5.0
    everything_g: float = 440.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.pours < 1 or self.max_pours < 1:
            raise CampaignError(f"library pours ({self.pours}) and max_pours "
                                f"({self.max_pours}) must be >= 1")
        if self.keep is not None and self.keep < 1:
            raise CampaignError(f"library keep must be >= 1, got {self.keep}")
        if not 0 <= self.nothing_g < self.everything_g:
            raise CampaignError(f"need 0 <= nothing_g ({self.nothing_g}) < everything_g "
                                f"({self.everything_g})")

    def draws(self) -> FloatArray:
        rng = np.random.default_rng(self.seed)
        lo, hi = TILT_PARAM_BOUNDS[:, 0], TILT_PARAM_BOUNDS[:, 1]
        n = self.max_pours if self.keep is not None else self.pours
        return np.asarray(lo + rng.random((n, len(lo))) * (hi - lo), dtype=float)

    def kept(self, grams: float) -> bool:
        return self.nothing_g <= grams <= self.everything_g


@dataclass
class Library:
    X: FloatArray
    y: FloatArray
    drawn: int
    dropped: int
    failed: int


def ensure_library(store: TrialStore, runner: TrialRunner, config: LibraryConfig, *,
                   campaign: str, say: Callable[[str], None] = print) -> Library:
    """The library of ``campaign`` in the store, drawing (or resuming) the missing pours."""
    draws = config.draws()
    done: dict[int, TrialOutcome | None] = {}
    X: list[FloatArray] = []
    y: list[float] = []
    dropped = failed = 0

    def account(i: int, grams: float | None) -> None:
        nonlocal dropped, failed
        if grams is None:
            failed += 1
        elif config.kept(grams):
            X.append(draws[i])
            y.append(grams)
        else:
            dropped += 1

    for row in store.trials(campaign=campaign, role="library"):
        if row["status"] in ("measured", "failed"):
            i = int(str(row["search"]).removeprefix("draw-"))
            if i not in done:
                done[i] = None
                account(i, row["measured_g"] if row["status"] == "measured" else None)

    def finished() -> bool:
        if config.keep is not None:
            return len(X) >= config.keep or len(done) >= len(draws)
        return len(done) >= len(draws)

    if not finished():
        total = config.keep if config.keep is not None else len(draws)
        unit = "kept" if config.keep is not None else "pours"
        with tqdm(total=total, initial=len(X) if config.keep else len(done),
                  desc=f"library {config.name}", unit=unit, leave=False) as bar:
            for i in range(len(draws)):
                if finished():
                    break
                if i in done:
                    continue
                out = recorded_trial(store, runner, draws[i].tolist(), role="library",
                                     campaign=campaign, search=f"draw-{i}", target_g=None,
                                     tol_g=None)
                done[i] = out
                before = len(X)
                account(i, out.measured_g if out.ok else None)
                if config.keep is None or len(X) > before:
                    bar.update(1)
                state = ("kept" if len(X) > before else
                         f"failed: {out.reason}" if not out.ok else "dropped")
                bar.write(f"library pour {i + 1:3d}: {_fmt_params(draws[i].tolist())} -> "
                          + (f"{out.measured_g:6.1f} g" if out.ok and out.measured_g is not None
                             else "   --  ") + f"  {state}")
    lib = Library(np.array(X).reshape(-1, draws.shape[1]), np.array(y), len(done), dropped,
                  failed)
    say(f"library {config.name!r}: {len(lib.y)} pours kept of {lib.drawn} drawn "
        f"({lib.dropped} dropped as nothing/everything, {lib.failed} failed)")
    if len(lib.y) < 2:
        raise CampaignError(
            f"the library has only {len(lib.y)} usable pours of {lib.drawn}: draw more "
            f"(--library-pours or --library-keep)"
        )
    return lib


# --------------------------------------------------------------------------- search


def make_learner(method: str, tol_g: float) -> Any:
    from learner import GreedyGPRLearner, LocalModelLearner

    if method == "local":
        # e_max = tol: a move is saturated where its error bound reaches the tolerance.
        # The bound also covers the neighbourhood's leave-one-out errors: on the simulated
        # cell's 37-pour library (12 targets, tol 10/20/30 g) that took 0.42/0.33/0.08
        # pours per target against 0.67/0.58/0.17 for the annulus alone (which suits the
        # synthetic Schwefel benchmark better; see LocalModelLearner).
        return LocalModelLearner(TILT_PARAM_BOUNDS, e_max=tol_g, bound_data="annulus+loo")
    if method == "gpr":
        return GreedyGPRLearner(TILT_PARAM_BOUNDS, tol_g)
    raise CampaignError(f"unknown method {method!r}: use local or gpr")


@dataclass
class SearchOutcome:
    """One target's search: ``pours`` measured new pours, ``success`` a hit within tol."""

    method: str
    target_g: float
    tol_g: float
    pours: int
    success: bool
    best_g: float | None
    best_params: list[float] | None
    library_size: int
    failed_trials: int = 0
    reason: str = ""
    history_g: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_search(store: TrialStore, runner: TrialRunner, X0: FloatArray, y0: FloatArray, *,
               target_g: float, tol_g: float, method: str, campaign: str, search: str,
               max_pours: int = 20, show: bool = True) -> SearchOutcome:
    """Pour until one lands within ``tol_g`` of ``target_g`` (or ``max_pours``), resuming
    the pours of ``search`` already in the store."""
    X = np.array(X0, dtype=float).reshape(-1, TILT_PARAM_BOUNDS.shape[0])
    Y = np.array(y0, dtype=float)
    history: list[float] = []
    failures = consecutive_failures = 0
    reason = ""
    for row in store.trials(campaign=campaign, role="search", search=search):
        if row["status"] == "measured":
            X = np.vstack([X, row.params])
            Y = np.append(Y, float(row["measured_g"]))
            history.append(float(row["measured_g"]))
            consecutive_failures = 0
        elif row["status"] == "failed":
            failures += 1
            consecutive_failures += 1
            reason = str(row["reason"])

    def result(success: bool, why: str = "") -> SearchOutcome:
        k = int(np.argmin(np.abs(Y - target_g))) if len(Y) else -1
        return SearchOutcome(method, target_g, tol_g, len(history), success,
                             float(Y[k]) if k >= 0 else None,
                             X[k].tolist() if k >= 0 else None, len(y0), failures, why,
                             history)

    learner = make_learner(method, tol_g)
    from learner import LearnerError

    while True:
        if len(Y) and np.min(np.abs(Y - target_g)) <= tol_g:
            return result(True)
        if consecutive_failures >= 2:
            return result(False, f"two failed trials in a row; last: {reason}")
        if len(history) >= max_pours:
            return result(False, f"no pour within {tol_g} g after {max_pours} pours")
        try:
            x = [float(v) for v in np.asarray(learner.propose(X, Y, target_g), dtype=float)]
        except LearnerError as exc:
            return result(False, f"learner stopped: {exc}")
        out = recorded_trial(store, runner, x, role="search", campaign=campaign,
                             search=search, target_g=target_g, tol_g=tol_g)
        if not out.ok or out.measured_g is None:
            failures += 1
            consecutive_failures += 1
            reason = out.reason
            if show:
                tqdm.write(f"  {search} pour {len(history) + 1}: {_fmt_params(x)} -> "
                           f"{out.status.value}: {out.reason}")
            continue
        consecutive_failures = 0
        g = float(out.measured_g)
        X = np.vstack([X, x])
        Y = np.append(Y, g)
        history.append(g)
        if show:
            tqdm.write(f"  {search} pour {len(history)}: {_fmt_params(x)} -> {g:6.1f} g "
                       f"(error {g - target_g:+6.1f} g)")


# --------------------------------------------------------------------------- protocols


def fig2_targets(n: int = 12, low_g: float = 100.0, high_g: float = 400.0) -> list[float]:
    return [float(v) for v in np.linspace(low_g, high_g, n)]


def summary_table(searches: Sequence[SearchOutcome]) -> list[dict[str, Any]]:
    """Per method and tolerance: targets, hits, mean/max pours."""
    rows = []
    keys = sorted({(s.method, s.tol_g) for s in searches})
    for method, tol in keys:
        group = [s for s in searches if s.method == method and s.tol_g == tol]
        pours = [s.pours for s in group]
        rows.append({"method": method, "tol_g": tol, "targets": len(group),
                     "hits": sum(s.success for s in group),
                     "mean_pours": float(np.mean(pours)), "max_pours": int(np.max(pours))})
    return rows


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.2f}" if not math.isnan(v) else "-"
        return str(v)

    body = [[cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(b[i]) for b in body)) if body else len(c)
              for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.rjust(w) for v, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


def run_fig2(store: TrialStore, runner: TrialRunner, library: LibraryConfig, *,
             campaign: str, methods: Sequence[str], tols_g: Sequence[float],
             targets_g: Sequence[float], max_pours: int) -> dict[str, Any]:
    lib = ensure_library(store, runner, library, campaign=campaign, say=tqdm.write)
    searches: list[SearchOutcome] = []
    jobs = [(m, tol, tg) for m in methods for tol in tols_g for tg in targets_g]
    with tqdm(jobs, desc="fig2 searches", unit="target") as bar:
        for method, tol, target in bar:
            bar.set_postfix_str(f"{method} tol={tol:g} target={target:.0f}")
            s = run_search(store, runner, lib.X, lib.y, target_g=target, tol_g=tol,
                           method=method, campaign=campaign,
                           search=f"fig2/{method}/tol={tol:g}/target={target:.1f}",
                           max_pours=max_pours)
            searches.append(s)
            bar.write(f"{method} tol {tol:g} g target {target:.1f} g: {s.pours} pours, "
                      + ("hit" if s.success else f"MISS ({s.reason})")
                      + (f", best {s.best_g:.1f} g" if s.best_g is not None else ""))
    return {"protocol": "fig2", "campaign": campaign, "library": asdict(library),
            "library_kept": len(lib.y), "library_drawn": lib.drawn,
            "library_grams": lib.y.tolist(), "targets_g": list(targets_g),
            "tols_g": list(tols_g), "methods": list(methods), "max_pours": max_pours,
            "searches": [s.to_dict() for s in searches], "summary": summary_table(searches)}


def run_fig3(store: TrialStore, runner: TrialRunner, library: LibraryConfig, *,
             campaign: str, methods: Sequence[str], tol_g: float, targets_g: Sequence[float],
             repeats: int, max_pours: int) -> dict[str, Any]:
    """The long-term variant: the targets in turn, every earlier pour kept in the
    library; ``repeats`` times from the initial library again."""
    lib = ensure_library(store, runner, library, campaign=campaign, say=tqdm.write)
    searches: list[dict[str, Any]] = []
    jobs = [(m, r) for m in methods for r in range(repeats)]
    with tqdm(total=len(jobs) * len(targets_g), desc="fig3 searches", unit="target") as bar:
        for method, rep in jobs:
            X, Y = lib.X.copy(), lib.y.copy()
            for target in targets_g:
                s = run_search(store, runner, X, Y, target_g=target, tol_g=tol_g,
                               method=method, campaign=campaign,
                               search=f"fig3/{method}/rep={rep}/target={target:.1f}",
                               max_pours=max_pours)
                d = s.to_dict()
                d["repeat"] = rep
                searches.append(d)
                # Keep every pour of this search (measured ones) for the next target.
                for row in store.trials(campaign=campaign, role="search",
                                        search=f"fig3/{method}/rep={rep}/target={target:.1f}",
                                        status="measured"):
                    X = np.vstack([X, row.params])
                    Y = np.append(Y, float(row["measured_g"]))
                bar.update(1)
                bar.write(f"{method} rep {rep} target {target:.1f} g (library {s.library_size})"
                          f": {s.pours} pours" + ("" if s.success else f" MISS ({s.reason})"))
    summary = fig3_bins(searches, tol_g=tol_g)
    return {"protocol": "fig3", "campaign": campaign, "library": asdict(library),
            "library_kept": len(lib.y), "library_drawn": lib.drawn, "tol_g": tol_g,
            "targets_g": list(targets_g), "repeats": repeats, "methods": list(methods),
            "max_pours": max_pours, "searches": searches, "summary": summary}


def fig3_bins(searches: Sequence[dict[str, Any]], *, tol_g: float,
              bins: int = 3) -> list[dict[str, Any]]:
    """The paper's Fig. 3 summary: per method, the searches ordered by the library size
    they started with, cut into at most ``bins`` groups of nearly equal count, each with
    its size range and mean pours. Searches that started with the same library size stay
    in one group (sizes repeat: a target the library already hits adds no pour), so there
    may be fewer groups than ``bins``; quantile or equal-width edges would leave some empty.
    """
    summary = []
    for method in dict.fromkeys(str(s["method"]) for s in searches):
        group = sorted((s for s in searches if s["method"] == method),
                       key=lambda s: int(s["library_size"]))
        n = len(group)
        chunks: list[list[dict[str, Any]]] = [[]]
        for i, s in enumerate(group):
            chunks[-1].append(s)
            last_of_size = i + 1 == n or int(group[i + 1]["library_size"]) != int(
                s["library_size"])
            if last_of_size and (i + 1) >= len(chunks) * n / bins and i + 1 < n:
                chunks.append([])
        for chosen in chunks:
            sizes = [int(s["library_size"]) for s in chosen]
            summary.append({"method": method, "tol_g": tol_g,
                            "library_from": min(sizes), "library_to": max(sizes),
                            "targets": len(chosen),
                            "hits": sum(bool(s["success"]) for s in chosen),
                            "mean_pours": float(np.mean([s["pours"] for s in chosen]))})
    return summary


# --------------------------------------------------------------------------- plots


def plot_fig2(report: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = report["methods"]
    tols = report["tols_g"]
    targets = report["targets_g"]
    colours = ["0.6", "tab:blue", "tab:green", "tab:orange", "tab:red"]
    fig, axes = plt.subplots(len(methods), 1, figsize=(10, 3.2 * len(methods)), squeeze=False)
    for ax, method in zip(axes[:, 0], methods, strict=True):
        width = 0.8 / len(tols)
        for j, tol in enumerate(tols):
            pours = [next(s["pours"] for s in report["searches"]
                          if s["method"] == method and s["tol_g"] == tol
                          and abs(s["target_g"] - t) < 1e-6) for t in targets]
            xs = np.arange(len(targets)) + (j - (len(tols) - 1) / 2) * width
            c = colours[j % len(colours)]
            ax.bar(xs, pours, width, color=c, label=f"{tol:g} g (mean {np.mean(pours):.2f})")
            ax.axhline(float(np.mean(pours)), color=c, ls="--", lw=1)
        ax.set_xticks(np.arange(len(targets)), [f"{t:.0f}" for t in targets])
        ax.set_xlabel("target (g)")
        ax.set_ylabel("pours to reach target")
        ax.set_title(f"{method}: library of {report['library_kept']} pours")
        ax.legend(title="tolerance", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_fig3(report: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    methods = report["methods"]
    offset = 0.25
    for k, method in enumerate(methods):
        shift = (k - (len(methods) - 1) / 2) * offset
        # The bin means as bars spanning each bin's library sizes, as in the paper.
        for b in (b for b in report["summary"] if b["method"] == method):
            lo, hi = b["library_from"] - 0.4 + shift, b["library_to"] + 0.4 + shift
            ax.bar((lo + hi) / 2, b["mean_pours"], hi - lo, color=f"C{k}", alpha=0.25,
                   edgecolor=f"C{k}")
            ax.annotate(f"{b['mean_pours']:.2f}", ((lo + hi) / 2, b["mean_pours"]),
                        textcoords="offset points", xytext=(0, 3), ha="center",
                        fontsize=8, color=f"C{k}")
        # One point per (library size, pours), sized and labelled by how many targets.
        counts = Counter((int(s["library_size"]), int(s["pours"]))
                         for s in report["searches"] if s["method"] == method)
        ax.scatter([x + shift for x, _ in counts], [y for _, y in counts],
                   s=[30 * c for c in counts.values()], color=f"C{k}",
                   label=f"{method}: targets", zorder=3)
        for (x, y), c in counts.items():
            if c > 1:
                ax.annotate(f"x{c}", (x + shift, y), textcoords="offset points",
                            xytext=(6, 4), fontsize=8, color=f"C{k}")
    ax.set_xlabel("library size when the target starts (pours)")
    ax.set_ylabel("pours to reach target")
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(bottom=0)
    n = len(report["targets_g"])
    ax.set_title(f"long-term learning: {n} targets x {report['repeats']} repeats, "
                 f"tolerance {report['tol_g']:g} g (bars: bin means)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(report: dict[str, Any], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    name = report["protocol"]
    paths = [out / f"{name}.json"]
    paths[0].write_text(json.dumps(report, indent=1))
    plot = plot_fig2 if name == "fig2" else plot_fig3
    paths.append(plot(report, out / f"{name}.png"))
    return paths


PARAM_NAMES = TILT_PARAM_NAMES
