"""Rendering stays out of CI except its error paths: clear errors naming the GL backend."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from baxter_pour.cli import build_parser
from sim.config import LiquidConfig, ScaleConfig, SimConfig
from sim.errors import RenderBackendError
from sim.render import render_pour


def test_unknown_gl_backend_is_a_clear_cli_error(tmp_path: Path) -> None:
    env = {**os.environ, "MUJOCO_GL": "nogl"}
    proc = subprocess.run(
        [sys.executable, "-m", "baxter_pour", "sim", "render", "--out", str(tmp_path)],
        env=env, capture_output=True, text=True, check=False, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "MUJOCO_GL='nogl'" in proc.stderr
    assert "egl" in proc.stderr
    assert "osmesa" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_gl_library_names_backend_and_package(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MUJOCO_GL", "osmesa")

    def no_gl(model: Any, width: int, height: int) -> Any:
        raise AttributeError("'NoneType' object has no attribute 'glGetError'")

    cfg = SimConfig(liquid=LiquidConfig(enabled=False), scale=ScaleConfig(interface=None))
    import numpy as np

    plan = (np.array([0.0, 0.1]), np.tile(np.asarray(cfg.arm.initial_q_rad), (2, 1)))
    with pytest.raises(RenderBackendError, match=r"MUJOCO_GL='osmesa'.*libosmesa6"):
        render_pour(cfg, plan, tmp_path, make_renderer=no_gl)


def test_cli_registers_sim_render_and_bench_sim() -> None:
    parser = build_parser()
    args = parser.parse_args(["sim", "render", "--out", "x"])
    assert callable(args.func)
    args = parser.parse_args(["bench", "sim", "--repeats", "1"])
    assert callable(args.func)
