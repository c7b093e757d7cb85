"""The command line's shared option groups and their one meaning: ``--cell`` is always a
cell name (files are ``--geometry``/``--config``), the tilt and session options are the
same everywhere, clients find a local cell on the default port, ``--log-level``."""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from baxter_pour import options
from baxter_pour.cli import build_parser, main
from baxter_pour.errors import (
    BaxterPourError,
    CampaignError,
    CellError,
    CommandError,
    StoreError,
    TrialError,
)
from drivers.link.session import LinkSession, SessionConfig, free_port, loopback_endpoint
from trajectories.cell import CellGeometry

ROOT = Path(__file__).resolve().parents[1]
_TILT = ["--t-f", "1.0", "--rate-f", "0.8", "--t-s", "1.0", "--t-r", "1.0", "--rate-r", "0.8"]


def _options_of(argv: list[str]) -> dict[str, argparse.Action]:
    """The actions of the (sub)parser that ``argv`` selects, by option string."""
    parser = build_parser()
    for word in argv:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return {s: a for a in parser._actions for s in a.option_strings}


def test_the_application_has_one_exception_root() -> None:
    for cls in (TrialError, CellError, StoreError, CampaignError, CommandError):
        assert issubclass(cls, BaxterPourError)
    from baxter_pour.campaign import CampaignError as campaign_error
    from baxter_pour.cli import CommandError as command_error
    from baxter_pour.store import StoreError as store_error
    from baxter_pour.trial import TrialError as trial_error

    assert (campaign_error, command_error, store_error, trial_error) == (
        CampaignError, CommandError, StoreError, TrialError)


@pytest.mark.parametrize("command", [["trial"], ["plan"], ["sim", "render"], ["bench", "plan"],
                                     ["bench", "sim"], ["bench", "trial"]])
def test_every_command_with_a_tilt_has_the_same_tilt_options(command: list[str]) -> None:
    acts = _options_of(command)
    for flag, dest, what, unit in options.TILT_OPTIONS:
        assert acts[flag].dest == dest
        assert acts[flag].help is not None
        assert acts[flag].help.startswith(f"{what}, {unit} [")
    rest = ["--cell", "c"] if command == ["trial"] else ["--out", "x"]
    ns = build_parser().parse_args([*command, *_TILT, *rest])
    assert options.tilt_from_args(ns) == (1.0, 0.8, 1.0, 1.0, 0.8)


def test_trial_needs_every_tilt_parameter() -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["trial", "--cell", "c", *_TILT[:-2]])


@pytest.mark.parametrize("command", [["trial"], ["learn"], ["campaign"], ["status"], ["cell"],
                                     ["scale"]])
def test_every_networked_command_has_the_same_session_options(command: list[str]) -> None:
    acts = _options_of(command)
    assert acts["--listen"].metavar == acts["--connect"].metavar == "ENDPOINT"
    assert acts["--cell"].metavar == "NAME"  # --cell is a cell's name everywhere


@pytest.mark.parametrize("command", [["plan"], ["sim", "render"]])
def test_geometry_files_are_given_with_geometry_not_cell(command: list[str]) -> None:
    acts = _options_of(command)
    assert acts["--geometry"].metavar == "FILE"
    assert "--cell" not in acts
    ns = build_parser().parse_args([*command, "--geometry", "g.toml", "--out", "x"])
    assert ns.geometry == Path("g.toml")


def test_geometry_files_are_read_from_geometry(tmp_path: Path) -> None:
    geometry = tmp_path / "cell.toml"
    geometry.write_text(CellGeometry(turntable_speed_rad_s=0.25).to_toml())
    ns = build_parser().parse_args(["plan", "--geometry", str(geometry), "--out", "x"])
    assert options.geometry_from_args(ns) == CellGeometry(turntable_speed_rad_s=0.25)
    ns = build_parser().parse_args(["plan", "--out", "x"])
    assert options.geometry_from_args(ns) == CellGeometry()


def test_sim_cell_is_named_with_cell_and_robot_config_with_config() -> None:
    ns = build_parser().parse_args(["cell", "--sim", "--cell", "tele"])
    assert ns.sim
    assert ns.cell == "tele"
    ns = build_parser().parse_args(["cell", "--robot", "--config", "robot.toml"])
    assert ns.robot
    assert ns.config == Path("robot.toml")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["cell", "--sim", "--name", "tele"])


def test_robot_cell_without_a_config_says_what_to_do(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["cell", "--robot", "--duration", "0"]) == 2
    assert "--config FILE" in capsys.readouterr().err


def test_a_robot_config_named_otherwise_than_cell_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text('name = "lab1"\n')
    assert main(["cell", "--robot", "--config", str(cfg), "--cell", "lab2",
                 "--duration", "0"]) == 2
    assert "'lab2' is not the name" in capsys.readouterr().err


def test_status_finds_a_local_cell_on_the_default_port_like_trial_and_learn(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port()  # stands in for the default port: tests use free ports
    monkeypatch.setattr(options, "DEFAULT_CELL_PORT", port)
    for argv in (["status", "--cell", "c"], ["trial", "--cell", "c", *_TILT],
                 ["learn", "--cell", "c", "--target", "100"]):
        ns = build_parser().parse_args(argv)
        assert options.client_session_config(ns).connect == (loopback_endpoint(port),)
    with LinkSession(SessionConfig(listen=(loopback_endpoint(port),)), cell="deflt",
                     node="controller"):
        # Found there: alive, though it serves no streams (exit 1, each named).
        assert main(["status", "--cell", "deflt", "--timeout", "5"]) == 1
    out = capsys.readouterr().out
    assert "live nodes: controller" in out
    assert "missing streams: arm left state" in out


def test_log_level_option_sets_the_level(capsys: pytest.CaptureFixture[str]) -> None:
    root = logging.getLogger()
    before = root.level
    try:
        assert main(["--log-level", "debug", "trials", "--store", "/nonexistent/t.db"]) == 2
        assert root.level == logging.DEBUG
    finally:
        root.setLevel(before)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--log-level", "chatty", "trials"])


def test_logging_goes_to_stderr_and_leaves_stdout_to_the_command(tmp_path: Path) -> None:
    script = ("import logging\n"
              "from baxter_pour.logs import configure_logging\n"
              "configure_logging('INFO')\n"
              "logging.getLogger('baxter_pour.x').info('a line for the log')\n"
              "logging.getLogger('baxter_pour.x').debug('below the level')\n"
              "print('the output')\n")
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, check=True)
    assert r.stdout == "the output\n"
    assert "INFO baxter_pour.x: a line for the log" in r.stderr
    assert "below the level" not in r.stderr
