"""``baxter-pour bench plan`` end to end: the printed table and the JSON record agree."""

from __future__ import annotations

from pathlib import Path

import pytest

from baxter_pour.bench import record
from baxter_pour.cli import main


def test_bench_plan_prints_and_records(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    out = tmp_path / "p.json"
    assert main(["bench", "plan", "--repeats", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = record.read(out)
    f = doc["figures"]
    assert doc["bench"] == "plan"
    assert doc["command"].startswith("baxter-pour bench plan --repeats 1 ")
    assert set(f["policies"]) == {"predicted", "replan"}
    p = f["policies"]["predicted"]
    assert p["total_ms_p95"] >= p["total_ms_median"] > 0
    assert f["full_solve_ratio"] > 1.0  # the planner beats a full solve per sample
    assert f"median {p['total_ms_median']:7.2f} ms" in printed
    assert f"wrote {out}" in printed
