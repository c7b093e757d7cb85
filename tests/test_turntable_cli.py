"""``baxter-pour turntable``: the node with an emulated drive, its options over the robot
TOML's [turntable] section, and its refusals (exit 2 with the reason)."""

from __future__ import annotations

from pathlib import Path

import pytest

from baxter_pour.cell import RobotCellConfig
from baxter_pour.cli import main
from baxter_pour.errors import CellError
from drivers.link.session import free_port, loopback_endpoint

EXAMPLE = Path(__file__).resolve().parents[1] / "baxter_pour" / "examples" / "robot-cell.toml"


def test_the_node_runs_an_emulated_drive_and_publishes(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    code = main(["turntable", "--cell", "t1", "--interface", "virtual", "--emulate", "0.5",
                 "--channel", "turntable-cli", "--duration", "1.0",
                 "--listen", loopback_endpoint(free_port())])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "turntable: t1 from virtual:turntable-cli node 5" in out
    assert "turntable: publishing" in out
    published = int(out.rsplit("published ", 1)[1].split()[0])
    assert published > 10


def test_the_robot_toml_gives_the_cell_and_the_section(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    rc = RobotCellConfig.from_toml(EXAMPLE)
    tcfg = rc.turntable_config()
    assert (tcfg.source, tcfg.node_id, tcfg.channel) == ("cia402", 5, "can0")
    # The options override the TOML: the example's socketcan can0 becomes a virtual bus.
    code = main(["turntable", "--config", str(EXAMPLE), "--interface", "virtual",
                 "--emulate", "--duration", "0.5", "--channel", "turntable-cli-2",
                 "--listen", loopback_endpoint(free_port())])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "turntable: lab1 from virtual:turntable-cli-2 node 5" in out


@pytest.mark.parametrize(("argv", "message"), [
    (["--interface", "socketcan", "--emulate"], "--emulate needs --interface virtual"),
    (["--interface", "virtual", "--emulate", "--source", "index"], "--source cia402"),
    (["--interface", "virtual", "--emulate", "--node-id", "0"], "node_id=0"),
    (["--source", "index"], "needs speed_rad_s"),
    (["--interface", "virtual", "--channel", "nobody-here", "--duration", "0.1"],
     "no SDO answer"),
])
def test_refusals_exit_2_with_the_reason(argv: list[str], message: str,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["turntable", "--cell", "t1", "--listen", loopback_endpoint(free_port()),
                 *argv])
    assert code == 2
    assert message in capsys.readouterr().err


def test_a_bad_turntable_section_names_the_file_and_the_key(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(EXAMPLE.read_text().replace("node_id = 5 ", "nodeid = 5 "))
    with pytest.raises(CellError, match=r"robot\.toml: \[turntable\]: unknown keys \['nodeid'\]"):
        RobotCellConfig.from_toml(path)
    path.write_text(EXAMPLE.read_text().replace("max_age_s = 0.25", "max_age_s = -1"))
    with pytest.raises(CellError, match=r"max_age_s=-1"):
        RobotCellConfig.from_toml(path)
