"""Offscreen rendering of a pour to PNG frames (and a GIF), with MuJoCo's ``Renderer``.

The OpenGL backend is MuJoCo's ``MUJOCO_GL`` (``egl`` or ``osmesa`` headless, ``glfw``
with a display), read when ``mujoco`` is first imported: the command line sets it to
``egl`` unless it is set already. Without a working backend :class:`RenderBackendError`
names the backend and the Debian package that provides it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim.config import SimConfig
from sim.errors import RenderBackendError

__all__ = ["GL_BACKENDS", "check_gl_backend", "render_pour"]

logger = logging.getLogger(__name__)

#: MUJOCO_GL value → Debian package that provides the library.
GL_BACKENDS: dict[str, str] = {"egl": "libegl1", "osmesa": "libosmesa6", "glfw": "libglfw3"}


def check_gl_backend() -> str:
    """The configured MUJOCO_GL backend, or :class:`RenderBackendError` if it is unknown."""
    backend = os.environ.get("MUJOCO_GL", "")
    if backend not in GL_BACKENDS:
        raise RenderBackendError(
            f"MUJOCO_GL={backend!r} is not an offscreen OpenGL backend MuJoCo knows; "
            f"set it to one of {', '.join(GL_BACKENDS)}"
        )
    return backend


def _make_renderer(model: Any, width: int, height: int) -> Any:
    import mujoco

    return mujoco.Renderer(model, height=height, width=width)


def render_pour(
    config: SimConfig,
    plan: Any,
    out_dir: Path,
    *,
    fps: float = 25.0,
    width: int = 640,
    height: int = 480,
    seed: int = 0,
    gif: bool = True,
    make_renderer: Callable[[Any, int, int], Any] = _make_renderer,
) -> list[Path]:
    """Simulate ``plan`` and save a frame every 1/fps s of sim time to ``out_dir``.

    Returns the written files (PNGs, then ``pour.gif`` when ``gif``).
    """
    backend = check_gl_backend()
    from PIL import Image

    from sim.pour import PourSim

    out_dir.mkdir(parents=True, exist_ok=True)
    frames: list[Image.Image] = []
    written: list[Path] = []
    with PourSim(config, seed=seed) as sim:
        try:
            renderer = make_renderer(sim.model, width, height)
        except Exception as exc:  # mujoco raises several types for a missing GL library
            package = GL_BACKENDS[backend]
            raise RenderBackendError(
                f"offscreen rendering with MUJOCO_GL={backend!r} failed ({exc}); install "
                f"the {backend} library (Debian: apt-get install {package}) or set "
                f"MUJOCO_GL to another of {', '.join(GL_BACKENDS)}"
            ) from exc
        try:
            def snap(s: PourSim) -> None:
                renderer.update_scene(s.data, camera="overview")
                image = Image.fromarray(renderer.render())
                path = out_dir / f"frame_{len(frames):04d}.png"
                image.save(path)
                frames.append(image)
                written.append(path)

            sim.run(plan, callback=snap, callback_period_s=1.0 / fps)
        finally:
            renderer.close()
    if gif and frames:
        path = out_dir / "pour.gif"
        frames[0].save(path, save_all=True, append_images=frames[1:],
                       duration=round(1000 / fps), loop=0)
        written.append(path)
    return written
