"""The benchmark record envelope (``baxter_pour.bench.record``): provenance of every figure."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
from pathlib import Path

import pytest

from baxter_pour.bench import record


def _bench_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--params", type=float, nargs=2, default=[1.0, 2.0])
    parser.add_argument("--sizes", type=lambda t: [int(v) for v in t.split(",")],
                        default=[25, 50])
    parser.add_argument("--no-speed", action="store_true")
    record.add_out_argument(parser, "demo")
    return parser.parse_args(argv)


def test_out_is_a_file_or_a_directory(tmp_path: Path) -> None:
    assert record.out_path(tmp_path / "x.json", "plan") == tmp_path / "x.json"
    assert record.out_path(tmp_path, "plan") == tmp_path / "plan.json"
    assert _bench_args([]).out == Path("out/bench/demo.json")


def test_command_line_spells_every_option_and_reproduces_the_run() -> None:
    args = _bench_args(["--repeats", "7", "--sizes", "1,2,3", "--no-speed", "--out", "d"])
    cmd = record.command_line(args)
    assert cmd == ("baxter-pour bench demo --repeats 7 --params 1.0 2.0 --sizes 1,2,3 "
                   "--no-speed --out d")
    again = _bench_args(cmd.split()[3:])
    assert {k: v for k, v in vars(again).items() if k != "bench_parser"} == {
        k: v for k, v in vars(args).items() if k != "bench_parser"}


def test_envelope_has_provenance_and_no_hostname() -> None:
    doc = record.envelope("demo", "baxter-pour bench demo", {"median_ms": 1.5})
    assert doc["schema"] == record.SCHEMA
    assert doc["bench"] == "demo"
    assert doc["figures"] == {"median_ms": 1.5}
    assert doc["timestamp_utc"].endswith("+00:00")
    m = doc["machine"]
    assert {"platform", "python", "cpu_count", "cpu_model", "memory_total_bytes"} <= set(m)
    assert m["cpu_count"] >= 1
    import socket

    assert socket.gethostname() not in json.dumps(doc)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=record.REPO_ROOT,
                          capture_output=True, text=True, check=False).stdout.strip()
    assert doc["git"]["revision"] == (head or None)
    assert isinstance(doc["git"]["dirty"], bool) or head == ""


def test_no_git_gives_nulls(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    assert record.git_revision() == {"revision": None, "dirty": None}


def test_write_and_read_round_trip(tmp_path: Path) -> None:
    import numpy as np

    args = _bench_args(["--out", str(tmp_path / "sub")])
    path = record.write(args, {"ms": np.float64(2.5), "n": np.int64(3), "bad": math.nan,
                               "xs": np.arange(3)})
    assert path == tmp_path / "sub" / "demo.json"
    doc = record.read(path)
    assert doc["figures"] == {"ms": 2.5, "n": 3, "bad": None, "xs": [0, 1, 2]}
    assert doc["command"].startswith("baxter-pour bench demo --repeats 5")


def test_read_rejects_what_is_not_a_record(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"bench": "plan"}')
    with pytest.raises(record.RecordError, match="missing"):
        record.read(bad)
    bad.write_text("[1]")
    with pytest.raises(record.RecordError, match="JSON object"):
        record.read(bad)
    bad.write_text("{")
    with pytest.raises(record.RecordError, match=r"bad\.json"):
        record.read(bad)


@pytest.mark.parametrize(("bench", "module", "function"), [
    ("sim", "baxter_pour.bench.sim", "run_bench"),
    ("trial", "baxter_pour.bench.trial", "measure"),
])
def test_sim_and_trial_benches_write_their_figures(
    bench: str, module: str, function: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The slow benches' wiring (their measurements run in the committed records)."""
    import importlib

    from baxter_pour.cli import main

    figures = {
        "sim": {"sim_s": 10.0, "steps": 5000.0, "wall_s": 0.5, "rtf": 20.0, "ms_per_step": 0.1,
                "rtf_dry": 25.0, "ms_per_step_dry": 0.08, "ratio": 1.25, "cup_g": 400.0,
                "spilled_g": 50.0, "particle_g": 2.0, "plan_s": 9.5, "repeats": 3.0,
                "params": [2.0, 0.9, 3.0, 2.0, 0.9]},
        "trial": {"tilt": [1.0] * 5, "repeats": 2, "direct_s": [0.4, 0.5],
                  "service_s": [0.42, 0.52], "service_norec_s": [0.41, 0.51],
                  "direct_median_s": 0.45, "service_median_s": 0.47,
                  "service_norec_median_s": 0.46,
                  "ratio": 0.47 / 0.45, "paired_ratio": 1.04, "fastest_ratio": 1.05,
                  "norec_ratio": 0.46 / 0.45, "norec_paired_ratio": 1.02,
                  "norec_fastest_ratio": 1.025, "on_off_ratio": 0.47 / 0.46,
                  "on_off_paired_ratio": 1.02, "on_off_fastest_ratio": 1.02,
                  "direct_cpu_median_s": 0.44, "service_cpu_median_s": 0.46,
                  "service_norec_cpu_median_s": 0.45, "on_off_cpu_ratio": 0.46 / 0.45,
                  "recording_bytes_median": 500_000,
                  "grams": {"direct": [400.0, 401.0], "service": [400.0, 401.0],
                            "service_norec": [400.0, 401.0]}},
    }[bench]
    monkeypatch.setattr(importlib.import_module(module), function,
                        lambda *a, **k: figures)
    assert main(["bench", bench, "--out", str(tmp_path)]) == 0
    doc = record.read(tmp_path / f"{bench}.json")
    assert doc["figures"] == figures
    assert doc["command"].startswith(f"baxter-pour bench {bench} ")
    assert f"wrote {tmp_path / f'{bench}.json'}" in capsys.readouterr().out
    from baxter_pour.bench import report

    assert "|" in report.render(doc, f"{bench}.json")
