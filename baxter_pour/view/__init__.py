"""The live view: the running cell served to Foxglove over foxglove-sdk's WebSocket server
(``--view [HOST:]PORT`` on ``cell``, ``learn`` and ``campaign``; off by default).

This package's top level is light (the option's parsing and the config): importing it
imports neither foxglove nor Pinocchio, so a command without ``--view`` is unchanged.
:class:`~baxter_pour.view.live.LiveView` (in :mod:`baxter_pour.view.live`, which imports
foxglove) is the server itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import re

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_VIEW_HOST", "DEFAULT_VIEW_PORT", "LOOPBACK_HOSTS", "ViewConfig",
           "add_view_argument", "view_address", "view_config_from_args"]

#: Foxglove's default WebSocket port (the Foxglove app's "Open connection" dialog
#: suggests ws://localhost:8765; foxglove.start_server's default port).
DEFAULT_VIEW_PORT = 8765
#: Loopback only unless told otherwise: the view serves the cell's streams to anyone
#: who connects (no authentication in the ws-protocol).
DEFAULT_VIEW_HOST = "127.0.0.1"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")

_ADDRESS = re.compile(r"(?:(?P<host>\[[0-9a-fA-F:]+\]|[^:\[\]]+):)?(?P<port>[0-9]{1,5})")


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    """Where the live view listens and how often it redraws.

    ``host``/``port``: the WebSocket server's address (port 0: a free one, for tests).
    ``stream_max_hz``: how often the view takes the newest samples of the streams, per
    second of wall time (the newest joint state and turntable state, the newest weight
    readings; the others are dropped in Zenoh, never decoded: a simulated trial streams
    several times faster than real time, a viewer needs no more than its display rate,
    and the recordings keep every message). ``scene_max_hz``: at most this many ``/tf``
    and ``/scene`` updates per second of wall time (forward kinematics of every link per
    update, about 1 ms). ``latched_period_s``: ``/robot_description`` and ``/library`` are
    sent again this often, so that a client that connects later gets them."""

    host: str = DEFAULT_VIEW_HOST
    port: int = DEFAULT_VIEW_PORT
    name: str = "baxter-pour"
    stream_max_hz: float = 60.0
    scene_max_hz: float = 30.0
    latched_period_s: float = 2.0

    def __post_init__(self) -> None:
        from baxter_pour.errors import CommandError

        if not 0 <= self.port < 65536:
            raise CommandError(f"view port {self.port!r} is not 0-65535")
        for name in ("stream_max_hz", "scene_max_hz"):
            if not getattr(self, name) > 0:
                raise CommandError(f"view {name} {getattr(self, name)!r} must be > 0")
        if not self.latched_period_s > 0:
            raise CommandError(f"view latched_period_s {self.latched_period_s!r} must be > 0")

    @property
    def loopback(self) -> bool:
        return self.host in LOOPBACK_HOSTS

    def url(self, port: int | None = None) -> str:
        """The ws:// URL to give Foxglove (``port``: the one actually bound)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port if port is None else port}"


def view_address(text: str) -> ViewConfig:
    """The ``type=`` of ``--view``: ``[HOST:]PORT`` (e.g. ``8765``, ``127.0.0.1:8765``,
    ``0.0.0.0:8765``, ``[::1]:8765``), else a usage error naming the value."""
    m = _ADDRESS.fullmatch(text.strip())
    if m is None or not 0 < int(m["port"]) < 65536:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not [HOST:]PORT, e.g. {DEFAULT_VIEW_PORT} or "
            f"{DEFAULT_VIEW_HOST}:{DEFAULT_VIEW_PORT}")
    host = (m["host"] or DEFAULT_VIEW_HOST).strip("[]")
    return ViewConfig(host=host, port=int(m["port"]))


view_address.__name__ = "[HOST:]PORT"


def add_view_argument(parser: argparse.ArgumentParser) -> None:
    """``--view [HOST:]PORT``: serve the live view (off by default; ``--view`` alone:
    127.0.0.1:8765)."""
    parser.add_argument(
        "--view", nargs="?", type=view_address, default=None,
        const=ViewConfig(), metavar="[HOST:]PORT",
        help="serve a live view of the cell to Foxglove (Open connection → Foxglove "
             f"WebSocket → ws://{DEFAULT_VIEW_HOST}:{DEFAULT_VIEW_PORT}; see docs/view.md): "
             f"--view alone listens on {DEFAULT_VIEW_HOST}:{DEFAULT_VIEW_PORT}; a host "
             "other than loopback serves anyone who can reach it (warned). Off by default")


def view_config_from_args(args: argparse.Namespace) -> ViewConfig | None:
    """The ``--view`` of ``args`` (None: off), with the non-loopback warning."""
    config: ViewConfig | None = getattr(args, "view", None)
    if config is not None and not config.loopback:
        log.warning("--view %s:%d is not on loopback: anyone who can reach this host can "
                    "watch the cell (the Foxglove WebSocket protocol has no authentication)",
                    config.host, config.port)
    return config
