"""One target's search: pour until a pour lands within the tolerance, resuming the pours
of that search already in the store."""

from __future__ import annotations

import contextlib
import functools
import itertools
import logging
import math
import types
import typing
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from baxter_pour.campaign.runner import TrialRunner, format_params, recorded_trial
from baxter_pour.campaign.seeds import search_noise_seed
from baxter_pour.errors import CampaignError
from baxter_pour.inputs import at_least, positive_grams
from baxter_pour.progress import note, progress
from baxter_pour.store import TrialStore, cell_digests
from learner import Learner, LearnerError, LocalModelLearner
from learner.benchmark import GPR_METHODS
from learner.benchmark import METHODS as LEARNER_METHODS
from learner.local_models import ModelOptions
from trajectories.tilt import TILT_PARAM_BOUNDS

log = logging.getLogger(__name__)

__all__ = ["ASSUMED_SPREAD_G", "DEFAULT_METHODS", "LOCAL_METHODS", "METHODS", "RULES",
           "STEP_ERROR", "SearchOutcome", "counted_under", "make_learner", "parse_methods",
           "run_search", "split_variant", "sweep_methods", "warn_if_unreachable"]

FloatArray = NDArray[np.float64]

#: The methods the campaigns run by default: the local learner and the GP baselines of
#: ``bench learner`` (:data:`learner.benchmark.GPR_METHODS`) but ``gpr-trust`` (issue 16),
#: which a campaign runs when named in ``--methods`` (the committed campaign record, made
#: with the defaults, predates it).
DEFAULT_METHODS: tuple[str, ...] = ("local", "local-noise",
                                    *(m for m in GPR_METHODS if m != "gpr-trust"))
#: The methods a search can use (``local-noise``: the local learner with its noise options
#: on, see :func:`make_learner`).
METHODS: tuple[str, ...] = ("local", "local-noise", *GPR_METHODS)
#: The pour-to-pour spread ``local-noise`` assumes (standard deviation, g): the simulated
#: cell's calibrated spread (about 5 g measured, ``sim.config.CELL_SPREAD_G`` 6 g the
#: target; a lab measures its own with repeats). Given, not estimated: estimated from 37
#: pours the leave-one-out residuals are mostly model error, and the estimate took 3.2
#: pours per target against 2.0 given (12 targets at 10 g, one seed, bench campaign).
ASSUMED_SPREAD_G = 5.0
#: ``local-noise``'s relative error of the change a move asks of its base
#: (:class:`~learner.LocalModelLearner`'s ``step_error``): noisy neighbours make the bound
#: claim a 50 g move as exact as a 5 g one.
STEP_ERROR = 0.25

#: What reaches a target: ``new-pour`` only a new pour within tolerance (a library pour
#: does not count); ``library`` also a library pour (0 pours: the paper's rule).
RULES: tuple[str, ...] = ("new-pour", "library")


def parse_methods(text: str) -> list[str]:
    """``--methods``: comma-separated names of :data:`METHODS`, each once."""
    names = [m.strip() for m in str(text).split(",") if m.strip()]
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise CampaignError(f"--methods {text!r}: unknown method {unknown[0]!r}; use "
                            f"{', '.join(METHODS)}")
    if not names or len(set(names)) != len(names):
        raise CampaignError(f"--methods {text!r}: name distinct methods of "
                            f"{', '.join(METHODS)}")
    return names


#: The methods of the local learner, the ones ``campaign --sweep`` varies.
LOCAL_METHODS: tuple[str, ...] = ("local", "local-noise")


def _local_kwargs(method: str, tol_g: float) -> dict[str, Any]:
    """The keyword options of :class:`~learner.LocalModelLearner` of a local method."""
    if method == "local":
        # e_max = tol: a move is saturated where its error bound reaches the tolerance.
        # The bound also covers the neighbourhood's leave-one-out errors: on the simulated
        # cell's 37-pour library (12 targets, tol 10/20/30 g) that took 0.42/0.33/0.08
        # pours per target against 0.67/0.58/0.17 for the annulus alone (which suits the
        # synthetic Schwefel benchmark better; see LocalModelLearner).
        # The issue-15 selection rule, pinned: issue 16's "probability" default was measured
        # on Schwefel only, and step_error (local-noise) belongs to this rule.
        return {"e_max": tol_g, "bound_data": "annulus+loo", "selection": "bound_plus_miss"}
    return {"e_max": tol_g, "bound_data": "annulus+loo", "noise_std": ASSUMED_SPREAD_G,
            "step_error": STEP_ERROR, "selection": "bound_plus_miss"}


def make_learner(method: str, tol_g: float) -> Learner:
    """The learner of ``method`` for a tolerance of ``tol_g``: one of :data:`METHODS`, or
    a variant of a local method named by :func:`sweep_methods`
    (``local[step_error=0.1]``: the method's options with those replaced)."""
    base, overrides = split_variant(method)
    if base in LOCAL_METHODS:
        kwargs = _local_kwargs(base, tol_g)
        fields = _sweep_keys()
        kwargs.update({k: v for k, v in overrides.items() if fields[k][0] == "learner"})
        options = {k: v for k, v in overrides.items() if fields[k][0] == "options"}
        try:
            if options:
                kwargs["options"] = ModelOptions(**options)
            return LocalModelLearner(TILT_PARAM_BOUNDS, **kwargs)
        except (LearnerError, ValueError, TypeError) as exc:
            raise CampaignError(f"method {method!r}: {exc}") from exc
    if base in GPR_METHODS:
        return LEARNER_METHODS[base](TILT_PARAM_BOUNDS, tol_g, 0)
    raise CampaignError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")


# -- --sweep: variants of the local methods -------------------------------------------

#: Characters a swept value's text may not hold (they delimit the variant's name, the
#: search keys it is part of, or the --sweep text).
_SWEEP_RESERVED = frozenset("[]=,;/ ")


@functools.cache
def _sweep_keys() -> dict[str, tuple[str, Any]]:
    """The options a sweep may set, each with where it goes (``learner``: a keyword of
    :class:`~learner.LocalModelLearner`; ``options``: a field of
    :class:`~learner.local_models.ModelOptions` only) and its type."""
    keys: dict[str, tuple[str, Any]] = {
        name: ("options", hint) for name, hint in typing.get_type_hints(ModelOptions).items()}
    init = typing.get_type_hints(LocalModelLearner.__init__)
    for name in ("return", "bounds", "options"):
        init.pop(name, None)
    keys.update({name: ("learner", hint) for name, hint in init.items()})
    return keys


def _allowed(hint: Any) -> list[Any]:
    """A type hint's accepted types and literal values, flattened."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return list(typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return [a for arg in typing.get_args(hint) for a in _allowed(arg)]
    return [hint]


def _parse_value(key: str, text: str, hint: Any) -> Any:
    """A swept value from its text, as the option's type says: none, true/false, an
    integer, a number or a word (:class:`CampaignError` naming it otherwise)."""
    allowed = _allowed(hint)
    t = text.strip()
    words = [a for a in allowed if isinstance(a, str)]
    if type(None) in allowed and t.lower() in ("none", "null"):
        return None
    if words and t in words:
        return t
    if bool in allowed and t.lower() in ("true", "false"):
        return t.lower() == "true"
    if int in allowed:
        with contextlib.suppress(ValueError):
            return int(t)
    if float in allowed:
        with contextlib.suppress(ValueError):
            v = float(t)
            if math.isfinite(v):
                return v
    if str in allowed and t and not _SWEEP_RESERVED & set(t):
        return t
    kinds = [f"{a!r}" for a in words] + [
        {bool: "true/false", int: "an integer", float: "a finite number",
         str: "a word", type(None): "none"}.get(a, str(a))
        for a in allowed if not isinstance(a, str)]
    raise CampaignError(f"--sweep {key}={text!r}: {key} takes {' or '.join(kinds)}")


def _value_text(value: Any) -> str:
    """A swept value in a variant's name (parsed back to the same value)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def split_variant(method: str) -> tuple[str, dict[str, Any]]:
    """A method's base name and its swept options: ``local[step_error=0.1,noise_std=3.0]``
    is ``("local", {"step_error": 0.1, "noise_std": 3.0})``; a plain name has none."""
    if not method.endswith("]") or "[" not in method:
        return method, {}
    base, _, inner = method[:-1].partition("[")
    if base not in LOCAL_METHODS:
        raise CampaignError(f"method {method!r}: only {', '.join(LOCAL_METHODS)} have "
                            "variants")
    keys = _sweep_keys()
    overrides: dict[str, Any] = {}
    for part in inner.split(","):
        key, eq, text = part.partition("=")
        if not eq or key not in keys or key in overrides:
            raise CampaignError(f"method {method!r}: {part!r} is not an option=value of "
                                "the local learner")
        overrides[key] = _parse_value(key, text, keys[key][1])
    return base, overrides


def sweep_methods(text: str, methods: Sequence[str]) -> list[str]:
    """``--sweep KEY=V1,V2[;KEY2=W1,W2]``: ``methods`` with, after each local method of
    them (:data:`LOCAL_METHODS`), one variant per combination of the values, named
    ``local[KEY=V1,KEY2=W1]``: the method's learner with those options replaced
    (:func:`make_learner`). A KEY is a keyword of :class:`~learner.LocalModelLearner` or
    a field of :class:`~learner.local_models.ModelOptions`; values are parsed by its
    type. Checked before anything pours: an unknown key, a bad or repeated value, a key
    given twice or no local method is a :class:`CampaignError` naming it; so is a value
    the learner refuses."""
    keys = _sweep_keys()
    swept: dict[str, list[Any]] = {}
    for part in (p.strip() for p in str(text).split(";")):
        key, eq, values = part.partition("=")
        key = key.strip()
        if not part or not eq:
            raise CampaignError(f"--sweep {text!r}: {part!r} is not KEY=V1,V2 (several "
                                "keys: KEY=V1,V2;KEY2=W1,W2)")
        if key not in keys:
            raise CampaignError(f"--sweep {text!r}: unknown option {key!r}; the local "
                                f"learner's options are {', '.join(sorted(keys))}")
        if key in swept:
            raise CampaignError(f"--sweep {text!r}: {key} is given twice")
        parsed = [_parse_value(key, v, keys[key][1]) for v in values.split(",") if v.strip()]
        texts = [_value_text(v) for v in parsed]
        if not parsed or len(set(texts)) != len(texts):
            raise CampaignError(f"--sweep {text!r}: give {key} one or more distinct values")
        swept[key] = parsed
    bases = [m for m in methods if m in LOCAL_METHODS]
    if not bases:
        raise CampaignError(f"--sweep {text!r}: it varies the local learner: name "
                            f"{' or '.join(LOCAL_METHODS)} in --methods")
    combos = [",".join(f"{k}={_value_text(v)}" for k, v in zip(swept, combo, strict=True))
              for combo in itertools.product(*swept.values())]
    out: list[str] = []
    for m in methods:
        out.append(m)
        if m in LOCAL_METHODS:
            for c in combos:
                variant = f"{m}[{c}]"
                try:  # the learner's own checks, before anything pours
                    make_learner(variant, 10.0)
                except CampaignError as exc:
                    raise CampaignError(f"--sweep {text!r}: {exc}") from exc
                out.append(variant)
    return out


def warn_if_unreachable(target_g: float, y: FloatArray, *, what: str = "the library") -> bool:
    """Warn (log and progress line) when ``target_g`` lies outside the grams ``y`` that
    ``what`` reached: the learners extrapolate then, and may not reach it. Not a refusal.
    True if it warned."""
    if not len(y) or float(np.min(y)) <= target_g <= float(np.max(y)):
        return False
    msg = (f"target {target_g:g} g is outside what {what} reached "
           f"({float(np.min(y)):.1f}-{float(np.max(y)):.1f} g): the learner extrapolates "
           "and may not reach it")
    log.warning("%s", msg)
    note(f"warning: {msg}")
    return True


def counted_under(rule: str, own: str, pours: int, success: bool,
                  library_hit: bool) -> tuple[int, bool] | None:
    """(pours, success) of a search run under rule ``own`` counted by ``rule``, or None
    if that run cannot tell: a ``new-pour`` search tells both rules (the library rule
    stops at once where the library holds a hit, and pours the same otherwise); a
    ``library`` search whose library held a hit never poured, so it cannot tell
    ``new-pour``."""
    if rule == own:
        return pours, success
    if rule == "library":
        return (0, True) if library_hit else (pours, success)
    return None if library_hit else (pours, success)


@dataclass
class SearchOutcome:
    """One target's search: ``pours`` measured new pours, ``success`` a hit within tol
    under its ``rule`` (:data:`RULES`); ``library_hit``: the library it started from
    already held a pour within tolerance (under ``new-pour`` it poured anyway);
    ``best_trial_id`` the stored row of the pour nearest the target (``best_g``: of the new
    pours under ``new-pour`` once there are any; one of the library's when ``pours`` is
    0); ``seed`` its library seed and noise stream; ``max_pours`` the pours it was
    allowed."""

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
    best_trial_id: str | None = None
    rule: str = "library"
    library_hit: bool = False
    seed: int | None = None
    max_pours: int | None = None

    @property
    def hit_in_library(self) -> bool:
        """The library already held a pour within tolerance: nothing was poured."""
        return self.success and self.pours == 0

    def under(self, rule: str) -> tuple[int, bool] | None:
        """(pours, success) of this search counted by ``rule`` (:func:`counted_under`)."""
        return counted_under(rule, self.rule, self.pours, self.success, self.library_hit)

    @property
    def first_pour_hit(self) -> bool | None:
        """The first new pour was within tolerance (None: nothing was poured)."""
        if not self.history_g:
            return None
        return abs(self.history_g[0] - self.target_g) <= self.tol_g

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "first_pour_hit": self.first_pour_hit}

    def summary(self) -> str:
        """One line for the operator: what the search did and where its best pour is."""
        best = (f"trial {self.best_trial_id or '?'}, {self.best_g:.1f} g"
                if self.best_g is not None else "no measured pour")
        if self.hit_in_library:
            return f"the library already holds a pour within tolerance: {best}"
        if self.success and self.library_hit:
            return (f"new pour within tolerance after {self.pours} pour(s) (the library "
                    f"held one too): {best}")
        if self.success:
            return f"hit after {self.pours} pour(s): {best}"
        return (f"no pour within tolerance after {self.pours} pour(s): {self.reason}; "
                f"nearest: {best}")


def run_search(store: TrialStore, runner: TrialRunner, X0: FloatArray, y0: FloatArray, *,
               target_g: float, tol_g: float, method: str, campaign: str, search: str,
               max_pours: int = 20, show: bool = True, ids0: Sequence[str] | None = None,
               bar: bool = False, rule: str = "library", stream: int | str | None = None,
               seed: int | None = None) -> SearchOutcome:
    """Pour until one lands within ``tol_g`` of ``target_g`` (or ``max_pours``), resuming
    the pours of ``search`` on this cell already in the store.

    ``rule``: what counts as reaching the target (:data:`RULES`; ``library``: a library
    pour too, ``new-pour``: only a pour of this search); ``stream``: the noise stream
    whose per-pour noise seeds (:func:`~baxter_pour.campaign.seeds.search_noise_seed`)
    the requests carry (None: none, the cell's own); ``seed``: the library seed and noise
    stream it belongs to, for the report; ``ids0``: the trial ids of the rows
    of ``y0`` (for :attr:`SearchOutcome.best_trial_id`); ``bar``: a progress display of
    the pours (``show``: a line per pour)."""
    target_g = positive_grams("target", target_g)
    tol_g = positive_grams("tolerance", tol_g)
    at_least("max_pours", max_pours, 1)
    if rule not in RULES:
        raise CampaignError(f"rule {rule!r}: use one of {', '.join(RULES)}")
    X = np.array(X0, dtype=float).reshape(-1, TILT_PARAM_BOUNDS.shape[0])
    Y = np.array(y0, dtype=float)
    ids: list[str | None] = list(ids0) if ids0 is not None else [None] * len(Y)
    if len(ids) != len(Y):
        raise CampaignError(f"ids0 has {len(ids)} trial ids for {len(Y)} library pours")
    history: list[float] = []
    failures = consecutive_failures = 0
    reason = ""
    _, digest = cell_digests(runner.describe())
    for row in store.trials(campaign=campaign, role="search", search=search,
                            library_digest=digest):
        if row["status"] == "measured":
            X = np.vstack([X, row.params])
            Y = np.append(Y, float(row["measured_g"]))
            ids.append(str(row["trial_id"]))
            history.append(float(row["measured_g"]))
            consecutive_failures = 0
        elif row["status"] == "failed" and not row.lost:
            failures += 1
            consecutive_failures += 1
            reason = str(row["reason"])

    library_hit = bool(len(y0)) and float(np.min(np.abs(np.asarray(y0) - target_g))) <= tol_g
    # The pours that may reach the target: all of them, or only this search's own.
    counted = 0 if rule == "library" else len(y0)

    def result(success: bool, why: str = "") -> SearchOutcome:
        first = counted if len(Y) > counted else 0
        k = first + int(np.argmin(np.abs(Y[first:] - target_g))) if len(Y) else -1
        return SearchOutcome(method, target_g, tol_g, len(history), success,
                             float(Y[k]) if k >= 0 else None,
                             X[k].tolist() if k >= 0 else None, len(y0), failures, why,
                             history, ids[k] if k >= 0 else None, rule, library_hit, seed,
                             max_pours)

    learner = make_learner(method, tol_g)
    with progress(total=max_pours, initial=min(len(history), max_pours),
                  desc=f"search {target_g:g} g", unit="pours", leave=False,
                  disable=not bar) as display:
        while True:
            if len(Y) > counted and np.min(np.abs(Y[counted:] - target_g)) <= tol_g:
                return result(True)
            if consecutive_failures >= 2:
                log.warning("search %s abandoned: two failed trials in a row; last: %s",
                            search, reason)
                return result(False, f"two failed trials in a row; last: {reason}")
            if len(history) >= max_pours:
                log.warning("search %s: no pour within %g g after %d pours", search, tol_g,
                            max_pours)
                return result(False, f"no pour within {tol_g} g after {max_pours} pours")
            try:
                x = [float(v) for v in np.asarray(learner.propose(X, Y, target_g),
                                                  dtype=float)]
            except LearnerError as exc:
                log.warning("search %s: learner stopped: %s", search, exc)
                return result(False, f"learner stopped: {exc}")
            noise = (None if stream is None else
                     search_noise_seed(stream, target_g, len(history) + 1,
                                       consecutive_failures))
            out = recorded_trial(store, runner, x, role="search", campaign=campaign,
                                 search=search, target_g=target_g, tol_g=tol_g,
                                 noise_seed=noise)
            if not out.ok or out.measured_g is None:
                failures += 1
                consecutive_failures += 1
                reason = out.reason
                if consecutive_failures < 2:
                    log.warning("search %s: trial %s (%s); retrying once", search,
                                out.status.value, out.reason)
                if show:
                    note(f"  {search} pour {len(history) + 1}: {format_params(x)} -> "
                         f"{out.status.value}: {out.reason}")
                continue
            consecutive_failures = 0
            g = float(out.measured_g)
            X = np.vstack([X, x])
            Y = np.append(Y, g)
            rows = store.trials(campaign=campaign, role="search", search=search,
                                status="measured")
            ids.append(str(rows[-1]["trial_id"]) if rows else None)
            history.append(g)
            display.update(1)
            if show:
                note(f"  {search} pour {len(history)}: {format_params(x)} -> {g:6.1f} g "
                     f"(error {g - target_g:+6.1f} g)")
