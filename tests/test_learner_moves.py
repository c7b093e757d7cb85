"""Move selection and generation (issue 16): the probability rule, gradient moves, the
line-vertex moves, the ranked generator and their options."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from scipy import stats

from learner import LearnerError, LocalModelLearner
from learner.benchmark import initial_set
from learner.functions import schwefel
from learner.local import _PROBABILITY_FRACTIONS, _family_sizes, _log_hit_chance
from learner.local_models import ModelOptions, ModelSet

BOUNDS5 = np.tile([-1.0, 1.0], (5, 1))


def test_log_hit_chance_is_the_normal_probability_far_into_the_tails() -> None:
    tol = 0.005
    miss = np.array([0.0, 0.003, 0.005, 0.02, 0.3, 3.0])
    sd = np.array([0.001, 0.002, 0.01, 0.004, 0.01, 0.02])
    exact = stats.norm.cdf((tol - miss) / sd) - stats.norm.cdf((-tol - miss) / sd)
    got = _log_hit_chance(miss, sd, tol)
    finite = exact > 1e-300
    assert np.allclose(np.exp(got[finite]), exact[finite], rtol=1e-6, atol=0)
    # Where the probability underflows, the log still ranks: farther is less likely.
    assert got[-1] < got[-2] < 0
    assert np.isfinite(got[-1])
    # No spread: certain inside the tolerance, impossible outside.
    assert _log_hit_chance(np.array([0.004, 0.006]), np.zeros(2), tol).tolist() == [0.0, -np.inf]


@pytest.mark.parametrize(("sigma_factor", "plane_error"), [(1.0, 0.0), (3.0, 0.0), (2.0, 1.0)])
def test_probability_rule_picks_the_move_with_the_highest_chance(sigma_factor: float,
                                                                 plane_error: float) -> None:
    """The chosen move's chance, recomputed here with scipy's normal CDF from the
    candidates' slopes and weights, is the best over every base, axis and length tried."""
    X, y = initial_set(40, 3, 5, "schwefel")
    tol = 0.005
    lm = LocalModelLearner(BOUNDS5, e_max=tol, selection="probability",
                           sigma_factor=sigma_factor, plane_error=plane_error)
    ms = lm.models(X, y)
    target = float(np.quantile(y, 0.4)) + 0.003
    c = lm.candidates(ms, target)
    assert c.linear_weight is not None
    assert c.weight is not None
    full = np.where(np.isfinite(c.full_u), c.full_u, 0.0)
    best = -1.0
    for d in [c.delta_u] + [f * full for f in _PROBABILITY_FRACTIONS]:
        d = np.clip(ms.U + d, 0.0, 1.0) - ms.U
        pred = ms.y[:, None] + c.slope * d
        sd = np.hypot((c.linear_weight * np.abs(d) + c.weight * d**2) / sigma_factor,
                      np.where(c.line_set, 0.0, plane_error * c.slope * d))
        p = (stats.norm.cdf((target + tol - pred) / sd)
             - stats.norm.cdf((target - tol - pred) / sd))
        p = np.where(c.valid & (d != 0), p, -1.0)
        best = max(best, float(np.max(p)))
    mv = lm.best_move(ms, target)
    i, j = mv.base, mv.axis
    sd = np.hypot(
        (c.linear_weight[i, j] * abs(mv.delta_u) + c.weight[i, j] * mv.delta_u**2) / sigma_factor,
        plane_error * c.slope[i, j] * mv.delta_u)
    p = stats.norm.cdf((target + tol - mv.predicted) / sd) - stats.norm.cdf(
        (target - tol - mv.predicted) / sd)
    assert p == pytest.approx(best, rel=1e-6)
    assert mv.predicted == pytest.approx(ms.y[i] + c.slope[i, j] * mv.delta_u)


def test_probability_rule_goes_past_saturation_when_the_chance_is_higher() -> None:
    """On an exactly linear map the bound is 0: every full move is certain, so the rule
    lands on the target (by the model) rather than stopping short."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (30, 5))
    a = np.array([0.3, -0.2, 0.1, 0.05, 0.4])
    y = X @ a
    # plane_error 0: the bound alone is the error model (the default's relative error
    # would doubt even an exact plane).
    lm = LocalModelLearner(BOUNDS5, e_max=0.005, selection="probability", plane_error=0.0)
    target = float(np.median(y)) + 0.037
    mv = lm.best_move(lm.models(X, y), target)
    assert not mv.saturated
    assert float(np.asarray(mv.x) @ a) == pytest.approx(target, abs=1e-9)


def _all_saturated_case() -> tuple[LocalModelLearner, ModelSet, float]:
    # The paper's quadratic bound (ν = 0): spreading the change over axes lowers the
    # bound (with the affine bound ν dominates small moves and the least-bound move uses
    # one axis only).
    X, y = initial_set(60, 2, 5, "schwefel")
    # The plane's slopes (the case was built with them; issue 16 made "additive" the default).
    lm = LocalModelLearner(BOUNDS5, e_max=0.005, moves="gradient-when-saturated",
                           divergence="quadratic", selection="bound_plus_miss",
                           options=ModelOptions(slope="plane"))
    ms = lm.models(X, y)
    target = float(np.max(y)) + 0.3 * float(np.ptp(y))  # far: every single move saturates
    return lm, ms, target


def test_gradient_move_keeps_its_bound_within_e_max_and_stays_in_bounds() -> None:
    lm, ms, target = _all_saturated_case()
    c = lm.candidates(ms, target)
    saturated = c.valid & (np.abs(c.delta_u) < np.abs(c.full_u) * (1 - 1e-9))
    assert np.all(saturated[c.valid])  # the case is what the option is for
    mv = next(iter(lm.ranked_moves(ms, target)))
    assert mv.axis == -2  # a multi-parameter move scored best here
    i = mv.base
    u = lm.to_unit(mv.x[None])[0]
    d = u - ms.U[i]
    assert np.count_nonzero(d) >= 2
    assert np.all((mv.x >= BOUNDS5[:, 0]) & (mv.x <= BOUNDS5[:, 1]))
    bound = float(np.sum(ms.linear_weights[i] * np.abs(d) + ms.weights[i] * d**2))
    assert bound == pytest.approx(mv.error_bound, rel=1e-6)
    assert bound <= c.e_max * (1 + 1e-6)
    assert mv.predicted == pytest.approx(ms.y[i] + ms.slope[i] @ d, rel=1e-9)
    # It gets at least as close (by the model) as the best saturated single move from
    # that base: spreading the change lowers each axis's bound.
    single_best = float(np.min(np.where(c.valid[i], np.abs(target - c.predicted[i]), np.inf)))
    assert abs(target - mv.predicted) <= single_best + 1e-12


def test_gradient_move_reaching_the_target_has_the_least_bound() -> None:
    """With a generous e_max the move reaches the target (by the plane), and no move along
    one axis from the same base reaches it with a smaller bound."""
    lm, ms, target = _all_saturated_case()
    c = lm.candidates(ms, target)
    big = lm._gradient_move(ms, dataclasses.replace(c, e_max=10.0), ms.y, target, np.inf)
    assert big is not None
    assert not big.saturated
    assert big.predicted == pytest.approx(target, abs=1e-9)
    i = big.base
    need = target - ms.y[i]
    assert np.count_nonzero(lm.to_unit(big.x[None])[0] - ms.U[i]) >= 2
    a, nu, om = ms.slope[i], ms.linear_weights[i], ms.weights[i]
    single = np.abs(need / a)
    single_bounds = nu * single + om * single**2
    assert big.error_bound <= float(np.min(single_bounds)) * (1 + 1e-9)


def test_single_moves_never_yield_a_gradient_move() -> None:
    _lm, ms, target = _all_saturated_case()
    single = LocalModelLearner(BOUNDS5, e_max=0.005)
    assert all(mv.axis >= 0 for mv in itertools.islice(single.ranked_moves(ms, target), 20))
    # ranked_moves is best_move's order: its first move is best_move's.
    first = next(iter(single.ranked_moves(ms, target)))
    best = single.best_move(ms, target)
    assert (first.base, first.axis, first.delta_u) == (best.base, best.axis, best.delta_u)
    assert np.array_equal(first.x, best.x)


def test_line_vertex_caps_a_move_at_the_lines_turn() -> None:
    """Along a line through a peak the parabola turns below a target above the peak: the
    vertex option moves to the turn (predicted: the parabola's maximum)."""
    x0 = np.array([-0.2, 0.0, 0.1, 0.2])
    X = np.zeros((4, 5))
    X[:, 0] = x0
    y = 1.0 - 10.0 * (x0 - 0.1) ** 2  # a peak of 1.0 at x0 = 0.1 (u = 0.55)
    rng = np.random.default_rng(1)
    Xa = np.vstack([X, rng.uniform(-1, 1, (20, 5))])
    ya = np.concatenate([y, rng.uniform(0.0, 0.5, 20)])
    lm = LocalModelLearner(BOUNDS5, e_max=1.0, line_extremum="vertex")
    ms = lm.models(Xa, ya)
    slope, cap = lm._line_vertices(ms, 1.2)
    # From x0 = -0.2 (u 0.4) and x0 = 0 (u 0.5) the turn is at u 0.55.
    assert cap[0, 0] == pytest.approx(0.15)
    assert slope[0, 0] * cap[0, 0] == pytest.approx(1.0 - y[0])
    assert cap[1, 0] == pytest.approx(0.05)
    # The sample at the peak is the turn itself: nothing along that line.
    assert cap[2, 0] == 0.0
    # Other axes have no line-sets; a reachable target is left to the line slope.
    assert np.all(np.isinf(cap[:, 1:]))
    assert np.isnan(lm._line_vertices(ms, 0.95)[0][0, 0])
    # The move from the best base goes to the turn, not past it.
    c = lm.candidates(ms, 1.2)
    assert abs(c.delta_u[0, 0]) <= 0.15 + 1e-12


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"selection": "likeliest"}, "likeliest"),
        ({"moves": "diagonal"}, "diagonal"),
        ({"sigma_factor": 0.0}, "sigma_factor.*0.0"),
        ({"sigma_factor": float("nan")}, "sigma_factor"),
        ({"tol": -0.1}, "tol.*-0.1"),
        ({"line_extremum": "peak"}, "peak"),
        ({"line_trust": 0.0}, "line_trust.*0.0"),
        ({"plane_error": -1.0}, "plane_error.*-1.0"),
        ({"family_penalty": float("inf")}, "family_penalty.*inf"),
    ],
)
def test_move_options_are_validated(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(LearnerError, match=match):
        LocalModelLearner(BOUNDS5, **kwargs)  # type: ignore[arg-type]


def test_families_join_samples_through_line_sets_and_penalise_their_moves() -> None:
    X, y = initial_set(30, 4, 5, "schwefel")
    # Two moves from sample 3 (axes 0 and 2) and one from the first move's point (axis 1):
    # one family of four; every other sample alone.
    a = X[3].copy()
    a[0] += 0.01
    b = X[3].copy()
    b[2] -= 0.02
    c = a.copy()
    c[1] += 0.03
    Xa = np.vstack([X, a, b, c])
    ya = np.concatenate([y, schwefel(np.vstack([a, b, c]))])
    lm = LocalModelLearner(BOUNDS5, e_max=0.005, family_penalty=1.0)
    ms = lm.models(Xa, ya)
    fam = _family_sizes(ms)
    assert fam[[3, 30, 31, 32]].tolist() == [4, 4, 4, 4]
    assert np.all(np.delete(fam, [3, 30, 31, 32]) == 1)
    # A family's moves are ranked after every outsider's once the penalty outweighs the
    # scores (here the family's best move is a line-set move of near-zero bound).
    plain = LocalModelLearner(BOUNDS5, e_max=0.005)
    target = float(ya[32]) + 0.004
    assert plain.best_move(ms, target).base in (3, 30, 31, 32)
    heavy = LocalModelLearner(BOUNDS5, e_max=0.005, family_penalty=1e6)
    assert heavy.best_move(ms, target).base not in (3, 30, 31, 32)
