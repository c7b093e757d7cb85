"""``baxter-pour sim ...``: the simulated cell from the command line."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

__all__ = ["register"]


def _render(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported
    from sim.render import check_gl_backend

    check_gl_backend()  # before anything imports mujoco, which rejects a bad MUJOCO_GL
    from sim.config import SimConfig
    from sim.render import render_pour
    from trajectories.cell import CellGeometry
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    # The project's planner in the cell it plans for (one CellGeometry for both).
    cell = CellGeometry.from_toml(args.cell) if args.cell else CellGeometry()
    config = SimConfig.for_cell(cell)
    params = TiltParams(args.t_f, args.rate_f, args.t_s, args.t_r, args.rate_r)
    plan = plan_pour(params, cell)
    files = render_pour(config, plan, Path(args.out), fps=args.fps, width=args.width,
                        height=args.height, seed=args.seed)
    pngs = [f for f in files if f.suffix == ".png"]
    print(f"wrote {len(pngs)} frames to {args.out}" + (
        f" and {files[-1].name}" if files and files[-1].suffix == ".gif" else ""))
    return 0


def register(subparsers: Any) -> None:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "sim", help="the simulated pouring cell (MuJoCo)"
    )
    sub = parser.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    render = sub.add_parser(
        "render", help="render a pour offscreen to PNG frames and a GIF (MUJOCO_GL=egl|osmesa)"
    )
    render.add_argument("--out", required=True, help="output directory")
    # Defaults: a partial pour (about 350 g into the cup in the default cell).
    render.add_argument("--t-f", type=float, default=1.0, help="forward tilt time, s")
    render.add_argument("--rate-f", type=float, default=0.6, help="forward tilt rate, rad/s")
    render.add_argument("--t-s", type=float, default=2.0, help="steady pouring time, s")
    render.add_argument("--t-r", type=float, default=1.0, help="reverse tilt time, s")
    render.add_argument("--rate-r", type=float, default=0.8, help="reverse tilt rate, rad/s")
    render.add_argument("--cell", default=None, help="cell geometry TOML (default cell if "
                        "omitted)")
    render.add_argument("--fps", type=float, default=20.0, help="frames per sim second")
    render.add_argument("--width", type=int, default=640)
    render.add_argument("--height", type=int, default=480)
    render.add_argument("--seed", type=int, default=0)
    render.set_defaults(func=_render)
