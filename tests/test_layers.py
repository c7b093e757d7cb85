"""The layer order is a contract: import-linter (configured in pyproject.toml) keeps it.

Bottom up: ``learner`` and ``trajectories`` (no project imports), ``drivers`` (its
foundation -- link, resources, clock, limits, worker -- below its devices), ``sim``,
``baxter_pour``. The second test proves the gate can fail: the same contracts, run on a
copy of the tree with one upward import added, are broken.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("baxter_pour", "sim", "drivers", "trajectories", "learner")


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.exists():
        pytest.fail("lint-imports is not installed; install the test extra: "
                    "pip install -e '.[test]'")
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(exe), "--no-cache", "--config", str(root / "pyproject.toml")],
                          cwd=root, env=env, capture_output=True, text=True, check=False)


def test_the_layer_contracts_are_kept() -> None:
    proc = _lint_imports(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout


@pytest.mark.parametrize(
    ("module", "upward"),
    [
        ("drivers/link/keys.py", "import baxter_pour.cli"),  # foundation -> application
        ("trajectories/tilt.py", "import drivers.errors"),  # bottom -> drivers
        ("drivers/link/session.py", "import drivers.scale.driver"),  # foundation -> device
    ],
)
def test_an_upward_import_breaks_the_contracts(tmp_path: Path, module: str, upward: str) -> None:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{upward}  # noqa\n")
    proc = _lint_imports(tmp_path)
    assert proc.returncode != 0, proc.stdout
    assert "BROKEN" in proc.stdout
    assert upward.split()[1].rsplit(".", 1)[0] in proc.stdout
