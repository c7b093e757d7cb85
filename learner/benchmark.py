"""The synthetic benchmark of the paper's Fig. 1(b), as plain functions.

Protocol (section IV-A): ``size`` random samples uniform in [-1, 1]^n (seeded), 51
targets spread uniformly over the range of their scores, and for each target a search
from that same initial set until a sample lies within ``tol``; the measure is the mean
number of new evaluations (0 when an initial sample already hits). One learner serves all
targets of a (method, size, seed) cell, so the local-model learner reuses the models of
the shared initial set.

Noisy variant (issue 15): with ``noise_std > 0`` every evaluation, the initial samples'
included, is the function plus Gaussian noise of that standard deviation (score units,
like ``tol``), from seeded streams that depend on the seed and the target, never on the
method (every method sees the same noise); a hit is a *measured* score within ``tol``, as
on the cell. ``rule="new-pour"`` counts only a new evaluation as a hit (the paper's rule,
the default, counts an initial sample within ``tol`` as 0). ``noise_std = 0`` and the
paper's rule are the noise-free benchmark, drawn and run exactly as before.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from learner.functions import pour_like, rastrigin, schwefel, sum_of_sines
from learner.local import LocalModelLearner
from learner.local_models import ModelOptions
from learner.search import Learner, search

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

FUNCTIONS: dict[str, Callable[[FloatArray], FloatArray]] = {
    "schwefel": schwefel,
    "rastrigin": rastrigin,
    "sum_of_sines": sum_of_sines,
    "pour": pour_like,
}

#: Targets of a function whose initial scores' range is the wrong place for them: the pour
#: campaign's targets lie over 100-400 g of the 450 g bottle, clear of the plateaus at
#: nothing and everything (issue 15).
TARGET_RANGES: dict[str, tuple[float, float]] = {"pour": (100.0 / 450.0, 400.0 / 450.0)}

Rule = Literal["paper", "new-pour"]
#: The counting rules: the paper's (an initial hit counts 0) and issue 15's new pour only.
RULES: tuple[Rule, ...] = ("paper", "new-pour")


def _gp(cls_name: str) -> Callable[[FloatArray, float, int], Learner]:
    """The factory of the GP baseline ``learner.gpr.<cls_name>`` (scikit-learn, about a
    second to import, is loaded on first use: the method names cost nothing)."""

    def make(bounds: FloatArray, tol: float, seed: int) -> Learner:
        from learner import gpr

        cls: Callable[..., Learner] = getattr(gpr, cls_name)
        return cls(bounds, tol, seed=seed)

    return make


#: Method name -> factory(bounds, tol, seed) of a learner.
METHODS: dict[str, Callable[[FloatArray, float, int], Learner]] = {
    "local": lambda bounds, tol, seed: LocalModelLearner(bounds, e_max=tol),
    "local-paper": lambda bounds, tol, seed: LocalModelLearner(
        bounds,
        e_max=tol,
        loo_fitness="sum",
        divergence="quadratic",
        selection="bound",
        line_slope="lstsq",
        annulus_factor=2.0,
        options=ModelOptions(slope="plane"),  # eq. (3): the paper's plane
    ),
    # The issue-15 learner (plane slopes, selection "bound_plus_miss", tangent moves), the
    # baseline of issue 16's moves.
    "local-bpm": lambda bounds, tol, seed: LocalModelLearner(
        bounds, e_max=tol, selection="bound_plus_miss", curve_moves="never",
        options=ModelOptions(slope="plane")),
    "local-full": lambda bounds, tol, seed: LocalModelLearner(bounds, e_max=tol, incremental=False),
    # Noise-aware (issue 15): told the benchmark's noise when it has one (run_cell), as a
    # campaign is told its cell's calibrated spread; noise-free it is the plain learner.
    # Issue 15's noise rules were measured with selection "bound_plus_miss": pinned.
    "local-noise": lambda bounds, tol, seed: LocalModelLearner(
        bounds, e_max=tol, noise_std=None, selection="bound_plus_miss"),
    "gpr": _gp("GreedyGPRLearner"),
    "gpr-line": _gp("SingleParameterGPRLearner"),
    "gpr-mean": _gp("MeanToTargetGPRLearner"),
    "gpr-trust": _gp("TrustRegionGPRLearner"),
}

#: The GP baselines among :data:`METHODS` (the pour campaigns compare against the best).
GPR_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m.startswith("gpr"))


@dataclass(frozen=True)
class Cell:
    """One (method, size, seed) cell of the benchmark."""

    method: str
    size: int
    seed: int
    n_targets: int
    tol: float
    max_iter: int
    function: str = "schwefel"
    dim: int = 5
    noise_std: float = 0.0
    rule: Rule = "paper"
    #: The local learners' slope estimator (:attr:`~learner.local_models.ModelOptions.slope`)
    #: instead of their own; None keeps theirs. ``local-paper`` always keeps the paper's.
    slope: str | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0, got {self.noise_std!r}")
        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {', '.join(RULES)}, got {self.rule!r}")


@dataclass
class CellResult:
    """Per-target outcomes of one cell."""

    cell: Cell
    iterations: list[int] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    proposal_s: list[float] = field(default_factory=list)
    one_shot_misses: int = 0


def initial_set(
    size: int, seed: int, dim: int, function: str, noise_std: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """The seeded initial samples in [-1, 1]^dim and their (measured) scores."""
    rng = np.random.default_rng(seed)
    X0 = rng.uniform(-1.0, 1.0, size=(size, dim))
    y0 = FUNCTIONS[function](X0)
    if noise_std > 0:
        y0 = y0 + noise_std * _noise_stream(seed).standard_normal(size)
    return X0, y0


#: Labels of the noise streams, apart from the initial points' stream (``seed`` alone).
_INITIAL_NOISE, _SEARCH_NOISE = 1, 2


def _noise_stream(seed: int, target: int | None = None) -> np.random.Generator:
    """The noise of the initial set (``target`` None) or of one target's search: seeded by
    the cell's seed and the target's index, not the method."""
    key = [seed, _INITIAL_NOISE] if target is None else [seed, _SEARCH_NOISE, target]
    return np.random.default_rng(key)


def targets_for(y0: FloatArray, n_targets: int, function: str | None = None) -> FloatArray:
    """``n_targets`` targets spread uniformly over the range of the initial scores (or over
    the function's :data:`TARGET_RANGES` entry)."""
    lo, hi = TARGET_RANGES.get(function or "", (float(np.min(y0)), float(np.max(y0))))
    return np.linspace(lo, hi, n_targets)


def make_learner(cell: Cell) -> Learner:
    """The cell's learner, with the cell's slope estimator for the local learners (not
    ``local-paper``, whose behaviour is the paper's)."""
    bounds = np.tile([-1.0, 1.0], (cell.dim, 1))
    learner = METHODS[cell.method](bounds, cell.tol, cell.seed)
    if (cell.slope is not None and isinstance(learner, LocalModelLearner)
            and cell.method != "local-paper"):
        learner.options = dataclasses.replace(learner.options, slope=cell.slope)  # type: ignore[arg-type]
    return learner


def diagnose_cell(cell: Cell) -> dict[str, object]:
    """The slope diagnosis (:func:`learner.diagnostics.diagnose_first_moves`) of the first
    moves of a local learner's cell: its figures and the cell's keys (noise-free only)."""
    from learner.diagnostics import diagnose_first_moves

    X0, y0 = initial_set(cell.size, cell.seed, cell.dim, cell.function)
    learner = make_learner(cell)
    if not isinstance(learner, LocalModelLearner):
        raise TypeError(f"the slope diagnosis needs a local-model learner, not {cell.method!r}")
    summary, _ = diagnose_first_moves(learner, FUNCTIONS[cell.function], X0, y0,
                                      targets_for(y0, cell.n_targets, cell.function), cell.tol)
    return {"method": cell.method, "size": cell.size, "seed": cell.seed,
            "slope": learner.options.slope, **summary.as_dict()}


def run_cell(cell: Cell, targets: slice | list[int] | None = None) -> CellResult:
    """Run every target of one cell (or the ``targets`` indices or slice of them)."""
    X0, y0 = initial_set(cell.size, cell.seed, cell.dim, cell.function, cell.noise_std)
    learner = make_learner(cell)
    if isinstance(learner, LocalModelLearner) and learner.noise_std is None:
        learner.noise_std = cell.noise_std  # the known noise, not an estimate (0: none)
    fn = FUNCTIONS[cell.function]
    new_only = cell.rule == "new-pour"

    out = CellResult(cell)
    all_targets = targets_for(y0, cell.n_targets, cell.function)
    picked = np.arange(all_targets.size)[slice(None) if targets is None else targets]
    for k in picked.tolist():
        t = float(all_targets[k])
        noise = _noise_stream(cell.seed, k) if cell.noise_std > 0 else None

        def f(x: FloatArray, noise: np.random.Generator | None = noise) -> float:
            z = float(fn(x[None, :])[0])
            return z if noise is None else z + cell.noise_std * float(noise.standard_normal())

        res = search(f, X0, y0, t, cell.tol, learner=learner, max_iter=cell.max_iter,
                     new_only=new_only)
        out.iterations.append(res.iterations)
        out.success.append(res.success)
        out.proposal_s.extend(res.proposal_s)
        out.one_shot_misses += int(new_only or np.min(np.abs(y0 - t)) > cell.tol)
    return out


def cells(
    methods: list[str], sizes: list[int], seeds: int, n_targets: int, tol: float, max_iter: int,
    function: str = "schwefel", dim: int = 5, noise_std: float = 0.0, rule: Rule = "paper",
    slope: str | None = None,
) -> Iterator[Cell]:
    for method in methods:
        for size in sizes:
            for seed in range(seeds):
                yield Cell(method, size, seed, n_targets, tol, max_iter, function, dim,
                           noise_std, rule, slope)


def summarise(results: list[CellResult]) -> dict[str, object]:
    """The ``learner.json`` document: one row per (method, size), the one-shot limits, and
    per size the best GP baseline run (``best_gpr``: the :data:`GPR_METHODS` row of fewest
    mean iterations, ties to the first in :data:`METHODS` order). Every other method's row
    gains ``vs_best_gpr`` (its mean iterations over that best GP's) and
    ``vs_one_shot_limit`` (over the size's one-shot limit), None where the divisor is 0
    or no GP ran."""
    rows: list[dict[str, Any]] = []
    keys = sorted({(r.cell.method, r.cell.size) for r in results}, key=lambda k: (k[0], k[1]))
    for method, size in keys:
        rs = [r for r in results if (r.cell.method, r.cell.size) == (method, size)]
        its = np.concatenate([r.iterations for r in rs])
        ok = np.concatenate([r.success for r in rs])
        ps = np.asarray([t for r in rs for t in r.proposal_s])
        rows.append(
            {
                "method": method,
                "size": size,
                "mean_iterations": float(its.mean()),
                "failures": int((~ok.astype(bool)).sum()),
                "max_iterations": int(its.max()) if its.size else 0,
                # Of the targets that needed an evaluation, the share the first one hit.
                "first_hit_rate": float(np.mean(ok[its >= 1] & (its[its >= 1] == 1)))
                if np.any(its >= 1) else 0.0,
                "proposal_ms_median": float(np.median(ps) * 1e3) if ps.size else 0.0,
                "proposal_ms_p95": float(np.percentile(ps, 95) * 1e3) if ps.size else 0.0,
                "targets": int(its.size),
                "proposals": int(ps.size),
            }
        )
    limits: dict[str, float] = {}
    for size in sorted({r.cell.size for r in results}):
        rs = [r for r in results if r.cell.size == size]
        first = rs[0].cell.method
        rs = [r for r in rs if r.cell.method == first]  # same sets whatever the method
        total = sum(len(r.iterations) for r in rs)
        limits[str(size)] = sum(r.one_shot_misses for r in rs) / total if total else 0.0
    order = {m: k for k, m in enumerate(METHODS)}
    best: dict[str, dict[str, Any]] = {}
    for size in sorted({r["size"] for r in rows}):
        gprs = [r for r in rows if r["size"] == size and r["method"] in GPR_METHODS]
        if gprs:
            b = min(gprs, key=lambda r: (r["mean_iterations"], order[r["method"]]))
            best[str(size)] = {"method": b["method"], "mean_iterations": b["mean_iterations"]}
    for r in rows:
        if r["method"] in GPR_METHODS:
            continue
        bm = float(best[str(r["size"])]["mean_iterations"]) if str(r["size"]) in best else 0.0
        lim = limits[str(r["size"])]
        r["vs_best_gpr"] = float(r["mean_iterations"]) / bm if bm > 0 else None
        r["vs_one_shot_limit"] = float(r["mean_iterations"]) / lim if lim > 0 else None
    return {"results": rows, "one_shot_limit": limits, "best_gpr": best}
