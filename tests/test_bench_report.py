"""The documented benchmark tables are exactly what the committed JSON records make."""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest

from baxter_pour.bench import BENCH_MODULES, record, report
from baxter_pour.cli import build_parser, main

ROOT = record.REPO_ROOT
DOC = ROOT / report.BENCHMARKS_MD
#: Every registered benchmark but the report itself: each must have a record and a table.
BENCHES = (*(m.rsplit(".", 1)[1] for m in BENCH_MODULES if not m.endswith(".report")),
           "campaign-cells")  # bench campaign --cells writes its own record


def _records() -> dict[str, dict]:
    return {p.stem: record.read(p) for p in report.committed_records()}


def test_every_bench_has_a_committed_record_and_a_table() -> None:
    docs = _records()
    assert set(docs) == set(BENCHES)
    text = DOC.read_text()
    for bench, doc in docs.items():
        assert doc["bench"] == bench
        assert f"<!-- BEGIN bench {bench} -->" in text
        assert doc["git"]["revision"] is None or re.fullmatch(r"[0-9a-f]{40}",
                                                              doc["git"]["revision"])


def test_committed_tables_equal_what_the_records_make() -> None:
    text = DOC.read_text()
    assert report.render_docs(text, report.committed_records()) == text, (
        "docs/benchmarks.md is out of date: run `baxter-pour bench report`")


def test_every_table_names_its_run() -> None:
    text = DOC.read_text()
    for bench, doc in _records().items():
        block = text.split(f"<!-- BEGIN bench {bench} -->")[1].split("<!-- END")[0]
        assert f"`{doc['command']}`" in block
        assert doc["timestamp_utc"] in block
        assert "|" in block  # a table


def _parsed(command: str) -> dict:
    """The options that decide a run's figures (where it wrote them, ``--out``, does not)."""
    args = build_parser().parse_args(shlex.split(command)[1:])
    return {k: v for k, v in vars(args).items() if k not in ("func", "bench_parser", "out")}


def test_the_documented_commands_made_the_committed_records() -> None:
    text = DOC.read_text()
    listed = re.search(r"## Regenerating.*?```sh\n(.*?)```", text, flags=re.S)
    assert listed is not None
    commands = [c for c in listed.group(1).splitlines() if c.strip()]
    assert commands[-1] == "baxter-pour bench report"
    by_bench = {shlex.split(c)[2] + ("-cells" if "--cells" in shlex.split(c) else ""): c
                for c in commands[:-1]}
    records = _records()
    assert set(by_bench) == set(records)
    for bench, doc in records.items():
        assert _parsed(by_bench[bench]) == _parsed(doc["command"]), bench


def test_fill_needs_its_markers() -> None:
    text = "a\n<!-- BEGIN bench x -->\nold\n<!-- END bench x -->\nb\n"
    assert report.fill(text, "bench x", "new", "t") == (
        "a\n<!-- BEGIN bench x -->\nnew\n<!-- END bench x -->\nb\n")
    with pytest.raises(report.ReportError, match="bench y"):
        report.fill(text, "bench y", "new", "t")


def test_unknown_bench_is_refused() -> None:
    doc = next(iter(_records().values())) | {"bench": "nope"}
    with pytest.raises(report.ReportError, match="nope"):
        report.render(doc, "x.json")


def test_report_check_fails_on_a_stale_table(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    assert main(["bench", "report", "--check", "--root", str(tmp_path)]) == 0
    doc = tmp_path / report.BENCHMARKS_MD
    doc.write_text(doc.read_text().replace("| --- |", "| -- |", 1))
    assert main(["bench", "report", "--check", "--root", str(tmp_path)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert main(["bench", "report", "--root", str(tmp_path)]) == 0
    assert doc.read_text() == DOC.read_text()


def _learner_figures() -> dict:
    row = {"failures": 0, "proposal_ms_median": 1.0, "proposal_ms_p95": 2.0}
    return {"function": "schwefel", "dim": 5, "targets": 4, "seeds": 1, "tol": 0.005,
            "max_iter": 50, "one_shot_limit": {"50": 0.5},
            "results": [row | {"method": "gpr", "size": 50, "mean_iterations": 4.0},
                        row | {"method": "gpr-line", "size": 50, "mean_iterations": 3.0},
                        row | {"method": "local", "size": 50, "mean_iterations": 1.0}]}


def test_learner_table_compares_with_the_records_best_gp() -> None:
    f = _learner_figures()
    f["best_gpr"] = {"50": {"method": "gpr-line", "mean_iterations": 3.0}}
    f["results"][2] |= {"vs_best_gpr": 0.123, "vs_one_shot_limit": 4.56}  # as recorded
    table = report.RENDERERS["learner"](f)[0]
    local = next(line for line in table.splitlines() if line.startswith("| local "))
    assert "| gpr-line 3.00 | 0.12 | 4.56 |" in local
    assert "vs best GP" in table
    assert "vs gpr" not in table


def test_learner_table_of_an_older_record_finds_the_best_gp_in_its_rows() -> None:
    table = report.RENDERERS["learner"](_learner_figures())[0]
    local = next(line for line in table.splitlines() if line.startswith("| local "))
    assert "| gpr-line 3.00 | 0.33 | 2.00 |" in local
