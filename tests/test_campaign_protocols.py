"""Campaigns that discriminate: several seeds, the two counting rules, the same libraries
and noise for every method, resumable, and the summary's figures."""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from campaign_cell import HI, LO, FakeCell, grams_of
from scipy.stats import t as student_t

from baxter_pour.campaign import (
    ASSUMED_SPREAD_G,
    DEFAULT_METHODS,
    METHODS,
    NOISE_SEED_OPTION,
    STEP_ERROR,
    LibraryConfig,
    library_noise_seed,
    make_learner,
    mean_interval,
    parse_methods,
    parse_seeds,
    run_fig2,
    run_fig3,
    run_search,
    search_noise_seed,
    summary_table,
)
from baxter_pour.cli import main
from baxter_pour.errors import CampaignError
from baxter_pour.store import TrialStore
from learner import LocalModelLearner

LIB = LibraryConfig(pours=10, nothing_g=0.0)
FIG2 = {"methods": ["local", "gpr-mean"], "tols_g": [10.0], "targets_g": [150.0, 300.0],
        "max_pours": 4, "seeds": [0, 1], "rule": "new-pour"}


def test_noise_seeds_are_stable_and_come_from_the_protocol_position() -> None:
    # Pinned: a changed derivation would silently change every stored campaign's noise.
    assert library_noise_seed(0, 0) == 1499823209
    assert search_noise_seed(0, 150.0, 1) == 2066012366
    seeds = {library_noise_seed(s, d) for s in range(3) for d in range(20)}
    assert len(seeds) == 60
    assert search_noise_seed(0, 150.0, 1) != search_noise_seed(0, 150.0, 2)
    assert search_noise_seed(0, 150.0, 1) != search_noise_seed(1, 150.0, 1)
    assert search_noise_seed(0, 150.0, 1) != search_noise_seed(0, 300.0, 1)
    assert search_noise_seed(0, 150.0, 1) != search_noise_seed(0, 150.0, 1, attempt=1)
    assert search_noise_seed(0, 150.0, 1) != library_noise_seed(0, 1)


def test_every_method_pours_on_the_same_libraries_and_noise(tmp_path: Path) -> None:
    cell = FakeCell()
    with TrialStore(tmp_path / "t.db") as store:
        report = run_fig2(store, cell, LIB, campaign="c", **FIG2)  # type: ignore[arg-type]
    lib_calls = [c for c in cell.calls if c[2]["role"] == "library"]
    assert len(lib_calls) == 2 * LIB.pours  # one library per seed, shared by the methods
    expected = {library_noise_seed(s, d) for s in (0, 1) for d in range(LIB.pours)}
    assert {int(c[2][NOISE_SEED_OPTION]) for c in lib_calls} == expected
    assert [lib["seed"] for lib in report["libraries"]] == [0, 1]
    search_calls = [c for c in cell.calls if c[2]["role"] == "search"]
    got = sorted((c[1], int(c[2][NOISE_SEED_OPTION])) for c in search_calls)
    want = sorted((s["target_g"], search_noise_seed(s["seed"], s["target_g"], k))
                  for s in report["searches"] for k in range(1, s["pours"] + 1))
    assert got == want  # the k-th pour for a target: the same noise whatever the method
    assert len(report["searches"]) == 2 * 2 * 2
    assert {(s["seed"], s["rule"]) for s in report["searches"]} == {(0, "new-pour"),
                                                                    (1, "new-pour")}
    assert all(s["pours"] >= 1 for s in report["searches"])  # new-pour: never 0


def test_rerunning_a_campaign_replays_the_store(tmp_path: Path) -> None:
    cell = FakeCell()
    with TrialStore(tmp_path / "t.db") as store:
        first = run_fig2(store, cell, LIB, campaign="c", **FIG2)  # type: ignore[arg-type]
        poured = len(cell.calls)
        again = run_fig2(store, cell, LIB, campaign="c", **FIG2)  # type: ignore[arg-type]
    assert len(cell.calls) == poured
    assert again["searches"] == first["searches"]
    assert again["summary"] == first["summary"]


def test_new_pour_needs_a_new_pour_and_tells_the_library_rule_too(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    X0 = LO + rng.random((10, 5)) * (HI - LO)
    y0 = np.array([grams_of(x) for x in X0])
    target = float(y0[4])  # the library holds an exact hit
    cell = FakeCell()
    with TrialStore(tmp_path / "t.db") as store:
        paper = run_search(store, cell, X0, y0, target_g=target, tol_g=5.0, method="local",
                           campaign="c", search="lib", show=False)
        new = run_search(store, cell, X0, y0, target_g=target, tol_g=5.0, method="local",
                         campaign="c", search="new", show=False, rule="new-pour", stream=0)
    assert (paper.pours, paper.success, paper.library_hit) == (0, True, True)
    assert paper.under("new-pour") is None  # it never poured: it cannot tell
    assert new.pours >= 1
    assert new.success
    assert new.library_hit
    assert abs(new.history_g[-1] - target) <= 5.0
    assert new.under("library") == (0, True)
    assert new.best_g == pytest.approx(new.history_g[-1])  # its best is a new pour
    with pytest.raises(CampaignError, match="rule 'newest'"):
        run_search(store, cell, X0, y0, target_g=target, tol_g=5.0, method="local",
                   campaign="c", search="x", rule="newest")


def _s(method: str, pours: int, success: bool = True, library_hit: bool = False,
       first: bool | None = None, tol: float = 10.0) -> dict[str, Any]:
    return {"method": method, "tol_g": tol, "pours": pours, "success": success,
            "library_hit": library_hit, "rule": "new-pour", "max_pours": 4,
            "first_pour_hit": (pours == 1) if first is None else first}


def test_the_summary_counts_both_rules_with_intervals_and_the_best_gp() -> None:
    searches = [_s("local", 1, library_hit=True), _s("local", 2), _s("local", 1),
                _s("local", 2, success=False, first=False),
                _s("gpr", 3, library_hit=True), _s("gpr", 3), _s("gpr", 2), _s("gpr", 4),
                _s("gpr-mean", 2, library_hit=True), _s("gpr-mean", 2), _s("gpr-mean", 2),
                _s("gpr-mean", 2)]
    rows = {(r["rule"], r["method"]): r for r in summary_table(searches)}
    new = rows["new-pour", "local"]
    assert new["targets"] == 4
    assert new["hits"] == 3
    assert new["mean_pours"] == pytest.approx(2.0)
    half = student_t.ppf(0.975, 3) * np.std([1, 2, 1, 4], ddof=1) / 2.0
    assert new["ci_low"] == pytest.approx(2.0 - half)
    assert new["ci_high"] == pytest.approx(2.0 + half)
    assert new["max_pours"] == 2  # the most poured; the miss is charged its allowed 4
    assert new["first_pour_hit_rate"] == pytest.approx(0.5)
    assert new["one_shot_limit"] == 1.0
    assert new["library_hit_rate"] == pytest.approx(0.25)
    assert new["best_gpr"] == "gpr-mean"
    assert new["vs_best_gpr"] == pytest.approx(1.0)
    lib = rows["library", "local"]  # the library's hit counts 0 pours under its rule
    assert lib["mean_pours"] == pytest.approx(7 / 4)
    assert lib["hits"] == 3
    assert lib["one_shot_limit"] == pytest.approx(0.75)
    assert lib["first_pour_hit_rate"] == pytest.approx(1 / 3)
    assert rows["library", "gpr"]["mean_pours"] == pytest.approx(9 / 4)
    assert rows["library", "local"]["best_gpr"] == "gpr-mean"
    assert rows["library", "local"]["vs_best_gpr"] == pytest.approx((7 / 4) / (6 / 4))
    # A library-rule run cannot tell new-pour for the targets its library hit.
    paper = [{**s, "rule": "library"} for s in searches]
    assert {r["rule"] for r in summary_table(paper)} == {"library"}


def test_mean_interval_needs_two_values() -> None:
    assert mean_interval([3.0]) == (3.0, None, None)
    mean, lo, hi = mean_interval([1.0, 3.0])
    assert mean == 2.0
    assert lo is not None
    assert hi is not None
    assert hi - mean == pytest.approx(student_t.ppf(0.975, 1) * math.sqrt(2) / math.sqrt(2))


def test_every_method_has_its_learner() -> None:
    from learner.gpr import (
        GreedyGPRLearner,
        MeanToTargetGPRLearner,
        SingleParameterGPRLearner,
        TrustRegionGPRLearner,
    )

    assert isinstance(make_learner("gpr", 10.0), GreedyGPRLearner)
    assert isinstance(make_learner("gpr-line", 10.0), SingleParameterGPRLearner)
    assert isinstance(make_learner("gpr-mean", 10.0), MeanToTargetGPRLearner)
    local, noisy = make_learner("local", 10.0), make_learner("local-noise", 10.0)
    assert isinstance(local, LocalModelLearner)
    assert isinstance(noisy, LocalModelLearner)
    assert local.noise_std == 0.0
    assert local.step_error == 0.0
    assert noisy.noise_std == ASSUMED_SPREAD_G > 0  # told the cell's spread
    assert noisy.step_error == STEP_ERROR > 0
    assert isinstance(make_learner("gpr-trust", 10.0), TrustRegionGPRLearner)
    assert set(METHODS) == set(DEFAULT_METHODS) | {"gpr-trust"}
    assert set(DEFAULT_METHODS) >= {"local", "local-noise"}
    with pytest.raises(CampaignError, match="unknown method 'nope'"):
        make_learner("nope", 10.0)


def test_parse_seeds_and_methods() -> None:
    assert parse_seeds("3", first=2) == [2, 3, 4]
    assert parse_seeds("0,3,7") == [0, 3, 7]
    assert parse_seeds("5,") == [5]
    for bad, why in (("0", "at least 1"), ("a", "integer seeds"), ("1,1", "distinct"),
                     ("", "a count N")):
        with pytest.raises(CampaignError, match=why):
            parse_seeds(bad)
    assert parse_methods("local,gpr-line") == ["local", "gpr-line"]
    assert parse_methods("local-noise") == ["local-noise"]
    assert DEFAULT_METHODS == ("local", "local-noise", "gpr", "gpr-line", "gpr-mean")
    with pytest.raises(CampaignError, match="'local,gp'"):
        parse_methods("local,gp")


def test_fig3_over_seeds_keeps_each_repeats_pours(tmp_path: Path) -> None:
    cell = FakeCell()
    with TrialStore(tmp_path / "t.db") as store:
        report = run_fig3(store, cell, LIB, campaign="c3", methods=["local"], tol_g=10.0,
                          targets_g=[150.0, 300.0], repeats=1, max_pours=4, seeds=[0, 1],
                          rule="new-pour")
    assert [(s["seed"], s["target_g"]) for s in report["searches"]] == [
        (0, 150.0), (0, 300.0), (1, 150.0), (1, 300.0)]
    assert report["rules"] == ["new-pour"]
    assert [r["rule"] for r in report["overall"]] == ["new-pour"]
    for a, b in zip(report["searches"][::2], report["searches"][1::2], strict=True):
        assert b["library_size"] == a["library_size"] + a["pours"]


def test_the_campaign_command_runs_seeds_and_rules(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cell = FakeCell()

    @contextlib.contextmanager
    def fake_runner(args: Any, node: str, store: Any = None) -> Iterator[FakeCell]:
        yield cell

    monkeypatch.setattr("baxter_pour.commands.common.runner", fake_runner)
    out = tmp_path / "report"
    rc = main(["campaign", "--protocol", "fig2", "--methods", "local,gpr-mean", "--rule",
               "new-pour", "--seeds", "2", "--tols", "10", "--targets", "2", "--low", "150",
               "--high", "300", "--library-pours", "10", "--library-keep", "8",
               "--nothing-g", "0", "--max-pours", "4", "--store", str(tmp_path / "t.db"),
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    report = json.loads((out / "fig2.json").read_text())
    assert report["seeds"] == [0, 1]
    assert report["rules"] == ["new-pour", "library"]
    assert {r["rule"] for r in report["summary"]} == {"new-pour", "library"}
    assert "vs_best_gpr" in text
    assert "best GP baseline gpr-mean" in text
