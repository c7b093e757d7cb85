"""``baxter-pour bench learner`` end to end on a tiny configuration."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from baxter_pour.cli import main


def test_bench_learner_writes_json_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["bench", "learner", "--sizes", "12,20", "--targets", "5", "--seeds", "1",
               "--methods", "local", "--speed-sizes", "20", "--speed-targets", "2",
               "--jobs", "1", "--max-iter", "15", "--out", str(tmp_path)])
    assert rc == 0
    envelope = json.loads((tmp_path / "learner.json").read_text())
    assert envelope["bench"] == "learner"
    assert "--sizes 12,20" in envelope["command"]
    doc = envelope["figures"]
    rows = {(r["method"], r["size"]): r for r in doc["results"]}
    assert set(rows) == {("local", 12), ("local", 20)}
    for r in rows.values():
        assert r["targets"] == 5
        assert r["mean_iterations"] >= doc["one_shot_limit"][str(r["size"])]
        assert r["proposal_ms_p95"] >= r["proposal_ms_median"] >= 0
    speed = doc["proposal_cost_ms_median"][0]
    assert speed["size"] == 20
    assert {"local", "local-full", "gpr"} <= set(speed)
    assert (tmp_path / "learner.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "one-shot" in out
    assert "full rebuild" in out


def test_bench_learner_compares_with_the_best_gp_per_size(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["bench", "learner", "--sizes", "15", "--targets", "4", "--seeds", "1",
               "--methods", "local,gpr-mean,gpr-trust", "--no-speed", "--jobs", "1",
               "--max-iter", "6", "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "learner.json").read_text())["figures"]
    rows = {r["method"]: r for r in doc["results"]}
    best = doc["best_gpr"]["15"]
    gps = [rows["gpr-mean"], rows["gpr-trust"]]
    assert best["mean_iterations"] == min(r["mean_iterations"] for r in gps)
    assert best["method"] in ("gpr-mean", "gpr-trust")
    loc = rows["local"]
    if best["mean_iterations"] > 0:
        assert loc["vs_best_gpr"] == pytest.approx(loc["mean_iterations"]
                                                   / best["mean_iterations"])
    assert loc["vs_one_shot_limit"] == pytest.approx(loc["mean_iterations"]
                                                     / doc["one_shot_limit"]["15"])
    assert "vs_best_gpr" not in rows["gpr-trust"]
    assert f"best GP {best['method']}" in capsys.readouterr().out


def test_bench_learner_help_names_every_method(capsys: pytest.CaptureFixture[str]) -> None:
    from learner.benchmark import METHODS

    with pytest.raises(SystemExit):
        main(["bench", "learner", "--help"])
    # argparse wraps the help at hyphens ("local-" / "full"): joined back here.
    text = " ".join(capsys.readouterr().out.split()).replace("- ", "-")
    for name in METHODS:
        assert name in text


def test_bench_learner_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["bench", "learner", "--sizes", "0,10"])
    assert "positive integers" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "learner", "--methods", "local,nope"])
    assert "unknown method" in capsys.readouterr().err
