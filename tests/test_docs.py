"""The docs stay short, linked and true to the command line."""

from __future__ import annotations

import contextlib
import io
import os
import re
import select
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import pytest

from baxter_pour.bench import report
from baxter_pour.errors import ExitCode
from drivers.link.session import free_port, loopback_endpoint

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted([README, *(ROOT / "docs").glob("*.md"), *(ROOT / "docs").glob("*/*.md")])
README_MAX_LINES = 220

# [text](target) and [text]: target, outside code spans.
_INLINE = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_REFDEF = re.compile(r"^\s*\[[^\]]+\]:\s*(\S+)", flags=re.M)


def _links(text: str) -> list[str]:
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return _INLINE.findall(text) + _REFDEF.findall(text)


def _relative(target: str) -> str | None:
    if re.match(r"[a-z][a-z0-9+.-]*:", target):
        return None  # https:, mailto:
    if target.startswith("#"):
        return ""  # an anchor in the same page
    return unquote(target.split("#", 1)[0])


def _anchors(md: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
    heads = re.findall(r"^#+\s+(.*)$", text, flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_readme_is_short() -> None:
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES})"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc: Path) -> None:
    missing = []
    for target in _links(doc.read_text()):
        rel = _relative(target)
        if rel is None:
            continue
        path = (doc.parent / rel).resolve() if rel else doc.resolve()
        inside = path.exists() and ROOT.resolve() in (path, *path.parents)
        anchor = target.split("#", 1)[1] if "#" in target else None
        if not inside or (anchor is not None and path.suffix == ".md"
                          and anchor not in _anchors(path)):
            missing.append(target)
    assert not missing, f"{doc.relative_to(ROOT)}: links to nothing in the repo: {missing}"


def test_link_finder_sees_links_and_skips_code(tmp_path: Path) -> None:
    text = "see [a](docs/a.md#x) and [b](https://x.org)\n`[c](no.md)`\n[d]: lab.md\n[e](#y)"
    assert _links(text) == ["docs/a.md#x", "https://x.org", "#y", "lab.md"]
    assert [_relative(t) for t in _links(text)] == ["docs/a.md", None, "", "lab.md"]
    md = tmp_path / "a.md"
    md.write_text("# Title\n## `bench link`: joint commands (fast)\n```\n# not a heading\n```\n")
    assert _anchors(md) == {"title", "bench-link-joint-commands-fast"}


def test_the_docs_exist() -> None:
    names = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert {"architecture.md", "link.md", "sim.md", "learner.md", "benchmarks.md",
            "lab.md"} <= names


def test_readme_command_table_is_the_parser() -> None:
    text = README.read_text()
    assert report.render_readme(text) == text, (
        "README.md's command table differs from the parser: run `baxter-pour bench report`")
    block = text.split("<!-- BEGIN cli -->")[1].split("<!-- END cli -->")[0]
    listed = re.findall(r"^\| `([^`]+)` \|", block, flags=re.M)
    assert listed == [cmd for cmd, _ in report.cli_commands()]
    assert {"baxter-pour learn", "baxter-pour bench report", "baxter-pour sim render"} <= set(
        listed)


def _documented_commands() -> list[tuple[str, str]]:
    """(document, command) for every ``baxter-pour ...`` line of the docs' sh blocks."""
    found = []
    for doc in DOCS:
        for block in re.findall(r"```sh\n(.*?)```", doc.read_text(), flags=re.S):
            for line in block.replace("\\\n", " ").splitlines():
                if line.startswith("baxter-pour "):
                    found.append((str(doc.relative_to(ROOT)), line.split("  #")[0].strip()))
    return found


def test_documented_commands_parse() -> None:
    """Every command the docs tell a reader to type is one the parser accepts."""
    from baxter_pour.cli import build_parser

    commands = _documented_commands()
    assert len(commands) >= 15
    bad = []
    for doc, command in commands:
        with contextlib.redirect_stderr(io.StringIO()) as err:
            try:
                build_parser().parse_args(shlex.split(command)[1:])
            except SystemExit:
                bad.append(f"{doc}: {command}: {err.getvalue().strip().splitlines()[-1]}")
    assert not bad, "\n".join(bad)


def test_readme_python_snippet_pours_into_the_cup() -> None:
    """The README's snippet, run as written: the default sim is the planner's cell."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1
    namespace: dict[str, object] = {}
    with contextlib.redirect_stdout(io.StringIO()) as out:
        exec(compile(blocks[0], "README.md", "exec"), namespace)
    outcome: Any = namespace["outcome"]
    cup_g, spilled_g = outcome.cup_g, outcome.spilled_g
    assert cup_g > 100.0 > spilled_g, (cup_g, spilled_g)
    assert out.getvalue().split() == [str(cup_g), str(spilled_g)]


# -- every documented command, run ---------------------------------------------------------

@dataclass(frozen=True)
class Run:
    """How CI runs one documented command: the command as written, plus ``extra`` options
    appended (argparse keeps an option's last value), and what must come of it.

    ``extra`` placeholders: ``{cell}`` the endpoint of the test's own ``cell --sim``,
    ``{free}`` a fresh free loopback endpoint, ``{dead}`` one where nothing listens,
    ``{tmp}`` the run's scratch directory, ``{view}`` a free loopback ``HOST:PORT`` for
    ``--view``. ``kind``: ``run`` (to completion, in the scratch
    directory, so ``out/`` lands there), ``serve`` (until its ``serving`` line, stopped
    with Ctrl-C at the end), ``lab`` (needs the lab's hardware: run from the repository
    root against nothing and it must fail with the clear error ``expect`` says).
    """

    extra: tuple[str, ...] = ()
    why: str = ""
    expect: str = ""
    exit_code: int = ExitCode.OK
    kind: str = "run"


#: The test's own loopback ports instead of the defaults (7460, 7448): other people's
#: tests and cells share this host.
_OWN_PORT = "own loopback port, not the shared default"
_SHORT = "shortened for CI"
_LAB = "needs the lab; fails with a clear error without it"
#: What a client says when no cell answers (exit 3).
_NO_LAB1 = r"no cell lab1 at tcp/127\.0\.0\.1:\d+"
#: What a router's client says when no router answers (exit 2).
_NO_ROUTER = r"no Zenoh router accepted it at tcp/127\.0\.0\.1:7447"

#: Every documented command (as written, without its comment) → how CI runs it.
RUNS: dict[str, Run] = {
    "baxter-pour cell --sim --cell sim1": Run(
        ("--listen", "{cell}"), _OWN_PORT, r"cell sim1 \(simulated\) serving pour/sim1/trial",
        kind="serve"),
    "baxter-pour status --cell sim1": Run(
        ("--connect", "{cell}", "--timeout", "5"), _OWN_PORT,
        r"live nodes: .*controller[\s\S]*arm left state: [\d.]+ ms old[\s\S]*"
        r"scale weight: [\d.]+ ms old"),
    "baxter-pour trial --cell sim1 --t-f 1.9 --rate-f 0.97 --t-s 0.34 --t-r 1.8 --rate-r 0.98":
        Run(("--connect", "{cell}"), _OWN_PORT, r"measured [\d.]+ g"),
    "baxter-pour learn --cell sim1 --target 250 --tol 20": Run(
        ("--connect", "{cell}", "--library-keep", "8", "--max-pours", "6"),
        f"{_OWN_PORT}; {_SHORT}: a library of 8 kept pours, at most 6 learner pours",
        r"best parameters",
        exit_code=-1),
    "baxter-pour cells": Run(
        ("--connect", "{cell}", "--timeout", "5"), _OWN_PORT,
        r"sim1 +simulated +[0-9a-f]{8} +\S+ +(idle|busy|preparing) "),
    "baxter-pour trials list": Run(expect=r"learn-local[\s\S]*\d+ trial\(s\)"),
    "baxter-pour trials show 1": Run(
        expect=r"status +measured[\s\S]*recording +\S+\.mcap[\s\S]*wrote \S+\.png"),
    "baxter-pour plan --t-f 1.0 --rate-f 0.8 --t-s 1.0 --t-r 1.0 --rate-r 0.8 --out out/plan":
        Run(expect=r"pour planned: [\d.]+ s"),
    "baxter-pour sim render --out out/render": Run(
        ("--fps", "2", "--width", "64", "--height", "48"), f"{_SHORT}: 2 small frames per s",
        r"wrote \d+ frames to out/render and pour.gif"),
    "baxter-pour --log-level INFO campaign --protocol fig2": Run(
        ("--methods", "local", "--tols", "30", "--targets", "1", "--library-keep", "8",
         "--max-pours", "4"),
        f"{_SHORT}: one method, tolerance and target, a library of 8 kept pours",
        r"wrote .*fig2"),
    "baxter-pour cell --robot --config baxter_pour/examples/robot-cell.toml": Run(
        ("--listen", "{free}", "--connect", "{dead}"), f"{_LAB}; {_OWN_PORT}",
        r"is zenoh-bridge-ros1 reachable\?", ExitCode.USAGE, "lab"),
    "baxter-pour learn --cell lab1 --target 250 --tol 20": Run(
        ("--connect", "{dead}", "--connect-timeout", "1", "--store", "{tmp}/lab.db"),
        f"{_LAB}; its store in scratch, not the repo's out/", _NO_LAB1,
        ExitCode.UNREACHABLE, "lab"),
    "baxter-pour bench plan --out docs/benchmarks": Run(
        ("--repeats", "2", "--out", "{tmp}/bench"),
        f"{_SHORT}; records to scratch, not over the committed ones", r"wrote .*plan.json"),
    "baxter-pour bench link --duration 3 --out docs/benchmarks": Run(
        ("--duration", "0.3", "--rates", "100", "--out", "{tmp}/bench"), _SHORT,
        r"wrote .*link.json"),
    "baxter-pour bench sim --out docs/benchmarks": Run(
        ("--repeats", "1", "--out", "{tmp}/bench"), _SHORT, r"wrote .*sim.json"),
    "baxter-pour bench trial --repeats 21 --out docs/benchmarks": Run(
        ("--repeats", "1", "--out", "{tmp}/bench"), _SHORT, r"wrote .*trial.json"),
    "baxter-pour bench scale --out docs/benchmarks": Run(
        ("--quick", "--out", "{tmp}/bench"), _SHORT, r"wrote .*scale.json"),
    "baxter-pour bench learner --diagnose --jobs 2 --out docs/benchmarks": Run(
        ("--sizes", "25", "--targets", "3", "--seeds", "1", "--methods", "local", "--no-speed",
         "--diagnose", "--jobs", "1", "--out", "{tmp}/bench"), _SHORT, r"wrote .*learner.json"),
    "baxter-pour bench batch --seeds 3 --out docs/benchmarks": Run(
        ("--sizes", "20", "--targets", "3", "--batch", "1,2", "--seeds", "1",
         "--out", "{tmp}/bench"), _SHORT, r"wrote .*batch.json"),
    "baxter-pour bench campaign --out docs/benchmarks": Run(
        ("--quick", "--methods", "local", "--jobs", "1", "--out", "{tmp}/bench"),
        f"{_SHORT}: the local learner only, in this process", r"wrote .*campaign.json"),
    "baxter-pour bench campaign --cells 1,2 --seeds 2 --methods local --library-pours 20 "
    "--out docs/benchmarks": Run(
        ("--quick", "--cells", "2", "--out", "{tmp}/bench"),
        f"{_SHORT}: one fleet of two cell processes", r"wrote .*campaign-cells.json"),
    "baxter-pour bench report": Run(
        ("--check",), "checks the committed tables instead of rewriting them",
        r"tables up to date"),
    "baxter-pour scale --interface socketcan --channel can0 --node-id 1 --cell lab1 "
    "--duration 5": Run(
        ("--listen", "{free}"), f"{_LAB}; {_OWN_PORT}", r"cannot open CAN bus .*can0",
        ExitCode.USAGE, "lab"),
    "baxter-pour scale --interface socketcan --channel can0 --node-id 1 --eds "
    "drivers/scale/eds/flintec-pc6d.eds --cell lab1 --duration 5": Run(
        ("--listen", "{free}"), f"{_LAB}; {_OWN_PORT}", r"cannot open CAN bus .*can0",
        ExitCode.USAGE, "lab"),
    "baxter-pour doctor --robot baxter_pour/examples/robot-cell.toml": Run(
        ("--connect", "{dead}", "--listen", "{free}", "--timeout", "1", "--window", "0.2"),
        f"{_LAB}; {_OWN_PORT}", r"bridge\s+FAIL\s+no zenoh-bridge-ros1 discovery beacon",
        ExitCode.UNREACHABLE, "lab"),
    "baxter-pour doctor --robot lab1.toml": Run(
        expect=r"lab1\.toml", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the runbook's own TOML, written in the lab"),
    "baxter-pour doctor --robot lab1.toml --move --tare --json out/doctor.json": Run(
        expect=r"lab1\.toml", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the runbook's own TOML, written in the lab"),
    "baxter-pour --log-level INFO cell --robot --config lab1.toml": Run(
        expect=r"lab1\.toml", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the runbook's own TOML, written in the lab"),
    "baxter-pour status --cell lab1": Run(
        ("--connect", "{dead}", "--timeout", "1"), _LAB, _NO_LAB1, ExitCode.UNREACHABLE,
        "lab"),
    "baxter-pour trial --cell lab1 --t-f 1.0 --rate-f 0.5 --t-s 0.5 --t-r 1.0 --rate-r 0.5":
        Run(("--connect", "{dead}", "--connect-timeout", "1", "--store", "{tmp}/lab-trial.db"),
            f"{_LAB}; its store in scratch, not the repo's out/", _NO_LAB1,
            ExitCode.UNREACHABLE, "lab"),
    "baxter-pour turntable --interface virtual --emulate --cell sim1 --duration 5": Run(
        ("--duration", "1", "--listen", "{free}"), f"{_SHORT}; {_OWN_PORT}",
        r"turntable: publishing"),
    "baxter-pour turntable --config lab1.toml": Run(
        expect=r"lab1\.toml", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the runbook's own TOML, written in the lab"),
    "baxter-pour learn --target 150 --view": Run(
        ("--view", "{view}", "--library-keep", "7", "--max-pours", "1"),
        f"{_OWN_PORT}; {_SHORT}: a library of 7 kept pours, one learner pour",
        r"live view of cell sim: ws://127\.0\.0\.1:\d+ [\s\S]*best parameters",
        exit_code=-1),
    "baxter-pour cell --sim --view 127.0.0.1:8766": Run(
        ("--view", "{view}", "--listen", "{free}", "--duration", "1"),
        f"{_SHORT}; {_OWN_PORT}", r"live view of cell sim: ws://127\.0\.0\.1:\d+"),
    "baxter-pour router": Run(
        ("--listen", "{free}", "--duration", "1"), f"{_SHORT}; {_OWN_PORT}",
        r"router listening on tcp/127\.0\.0\.1:\d+"),
    "baxter-pour cell --sim --cell sim1 --router tcp/127.0.0.1:7447": Run(
        expect=_NO_ROUTER, exit_code=ExitCode.USAGE, kind="lab",
        why="needs `baxter-pour router` on 7447 (the shared default): fails with a clear "
            "error without it; tests/test_router.py runs it behind its own router"),
    "baxter-pour cell --sim --cell sim2 --router tcp/127.0.0.1:7447": Run(
        expect=_NO_ROUTER, exit_code=ExitCode.USAGE, kind="lab",
        why="needs `baxter-pour router` on 7447: fails with a clear error without it; "
            "tests/test_campaign_cells_e2e.py runs two cells behind their own router"),
    "baxter-pour cells --router tcp/127.0.0.1:7447": Run(
        expect=_NO_ROUTER, exit_code=ExitCode.USAGE, kind="lab",
        why="needs `baxter-pour router` on 7447: fails with a clear error without it; "
            "tests/test_cell_directory.py lists cells through its own router"),
    "baxter-pour campaign --protocol fig2 --cells 'sim*' --router tcp/127.0.0.1:7447": Run(
        ("--store", "{tmp}/cells.db"), expect=_NO_ROUTER, exit_code=ExitCode.USAGE,
        kind="lab",
        why="needs `baxter-pour router` on 7447 and its cells: fails with a clear error "
            "without them; tests/test_campaign_cells_e2e.py runs it behind its own router"),
    "baxter-pour campaign --protocol fig2 --methods local-noise --sweep "
    "'step_error=0.1,0.25' --cells 'sim*' --router tcp/127.0.0.1:7447": Run(
        ("--store", "{tmp}/sweep.db"), expect=_NO_ROUTER, exit_code=ExitCode.USAGE,
        kind="lab",
        why="needs `baxter-pour router` on 7447 and its cells: fails with a clear error "
            "without them; tests/test_campaign_dispatch.py runs a sweep campaign"),
    "baxter-pour status --cell sim1 --router tcp/127.0.0.1:7447": Run(
        expect=_NO_ROUTER, exit_code=ExitCode.USAGE, kind="lab",
        why="needs `baxter-pour router` on 7447: fails with a clear error without it"),
    "baxter-pour router --listen tcp/0.0.0.0:7447 --zenoh-config lab-router.json5": Run(
        expect=r"lab-router\.json5: no such file", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the lab router's own config"),
    "baxter-pour cell --sim --cell sim2 --router tcp/lab-router:7447 --zenoh-config "
    "lab-cell.json5": Run(
        expect=r"lab-cell\.json5: no such file", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the cell host's own config"),
    "baxter-pour status --cell sim2 --router tcp/lab-router:7447 --zenoh-config "
    "lab-client.json5": Run(
        expect=r"lab-client\.json5: no such file", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: the client host's own config"),
    "baxter-pour router --zenoh-config site-b-router.json5 --connect "
    "tcp/site-a-router:7447": Run(
        expect=r"site-b-router\.json5: no such file", exit_code=ExitCode.USAGE, kind="lab",
        why=f"{_LAB}: site B's router config"),
    "baxter-pour scale --interface virtual --emulate 120 --cell sim1 --duration 5": Run(
        ("--duration", "1", "--listen", "{free}"), f"{_SHORT}; {_OWN_PORT}",
        r"scale: ok 1(19\.[5-9]|20\.[0-4])\d* g"),
}

#: Each command's time limit, s (a stuck command fails instead of hanging the suite).
RUN_TIMEOUT_S = 120.0


def _unique_commands() -> list[str]:
    return list(dict.fromkeys(command for _, command in _documented_commands()))


def test_every_documented_command_has_a_run() -> None:
    """A new example in the docs needs its row in :data:`RUNS` (and an old row goes)."""
    assert set(_unique_commands()) == set(RUNS)


class _Env:
    """The runs' shared state: scratch directory, the test's own sim cell, the lab
    commands (started together: they mostly wait for hardware that is not there)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.cell_endpoint = loopback_endpoint(free_port())
        self.dead_endpoint = loopback_endpoint(free_port())
        self.cell: subprocess.Popen[str] | None = None
        self.cell_out: list[str] = []
        self.lab: dict[str, subprocess.Popen[str]] = {}
        self.env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}

    def argv(self, command: str) -> list[str]:
        extra = [w.format(cell=self.cell_endpoint, dead=self.dead_endpoint, tmp=self.tmp,
                          free=loopback_endpoint(free_port()),
                          view=f"127.0.0.1:{free_port()}") for w in RUNS[command].extra]
        return [sys.executable, "-m", "baxter_pour", *shlex.split(command)[1:], *extra]

    def popen(self, command: str, cwd: Path, **kw: Any) -> subprocess.Popen[str]:
        return subprocess.Popen(self.argv(command), cwd=cwd, env=self.env, text=True, **kw)

    def start_lab(self) -> None:
        for command, run in RUNS.items():
            if run.kind == "lab" and command not in self.lab:
                self.lab[command] = self.popen(command, ROOT, stdout=subprocess.PIPE,
                                               stderr=subprocess.STDOUT)

    def serve(self, command: str) -> str:
        """Start the cell and return its output up to its serving line."""
        expect = re.compile(RUNS[command].expect)
        log = (self.tmp / "cell.stderr").open("w")
        # Ctrl-C must reach it: a runner started as a background job (``cmd &`` in a
        # script) ignores SIGINT, and a child inherits that (Python then installs no
        # KeyboardInterrupt handler), so the cell's own default is restored.
        self.cell = self.popen(command, self.tmp, stdout=subprocess.PIPE, stderr=log,
                               preexec_fn=_default_sigint)
        log.close()
        assert self.cell.stdout is not None
        fd, seen = self.cell.stdout.fileno(), ""
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not expect.search(seen) and time.monotonic() < deadline:
            ready, _, _ = select.select([fd], [], [], deadline - time.monotonic())
            chunk = os.read(fd, 4096).decode() if ready else ""
            if not chunk:  # the cell exited (or the deadline passed)
                break
            seen += chunk
        self.cell_out.append(seen)
        return "".join(self.cell_out) + (self.tmp / "cell.stderr").read_text()

    def close(self) -> None:
        for proc in self.lab.values():
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
        if self.cell is not None:
            if self.cell.poll() is None:
                self.cell.send_signal(signal.SIGINT)  # "until Ctrl-C"
            try:
                out, _ = self.cell.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                self.cell.kill()
                out, _ = self.cell.communicate()
            self.cell_out.append(out)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="module")
def doc_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_Env]:
    env = _Env(tmp_path_factory.mktemp("doc-commands"))
    try:
        yield env
    finally:
        env.close()
    if env.cell is not None:  # Ctrl-C ends the cell cleanly, saying what it served
        assert env.cell.returncode == 0, "".join(env.cell_out)
        assert re.search(r"cell sim1: served \d+ trial\(s\)", "".join(env.cell_out))


@pytest.mark.slow
@pytest.mark.parametrize("command", _unique_commands())
def test_documented_command_runs(command: str, doc_env: _Env) -> None:
    """Every ``baxter-pour`` line of the docs' sh blocks, run as written (plus the options
    of its :data:`RUNS` row), in the order the docs give them."""
    run = RUNS[command]
    if run.kind == "serve":
        code, out = None, doc_env.serve(command)
        doc_env.start_lab()  # after the cell is up: their imports would slow its start
        assert doc_env.cell is not None
        if doc_env.cell.poll() is not None:
            code = doc_env.cell.returncode
    elif run.kind == "lab":
        doc_env.start_lab()
        proc = doc_env.lab[command]
        try:
            out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        code = proc.returncode
    else:
        if any("{cell}" in w for w in run.extra):
            assert doc_env.cell is not None, "the docs serve the cell before using it"
        proc = subprocess.run(doc_env.argv(command), cwd=doc_env.tmp, env=doc_env.env,
                              capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                              check=False)
        code, out = proc.returncode, proc.stdout + proc.stderr
    problems = []
    if run.kind != "serve" and run.exit_code >= 0 and code != run.exit_code:
        problems.append(f"exit {code}, expected {run.exit_code}")
    if run.kind == "serve" and code is not None:
        problems.append(f"exited {code} instead of serving")
    if run.exit_code < 0 and code not in (ExitCode.OK, ExitCode.FAILED):
        problems.append(f"exit {code}, expected 0 (target reached) or 1 (not reached)")
    if not re.search(run.expect, out):
        problems.append(f"no match for {run.expect!r}")
    if problems:
        pytest.fail(f"{command} ({run.why or 'as written'}): {'; '.join(problems)}\n{out}")
