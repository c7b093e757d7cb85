"""The robot cell's ``[scale]`` section: ScaleConfig's fields, the EDS beside the TOML."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from baxter_pour.cell.robot import RobotCellConfig
from baxter_pour.errors import CellError
from drivers.scale.eds import PC6D_EDS

EXAMPLE = Path(__file__).resolve().parents[1] / "baxter_pour" / "examples" / "robot-cell.toml"


def _toml(tmp_path: Path, scale: str) -> Path:
    path = tmp_path / "lab1.toml"
    path.write_text(f'name = "lab1"\n[scale]\n{scale}\n')
    return path


def test_the_example_scale_is_the_device_s_period_and_the_emulated_eds() -> None:
    cfg = RobotCellConfig.from_toml(EXAMPLE).scale_config()
    assert cfg.period_s == 0.05  # a PC6D's 20 Hz, not the 20 ms that made it stale
    assert cfg.event_timer_ms == 50
    assert cfg.weight == "counts"
    assert cfg.heartbeat_ms == 0
    assert cfg.configure


def test_the_eds_is_found_beside_the_toml(tmp_path: Path) -> None:
    shutil.copy(PC6D_EDS, tmp_path / "pc6d.eds")
    cfg = RobotCellConfig.from_toml(_toml(tmp_path, 'eds = "pc6d.eds"\nnode_id = 3\n'
                                          'weight = "real32"')).scale_config()
    assert cfg.eds == tmp_path / "pc6d.eds"
    assert cfg.profile.node_id == 3
    assert cfg.weight == "real32"


@pytest.mark.parametrize(("scale", "match"), [
    ('eds = "missing.eds"', r"eds = 'missing.eds': no such file"),
    ("eds = 3", "eds must be a file name"),
])
def test_a_bad_eds_is_refused_naming_it(tmp_path: Path, scale: str, match: str) -> None:
    with pytest.raises(CellError, match=match):
        RobotCellConfig.from_toml(_toml(tmp_path, scale))


@pytest.mark.parametrize(("scale", "match"), [
    ('weight = "float"', r"weight='float'"),
    ("node_id = 200", "node_id=200"),
    ("heartbeat_ms = 70000", "heartbeat_ms=70000"),
    ("no_such_field = 1", "no_such_field"),
])
def test_a_bad_scale_setting_is_a_cell_error_naming_it(tmp_path: Path, scale: str,
                                                       match: str) -> None:
    with pytest.raises(CellError, match=r"\[scale\] section: .*" + match):
        RobotCellConfig.from_toml(_toml(tmp_path, scale)).scale_config()
