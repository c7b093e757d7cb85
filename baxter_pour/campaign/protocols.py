"""The paper's Baxter protocols: Fig. 2 (targets at several tolerances, each from the
same initial library) and Fig. 3 (the targets in turn, every earlier pour kept), over one
or several seeds (each a library seed and a noise stream), and their summaries.

Counting rules (:data:`~baxter_pour.campaign.search.RULES`): ``library`` (the paper's: a
library pour within tolerance reaches the target with 0 pours) and ``new-pour`` (only a
new pour does). A ``new-pour`` run reports both: where the library holds no hit the
library rule pours exactly the same, where it does the library rule counts 0.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Sequence
from dataclasses import asdict, replace
from typing import Any

import numpy as np

from baxter_pour.campaign.dispatch import run_tasks
from baxter_pour.campaign.library import Library, LibraryConfig, ensure_library
from baxter_pour.campaign.runner import TrialRunner
from baxter_pour.campaign.search import (
    GPR_METHODS,
    RULES,
    SearchOutcome,
    counted_under,
    run_search,
)
from baxter_pour.errors import CampaignError
from baxter_pour.inputs import at_least, positive_grams
from baxter_pour.progress import note, progress
from baxter_pour.store import TrialStore

log = logging.getLogger(__name__)

__all__ = ["CONFIDENCE", "fig2_targets", "fig3_bins", "mean_interval", "parse_tols",
           "rules_told", "run_fig2", "run_fig3", "summary_table"]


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


#: The confidence of the reported intervals of the mean pours.
CONFIDENCE = 0.95


def mean_interval(values: Sequence[float]) -> tuple[float, float | None, float | None]:
    """The mean of ``values`` and its two-sided :data:`CONFIDENCE` Student-t interval
    (``mean ± t * sd / sqrt(n)``, sd with n − 1; None with fewer than two values)."""
    from scipy.stats import t as student_t

    v = np.asarray(values, dtype=float)
    mean = float(np.mean(v))
    if len(v) < 2:
        return mean, None, None
    half = float(student_t.ppf(0.5 + CONFIDENCE / 2, len(v) - 1)
                 * np.std(v, ddof=1) / np.sqrt(len(v)))
    return mean, mean - half, mean + half


def rules_told(rule: str) -> list[str]:
    """The rules a run under ``rule`` reports: a ``new-pour`` run tells both (see
    :meth:`SearchOutcome.under`), a ``library`` run only its own."""
    return list(RULES) if rule == "new-pour" else [rule]


def summary_table(searches: Sequence[SearchOutcome | dict[str, Any]],
                  rules: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Per rule, tolerance and method, over every target and seed: ``targets`` (searches),
    ``hits`` within the pours allowed, ``mean_pours`` with its 95 % Student-t interval
    (``ci_low``/``ci_high``; a search that did not hit counts the pours it was allowed,
    its ``max_pours``, as a penalty), ``max_pours`` (the most any search poured),
    ``first_pour_hit_rate`` (of the searches that poured, the fraction whose first pour
    hit), ``library_hit_rate`` (the fraction of targets the library already hit),
    ``one_shot_limit`` (the fewest mean pours any method can take: the fraction of targets
    the library misses under ``library``, 1 under ``new-pour``) and the ratio of
    ``mean_pours`` to the best GP baseline's (``best_gpr``, ``vs_best_gpr``).

    ``rules``: which rules to count by (default: what the searches' own rule tells,
    :func:`rules_told`); a search that cannot tell a rule is left out of its rows."""
    ds = [s.to_dict() if isinstance(s, SearchOutcome) else dict(s) for s in searches]
    if rules is None:
        tells = [set(rules_told(str(d.get("rule", "library")))) for d in ds]
        rules = [r for r in RULES if tells and all(r in t for t in tells)]
    rows = []
    for rule in rules:
        for tol in sorted({float(d["tol_g"]) for d in ds}):
            block: list[dict[str, Any]] = []
            for method in dict.fromkeys(str(d["method"]) for d in ds):
                group = [d for d in ds if d["method"] == method and float(d["tol_g"]) == tol]
                told = [(d, c) for d in group
                        if (c := counted_under(rule, str(d.get("rule", "library")),
                                               int(d["pours"]), bool(d["success"]),
                                               bool(d["library_hit"]))) is not None]
                if not told:
                    continue
                counted = [c for _, c in told]
                # A search that did not hit is charged the pours it was allowed (one the
                # learner gave up on early must not look cheap).
                pours = [p if ok else max(p, int(d.get("max_pours") or p))
                         for d, (p, ok) in told]
                # Of the searches that poured under this rule: did the first pour hit?
                firsts = [bool(d["first_pour_hit"]) for d, (p, _) in told
                          if p > 0 and d.get("first_pour_hit") is not None]
                lib_rate = float(np.mean([bool(d["library_hit"]) for d in group]))
                mean, lo, hi = mean_interval(pours)
                block.append({
                    "rule": rule, "method": method, "tol_g": tol, "targets": len(counted),
                    "hits": sum(ok for _, ok in counted), "mean_pours": mean, "ci_low": lo,
                    "ci_high": hi, "max_pours": int(np.max([p for p, _ in counted])),
                    "first_pour_hit_rate": float(np.mean(firsts)) if firsts else None,
                    "library_hit_rate": lib_rate,
                    "one_shot_limit": 1.0 - lib_rate if rule == "library" else 1.0})
            gprs = [r for r in block if r["method"] in GPR_METHODS]
            best = min(gprs, key=lambda r: r["mean_pours"]) if gprs else None
            for r in block:
                r["best_gpr"] = best["method"] if best else None
                r["vs_best_gpr"] = (r["mean_pours"] / best["mean_pours"]
                                    if best and best["mean_pours"] > 0 else None)
            rows += block
    return rows


def run_fig2(store: TrialStore, runner: TrialRunner, library: LibraryConfig, *,
             campaign: str, methods: Sequence[str], tols_g: Sequence[float],
             targets_g: Sequence[float], max_pours: int, seeds: Sequence[int] | None = None,
             rule: str = "library") -> dict[str, Any]:
    """The Fig. 2 protocol: every target at every tolerance, each from the same initial
    library, for each seed of ``seeds`` (default: the library's own seed): the library of
    that seed and the noise stream of that seed, the same for every method.

    On a runner that pours several at once (:func:`~baxter_pour.campaign.dispatch.
    run_tasks`) the seeds' libraries are poured concurrently, then every (seed, method,
    tolerance, target) search is a task of its own; the report is in the jobs' order
    whatever order they finish in, the same as the sequential run's."""
    seeds = [library.seed] if seeds is None else list(seeds)
    libs = _libraries(store, runner, library, seeds, campaign)
    jobs = [(seed, m, tol, tg) for seed in seeds for m in methods for tol in tols_g
            for tg in targets_g]

    def search(seed: int, method: str, tol: float, target: float) -> SearchOutcome:
        lib = libs[seed]
        return run_search(store, runner, lib.X, lib.y, target_g=target, tol_g=tol,
                          method=method, campaign=campaign,
                          search=f"fig2/{rule}/seed={seed}/{method}/tol={tol:g}/"
                                 f"target={target:.1f}",
                          max_pours=max_pours, ids0=lib.trial_ids, rule=rule,
                          stream=seed, seed=seed)

    with progress(total=len(jobs), desc="fig2 searches", unit="target") as bar:

        def finished(k: int, s: SearchOutcome) -> None:
            seed, method, tol, target = jobs[k]
            bar.set_postfix_str(f"seed {seed} {method} tol={tol:g} target={target:.0f}")
            bar.update(1)
            note(f"seed {seed} {method} tol {tol:g} g target {target:.1f} g: {s.summary()}")

        searches = run_tasks(runner, [functools.partial(search, *job) for job in jobs],
                             on_done=finished, what="fig2-search")
    return {"protocol": "fig2", "campaign": campaign, "library": asdict(library),
            **_library_report(libs), "rule": rule, "rules": rules_told(rule),
            "targets_g": list(targets_g), "tols_g": list(tols_g), "methods": list(methods),
            "max_pours": max_pours, "searches": [s.to_dict() for s in searches],
            "summary": summary_table(searches)}


def _libraries(store: TrialStore, runner: TrialRunner, library: LibraryConfig,
               seeds: Sequence[int], campaign: str) -> dict[int, Library]:
    """Each seed's library (concurrently where the runner can: each seed's draws are its
    own rows), in the seeds' order."""
    if not seeds or len(set(seeds)) != len(seeds):
        raise CampaignError(f"seeds {list(seeds)}: give one or more distinct seeds")
    libs = run_tasks(runner, [functools.partial(ensure_library, store, runner,
                                                replace(library, seed=s), campaign=campaign)
                              for s in seeds], what="library")
    return dict(zip(seeds, libs, strict=True))


def _library_report(libs: dict[int, Library]) -> dict[str, Any]:
    """The libraries in a report: each seed's, and the smallest's size (``library_kept``)
    and draws (``library_drawn``), its grams when there is one seed."""
    per = [{"seed": s, "kept": len(lib.y), "drawn": lib.drawn, "dropped": lib.dropped,
            "failed": lib.failed, "grams": lib.y.tolist()} for s, lib in libs.items()]
    small = min(per, key=lambda d: d["kept"])
    return {"seeds": list(libs), "libraries": per, "library_kept": small["kept"],
            "library_drawn": small["drawn"], "library_grams": small["grams"]}


def run_fig3(store: TrialStore, runner: TrialRunner, library: LibraryConfig, *,
             campaign: str, methods: Sequence[str], tol_g: float, targets_g: Sequence[float],
             repeats: int, max_pours: int, seeds: Sequence[int] | None = None,
             rule: str = "library") -> dict[str, Any]:
    """The long-term variant: the targets in turn, every earlier pour kept in the
    library; ``repeats`` times from the initial library again, for each seed of ``seeds``
    (its library and noise stream; each repeat its own stream). Reported by its own rule
    only: under the other rule the libraries would have grown otherwise.

    Each (seed, method, repeat) chain is a task (:func:`~baxter_pour.campaign.dispatch.
    run_tasks`: concurrent on a runner that pours several at once), its targets in turn
    inside it; the report is in the chains' order, the same as the sequential run's."""
    seeds = [library.seed] if seeds is None else list(seeds)
    libs = _libraries(store, runner, library, seeds, campaign)
    jobs = [(seed, m, r) for seed in seeds for m in methods for r in range(repeats)]
    shown = threading.Lock()  # chains report each target from their own threads

    with progress(total=len(jobs) * len(targets_g), desc="fig3 searches",
                  unit="target") as bar:

        def chain(seed: int, method: str, rep: int) -> list[dict[str, Any]]:
            lib = libs[seed]
            X, Y, ids = lib.X.copy(), lib.y.copy(), list(lib.trial_ids)
            done: list[dict[str, Any]] = []
            for target in targets_g:
                key = f"fig3/{rule}/seed={seed}/{method}/rep={rep}/target={target:.1f}"
                s = run_search(store, runner, X, Y, target_g=target, tol_g=tol_g,
                               method=method, campaign=campaign, search=key,
                               max_pours=max_pours, ids0=ids, rule=rule,
                               stream=f"{seed}/rep={rep}", seed=seed)
                d = s.to_dict()
                d["repeat"] = rep
                done.append(d)
                # Keep every pour of this search (measured ones) for the next target.
                for row in store.trials(campaign=campaign, role="search", search=key,
                                        status="measured", library_digest=lib.digest):
                    X = np.vstack([X, row.params])
                    Y = np.append(Y, float(row["measured_g"]))
                    ids.append(str(row["trial_id"]))
                with shown:
                    bar.update(1)
                    note(f"seed {seed} {method} rep {rep} target {target:.1f} g (library "
                         f"{s.library_size}): {s.summary()}")
            return done

        chains = run_tasks(runner, [functools.partial(chain, *job) for job in jobs],
                           what="fig3-chain")
    searches = [d for c in chains for d in c]
    summary = fig3_bins(searches, tol_g=tol_g)
    return {"protocol": "fig3", "campaign": campaign, "library": asdict(library),
            **_library_report(libs), "rule": rule, "rules": [rule], "tol_g": tol_g,
            "targets_g": list(targets_g), "repeats": repeats, "methods": list(methods),
            "max_pours": max_pours, "searches": searches, "summary": summary,
            "overall": summary_table(searches, [rule])}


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
