"""``baxter-pour bench link`` runs end to end (two processes, real Zenoh) in about 3 s."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from baxter_pour.bench import record
from baxter_pour.bench.link import bench_codec
from baxter_pour.cli import main


def test_codec_meets_its_budget() -> None:
    ours, baseline = bench_codec(repeats=5, number=500)
    assert ours <= 20.0, f"encode+decode median {ours:.2f} µs > 20 µs"
    assert baseline > 0


@pytest.mark.slow
def test_bench_link_prints_latency_jitter_and_losses(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["bench", "link", "--duration", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "codec: encode+decode" in out
    runs = re.findall(r"(\d+) Hz, 1 s: sent (\d+), received (\d+), lost (-?\d+); one-way "
                      r"latency median ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; send "
                      r"period jitter std ([\d.]+) ms, max ([\d.]+) ms", out)
    assert [r[0] for r in runs] == ["100", "1000"], out
    (_, sent100, recv100, lost100, *_), (_, sent1k, recv1k, *_) = runs
    assert (int(sent100), int(recv100), int(lost100)) == (100, 100, 0), out
    assert int(sent1k) == 1000
    assert int(recv1k) >= 900, out  # the strict no-loss target is the benchmark's verdict
    assert "targets:" in out
    doc = record.read(tmp_path / "link.json")
    assert [r["rate_hz"] for r in doc["figures"]["runs"]] == [100.0, 1000.0]
    assert doc["figures"]["runs"][0]["sent"] == int(sent100)
    assert doc["figures"]["codec_us_median"] > 0
