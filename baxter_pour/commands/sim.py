"""``baxter-pour sim ...``: the simulated cell from the command line."""

from __future__ import annotations

import argparse
import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from baxter_pour.options import (
    add_geometry_argument,
    add_tilt_arguments,
    geometry_from_args,
    tilt_from_args,
)
from baxter_pour.progress import progress

log = logging.getLogger(__name__)

__all__ = ["register"]

#: ``sim render``'s default tilt: a partial pour (about 350 g into the cup in the default
#: cell).
RENDER_DEFAULT_TILT = (1.0, 0.6, 2.0, 1.0, 0.8)


def _render(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported
    from sim.render import check_gl_backend

    check_gl_backend()  # before anything imports mujoco, which rejects a bad MUJOCO_GL
    from sim.config import SimConfig
    from sim.render import render_pour
    from trajectories.plan import plan_pour
    from trajectories.tilt import TiltParams

    # The project's planner in the cell it plans for (one CellGeometry for both).
    cell = geometry_from_args(args)
    config = SimConfig.for_cell(cell)
    params = TiltParams(*tilt_from_args(args))
    plan = plan_pour(params, cell)
    # Frames to expect: the plan, then at least the sim's shortest settling.
    expected = math.ceil((plan.duration_s + config.settle_min_s) * args.fps)
    log.info("sim render: %.2f s pour planned, about %d frames of %dx%d px to %s",
             plan.duration_s, expected, args.width, args.height, args.out)
    with progress(total=expected, desc="sim render", unit="frame") as bar:
        files = render_pour(config, plan, Path(args.out), fps=args.fps, width=args.width,
                            height=args.height, seed=args.seed,
                            make_renderer=_counting_renderer(bar.update))
    pngs = [f for f in files if f.suffix == ".png"]
    print(f"wrote {len(pngs)} frames to {args.out}" + (
        f" and {files[-1].name}" if files and files[-1].suffix == ".gif" else ""))
    return 0


class _CountingRenderer:
    """A renderer that calls ``on_frame(1)`` after every frame it renders."""

    def __init__(self, renderer: Any, on_frame: Callable[[int], object]) -> None:
        self._renderer = renderer
        self._on_frame = on_frame

    def update_scene(self, *args: Any, **kwargs: Any) -> None:
        self._renderer.update_scene(*args, **kwargs)

    def render(self) -> Any:
        image = self._renderer.render()
        self._on_frame(1)
        return image

    def close(self) -> None:
        self._renderer.close()


def _counting_renderer(on_frame: Callable[[int], object]) -> Callable[[Any, int, int], Any]:
    """``render_pour``'s ``make_renderer``: MuJoCo's, counting the frames for a progress
    display (rendering ~150 frames takes tens of seconds)."""
    from sim.render import _make_renderer

    return lambda model, width, height: _CountingRenderer(_make_renderer(model, width, height),
                                                          on_frame)


def register(subparsers: Any) -> None:
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "sim", help="the simulated pouring cell (MuJoCo)"
    )
    sub = parser.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    render = sub.add_parser(
        "render", help="render a pour offscreen to PNG frames and a GIF (MUJOCO_GL=egl|osmesa)",
        description="Plans the pour of the tilt parameters in the cell of --geometry, "
                    "simulates it and saves a PNG frame every 1/--fps s of sim time, then "
                    "pour.gif; shows the frames' progress on stderr (a bar on a terminal, "
                    "plain lines otherwise). Needs an offscreen GL: MUJOCO_GL=egl (default) "
                    "or osmesa.")
    render.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_tilt_arguments(render, defaults=RENDER_DEFAULT_TILT)
    add_geometry_argument(render)
    render.add_argument("--fps", type=float, default=20.0, metavar="HZ",
                        help="frames per second of sim time, Hz")
    render.add_argument("--width", type=int, default=640, metavar="PX",
                        help="frame width, px")
    render.add_argument("--height", type=int, default=480, metavar="PX",
                        help="frame height, px")
    render.add_argument("--seed", type=int, default=0, help="the sim's seed")
    render.set_defaults(func=_render)
