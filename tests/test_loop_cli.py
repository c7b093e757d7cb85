"""CLI of the closed loop: help with units, errors that say what to do."""

from __future__ import annotations

from pathlib import Path

import pytest

from baxter_pour.cli import main


@pytest.mark.parametrize(("command", "words"), [
    (["trial"], ["forward tilt time, s", "reverse tilt rate, rad/s", "--json"]),
    (["learn"], ["target mass, grams", "tolerance, grams", "--cell"]),
    (["campaign"], ["fig2", "fig3", "--methods"]),
    (["cell"], ["--sim", "--robot", "TOML"]),
    (["trials"], ["export", "FILE.csv"]),
    (["bench", "trial"], ["--repeats"]),
])
def test_help_names_units_and_options(command: list[str], words: list[str],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for w in words:
        assert w in text


def test_trials_without_a_store_says_what_to_do(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["trials", "--store", str(tmp_path / "none.db")]) == 2
    assert "run a campaign first or pass --store" in capsys.readouterr().err


def test_unknown_method_is_a_user_error(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["campaign", "--protocol", "fig2", "--methods", "local,svm",
                 "--store", str(tmp_path / "t.db")]) == 2
    assert "unknown method 'svm'" in capsys.readouterr().err


def test_a_bad_robot_config_names_the_problem(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "robot.toml"
    cfg.write_text('name = "lab1"\n[baxter]\nspeed = 2\n[zenoh]\nlisten = ["tcp/127.0.0.1:0"]\n')
    assert main(["cell", "--robot", "--config", str(cfg), "--duration", "0"]) == 2
    assert "[baxter] section" in capsys.readouterr().err


def test_trials_last_says_how_many_of_how_many(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    from baxter_pour.store import TrialStore

    store = tmp_path / "t.db"
    with TrialStore(store) as s:
        for i in range(5):
            s.begin(trial_id=f"t{i}", params=(1.0, 0.5, 1.0, 1.0, 0.5),
                    cell={"name": "sim"}, simulated=True, role="teleop", campaign="teleop")
    assert main(["trials", "--store", str(store), "--last", "3"]) == 0
    out = capsys.readouterr().out
    assert "3 of 5 trial(s)" in out
    assert main(["trials", "--store", str(store), "--last", "0"]) == 2
