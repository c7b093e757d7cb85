"""``baxter-pour bench scale --quick``: decode cost per frame and a reading's latency, in
one process, with its record and its table."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from baxter_pour.bench import record, report
from baxter_pour.cli import main


@pytest.mark.slow
def test_bench_scale_prints_decode_costs_and_latencies(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["bench", "scale", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    decode = re.search(r"bare struct unpack ([\d.]+) µs; canopen PdoMap ([\d.]+) µs; the "
                       r"driver's per-frame path ([\d.]+) µs", out)
    assert decode is not None, out
    bare, canopen_us, _driver = map(float, decode.groups())
    assert 0 < bare < canopen_us  # the floor is below canopen's per-variable decoding
    latency = re.search(r"WeightReading on Zenoh median (\d+) µs .*?(\d+) received\); raw "
                        r"python-can receive median (\d+) µs \((\d+) received\)", out)
    assert latency is not None, out
    e2e, got, raw, raw_got = map(int, latency.groups())
    assert got == raw_got == 40, out  # every frame became a reading on Zenoh
    assert e2e >= raw > 0, out  # the reading comes after the raw frame
    doc = record.read(tmp_path / "scale.json")
    f = doc["figures"]
    assert f["quick"] is True
    assert f["zenoh_received"] == 40
    assert math.isfinite(f["latency_ratio"])
    table = report.render(doc, "scale.json")
    assert "`canopen` PdoMap" in table
    assert "`WeightReading` on a Zenoh subscriber (loopback)" in table
