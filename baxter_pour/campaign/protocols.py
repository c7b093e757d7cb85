"""The paper's Baxter protocols: Fig. 2 (targets at several tolerances, each from the
same initial library) and Fig. 3 (the targets in turn, every earlier pour kept), and
their summaries."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from baxter_pour.campaign.library import LibraryConfig, ensure_library
from baxter_pour.campaign.runner import TrialRunner
from baxter_pour.campaign.search import SearchOutcome, run_search
from baxter_pour.errors import CampaignError
from baxter_pour.inputs import at_least, positive_grams
from baxter_pour.progress import note, progress
from baxter_pour.store import TrialStore

log = logging.getLogger(__name__)

__all__ = ["fig2_targets", "fig3_bins", "parse_tols", "run_fig2", "run_fig3",
           "summary_table"]


def fig2_targets(n: int = 12, low_g: float = 100.0, high_g: float = 400.0) -> list[float]:
    """``n`` targets spread evenly over ``[low_g, high_g]`` (``--targets``, ``--low``,
    ``--high``: checked, :class:`CampaignError` naming the value)."""
    at_least("--targets", n, 1)
    low = positive_grams("--low", low_g)
    high = positive_grams("--high", high_g)
    if high < low or (n > 1 and high == low):
        raise CampaignError(f"--low {low:g} g and --high {high:g} g: need low < high "
                            f"for {n} targets")
    return [float(v) for v in np.linspace(low, high, n)]


def parse_tols(text: str) -> list[float]:
    """``--tols``: comma-separated tolerances, grams, each finite and > 0."""
    parts = [t.strip() for t in str(text).split(",") if t.strip()]
    if not parts:
        raise CampaignError(f"--tols {text!r}: give one or more tolerances, grams (e.g. 10,20)")
    return [positive_grams("--tols", t) for t in parts]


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


def run_fig2(store: TrialStore, runner: TrialRunner, library: LibraryConfig, *,
             campaign: str, methods: Sequence[str], tols_g: Sequence[float],
             targets_g: Sequence[float], max_pours: int) -> dict[str, Any]:
    lib = ensure_library(store, runner, library, campaign=campaign)
    searches: list[SearchOutcome] = []
    jobs = [(m, tol, tg) for m in methods for tol in tols_g for tg in targets_g]
    with progress(total=len(jobs), desc="fig2 searches", unit="target") as bar:
        for method, tol, target in jobs:
            bar.set_postfix_str(f"{method} tol={tol:g} target={target:.0f}")
            s = run_search(store, runner, lib.X, lib.y, target_g=target, tol_g=tol,
                           method=method, campaign=campaign,
                           search=f"fig2/{method}/tol={tol:g}/target={target:.1f}",
                           max_pours=max_pours, ids0=lib.trial_ids)
            searches.append(s)
            bar.update(1)
            note(f"{method} tol {tol:g} g target {target:.1f} g: {s.summary()}")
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
    lib = ensure_library(store, runner, library, campaign=campaign)
    searches: list[dict[str, Any]] = []
    jobs = [(m, r) for m in methods for r in range(repeats)]
    with progress(total=len(jobs) * len(targets_g), desc="fig3 searches",
                  unit="target") as bar:
        for method, rep in jobs:
            X, Y, ids = lib.X.copy(), lib.y.copy(), list(lib.trial_ids)
            for target in targets_g:
                s = run_search(store, runner, X, Y, target_g=target, tol_g=tol_g,
                               method=method, campaign=campaign,
                               search=f"fig3/{method}/rep={rep}/target={target:.1f}",
                               max_pours=max_pours, ids0=ids)
                d = s.to_dict()
                d["repeat"] = rep
                searches.append(d)
                # Keep every pour of this search (measured ones) for the next target.
                for row in store.trials(campaign=campaign, role="search",
                                        search=f"fig3/{method}/rep={rep}/target={target:.1f}",
                                        status="measured", library_digest=lib.digest):
                    X = np.vstack([X, row.params])
                    Y = np.append(Y, float(row["measured_g"]))
                    ids.append(str(row["trial_id"]))
                bar.update(1)
                note(f"{method} rep {rep} target {target:.1f} g (library {s.library_size})"
                     f": {s.summary()}")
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
