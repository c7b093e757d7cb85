"""Inputs checked before anything pours: each bad value is named, exit code 2, and no
store is even opened; the trial store refuses a bad target too."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest

from baxter_pour.campaign import write_report
from baxter_pour.cli import build_parser, main
from baxter_pour.commands.common import DEFAULT_STORE
from baxter_pour.jsonio import dumps, strict
from baxter_pour.progress import PlainProgress, progress
from baxter_pour.store import StoreError, TrialStore
from baxter_pour.trial import TrialOutcome, TrialStatus

P = (1.0, 0.5, 1.0, 1.0, 0.5)


@pytest.mark.parametrize(("extra", "words"), [
    (["--target", "-5"], ["--target -5.0", "> 0"]),
    (["--target", "nan"], ["--target nan", "finite"]),
    (["--target", "150", "--tol", "0"], ["--tol 0.0", "> 0"]),
    (["--target", "150", "--tol", "nan"], ["--tol nan"]),
    (["--target", "150", "--library-pours", "0"], ["--library-pours 0", "at least 7"]),
    (["--target", "150", "--library-pours", "3"], ["--library-pours 3", "at least 7",
                                                   "n + 2"]),
    (["--target", "150", "--library-keep", "2"], ["--library-keep 2", "at least 7"]),
    (["--target", "150", "--max-pours", "0"], ["--max-pours 0", "at least 1"]),
    (["--target", "150", "--library-keep", "500"], ["--library-keep 500", "400 draws"]),
])
def test_learn_refuses_bad_inputs_before_anything_pours(
        extra: list[str], words: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "t.db"
    assert main(["learn", *extra, "--store", str(store)]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert "max_pours (400)" not in err
    assert not store.exists()  # nothing opened, nothing poured


@pytest.mark.parametrize(("extra", "words"), [
    (["--targets", "0"], ["--targets 0", "at least 1"]),
    (["--low", "-1"], ["--low -1.0"]),
    (["--high", "nan"], ["--high nan"]),
    (["--low", "300", "--high", "200"], ["--low 300 g and --high 200 g"]),
    (["--tols", "10,abc"], ["--tols 'abc'", "not a number"]),
    (["--tols", "10,0"], ["--tols '0'", "> 0"]),
    (["--max-pours", "0"], ["--max-pours 0"]),
])
def test_campaign_refuses_bad_inputs_before_anything_pours(
        extra: list[str], words: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "t.db"
    assert main(["campaign", "--protocol", "fig2", *extra, "--store", str(store)]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, err
    assert not store.exists()


def test_fig3_refuses_a_bad_tolerance_and_repeats(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    for extra, word in ((["--tol", "-1"], "--tol -1.0"), (["--repeats", "0"], "--repeats 0")):
        assert main(["campaign", "--protocol", "fig3", *extra, "--store",
                     str(tmp_path / "t.db")]) == 2
        assert word in capsys.readouterr().err


@pytest.mark.parametrize("bad", [-5.0, math.nan, math.inf])
def test_the_store_refuses_a_bad_target(tmp_path: Path, bad: float) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        with pytest.raises(StoreError, match="target_g"):
            store.begin(trial_id="x", params=P, cell={"name": "sim"}, simulated=True,
                        role="teleop", target_g=bad)
        with pytest.raises(StoreError, match="tol_g"):
            store.begin(trial_id="y", params=P, cell={"name": "sim"}, simulated=True,
                        role="teleop", target_g=100.0, tol_g=bad)
        with pytest.raises(StoreError, match="tol_g"):
            store.begin(trial_id="z", params=P, cell={"name": "sim"}, simulated=True,
                        role="teleop", target_g=100.0, tol_g=0.0)
        assert store.count() == 0
        # 0 g is a request without a target (the link has no null): recorded as none.
        store.begin(trial_id="w", params=P, cell={"name": "sim"}, simulated=True,
                    role="library", target_g=0.0)
        assert store.trials()[0]["target_g"] is None


def test_trial_records_to_the_default_store_unless_told_not_to() -> None:
    tilt = ["--t-f", "1", "--rate-f", "0.5", "--t-s", "1", "--t-r", "1", "--rate-r", "0.5"]
    parser = build_parser()
    assert parser.parse_args(["trial", "--cell", "sim", *tilt]).store == DEFAULT_STORE
    assert parser.parse_args(["trial", "--cell", "sim", *tilt, "--no-store"]).store is None


def _strict_loads(text: str) -> object:
    def refuse(name: str) -> object:
        raise ValueError(f"bare {name} in JSON")

    return json.loads(text, parse_constant=refuse)


def test_json_written_is_strict(tmp_path: Path) -> None:
    assert strict({"a": math.nan, "b": [math.inf, 1.5], "c": (1, -math.inf)}) == {
        "a": None, "b": [None, 1.5], "c": [1, None]}
    assert _strict_loads(dumps({"x": float("nan")})) == {"x": None}
    report = {"protocol": "fig2", "methods": ["local"], "tols_g": [10.0],
              "targets_g": [100.0], "library_kept": 8,
              "searches": [{"method": "local", "tol_g": 10.0, "target_g": 100.0, "pours": 0,
                            "best_g": math.nan}],
              "summary": [{"method": "local", "vs_gpr": math.nan}]}
    json_path = write_report(report, tmp_path)[0]
    data = _strict_loads(json_path.read_text())
    assert isinstance(data, dict)
    assert data["summary"][0]["vs_gpr"] is None


def test_a_trial_export_is_strict_json(tmp_path: Path) -> None:
    with TrialStore(tmp_path / "t.db") as store:
        store.begin(trial_id="a", params=P, cell={"name": "sim", "x": math.nan},
                    simulated=True, role="teleop")
        store.complete("a", TrialOutcome(status=TrialStatus.OK, reason="", params=P,
                                         measured_g=10.0, scale_state="ok",
                                         tracking_error_rad=math.nan, plan_digest="",
                                         plan_duration_s=math.nan, started_ns=1,
                                         finished_ns=2, timings_s={"total": math.inf},
                                         simulated=True))
        out = store.export_json(tmp_path / "t.json")
    data = _strict_loads(out.read_text())
    assert isinstance(data, dict)
    assert data["trials"][0]["timings_s"] == {"total": None}
    assert data["trials"][0]["cell_config"]["x"] is None


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_plain_lines_off_a_terminal() -> None:
    stream = io.StringIO()
    with progress(total=3, desc="library pours", unit="pours", file=stream,
                  min_interval_s=0.0) as bar:
        assert isinstance(bar, PlainProgress)
        for _ in range(3):
            bar.update(1)
    text = stream.getvalue()
    assert "\r" not in text
    assert text.splitlines() == ["library pours: 1/3 pours", "library pours: 2/3 pours",
                                 "library pours: 3/3 pours"]
    # Rate-limited: the first step and the last always, nothing between within the interval.
    stream = io.StringIO()
    with progress(total=5, desc="s", unit="pour", file=stream, min_interval_s=3600) as bar:
        for _ in range(5):
            bar.update(1)
    assert stream.getvalue().splitlines() == ["s: 1/5 pour", "s: 5/5 pour"]
    with progress(total=2, desc="t", file=_Terminal()) as tty_bar:
        assert not isinstance(tty_bar, PlainProgress)  # a terminal gets tqdm's bar
