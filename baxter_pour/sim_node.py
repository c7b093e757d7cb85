"""The simulated cell as a link node: the MuJoCo cell served on the same keys as a real one.

One process, one Zenoh session (node ``sim`` by default, liveliness token
``pour/<cell>/alive/sim``), serving:

- the left arm on ``pour/<cell>/arm/left/{command,state}`` through
  :class:`~drivers.arm.endpoint.ArmEndpoint` (watchdog, limits from the URDF) over a
  :class:`~sim.arm.SimArm` in REAL_TIME mode;
- the scale on ``pour/<cell>/scale/weight`` and the ``pour/<cell>/scale/tare``
  queryable: the sim's emulated transmitter sends its CAN frames on a python-can
  ``virtual`` bus (channel ``baxter-pour-<cell>`` by default) and the real driver,
  :class:`~drivers.scale.node.ScaleNode`, reads them — the lab's code path;
- the turntable on ``pour/<cell>/turntable/state``
  (:class:`~drivers.link.messages.TurntableState`) at ``turntable_rate_hz``.

Python API (``baxter-pour cell --sim`` wires to it)::

    with SimCellNode(SimCellConfig(cell="sim1", session=SessionConfig(...))) as node:
        node.wait_stopped()            # or serve until a signal: run_sim_cell(config)

``node.arm`` (the :class:`SimArm`; ``node.arm.sim_state()`` for the liquid's true
accounts) and ``node.endpoint`` are available once started.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType
from typing import Any, Self

from drivers import resources
from drivers.arm.endpoint import ArmEndpoint, ArmEndpointConfig
from drivers.arm.watchdog import WatchdogConfig
from drivers.limits import baxter_left_arm_limits
from drivers.link import keys
from drivers.link.messages import TurntableState, encode
from drivers.link.session import STATE_QOS, LinkSession, SessionConfig
from drivers.scale.driver import ScaleConfig as ScaleDriverConfig
from drivers.scale.node import ScaleNode
from drivers.scale.profile import ScaleProfile
from sim.arm import ClockMode, SimArm
from sim.config import SimConfig
from sim.errors import SimConfigError
from sim.pour import PourSim

__all__ = ["SimCellConfig", "SimCellNode", "run_sim_cell"]


@dataclass(frozen=True)
class SimCellConfig:
    """What the simulated cell node serves and how.

    ``sim``: the cell; its scale's ``interface`` must be ``"virtual"`` (the driver reads
    the frames in this process); ``can_channel`` ``None`` picks ``baxter-pour-<cell>``.
    """

    cell: str
    session: SessionConfig = field(default_factory=SessionConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    seed: int = 0
    node: str = "sim"
    controller_node: str = "controller"
    arm_state_rate_hz: float = 100.0
    turntable_rate_hz: float = 50.0
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    can_channel: str | None = None

    def __post_init__(self) -> None:
        keys.validate_name(self.cell, "cell")
        keys.validate_name(self.node, "node")
        for name in ("arm_state_rate_hz", "turntable_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value <= 1000):
                raise SimConfigError(f"{name}={value!r} must be in (0, 1000] Hz")
        if self.sim.scale.interface != "virtual":
            raise SimConfigError(
                f"sim.scale.interface={self.sim.scale.interface!r}: the node reads the emulated "
                "scale's frames on a python-can 'virtual' bus"
            )

    @property
    def sim_config(self) -> SimConfig:
        """``sim`` with the scale on this node's CAN channel."""
        channel = self.can_channel or f"baxter-pour-{self.cell}"
        return dataclasses.replace(
            self.sim, scale=dataclasses.replace(self.sim.scale, can_channel=channel))


class SimCellNode:
    """``with SimCellNode(config) as node: ...`` serves the simulated cell until closed."""

    def __init__(self, config: SimCellConfig) -> None:
        self.config = config
        self._sim: PourSim | None = None
        self._session: LinkSession | None = None
        self._arm: SimArm | None = None
        self._endpoint: ArmEndpoint | None = None
        self._scale: ScaleNode | None = None
        self._turntable_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.turntable_published = 0

    @property
    def arm(self) -> SimArm:
        if self._arm is None:
            raise SimConfigError("SimCellNode is not started")
        return self._arm

    @property
    def endpoint(self) -> ArmEndpoint:
        if self._endpoint is None:
            raise SimConfigError("SimCellNode is not started")
        return self._endpoint

    def start(self) -> Self:
        if self._session is not None:
            return self
        cfg = self.config
        sim_cfg = cfg.sim_config
        self._stop.clear()
        resources.track(self, "sim-cell-node", cfg.cell)
        try:
            self._sim = PourSim(sim_cfg, seed=cfg.seed)
            self._sim.open()
            self._session = LinkSession(cfg.session, cell=cfg.cell, node=cfg.node).open()
            self._scale = ScaleNode(
                ScaleDriverConfig(
                    interface="virtual", channel=sim_cfg.scale.can_channel,
                    profile=ScaleProfile(node_id=sim_cfg.scale.node_id),
                    period_s=1.0 / sim_cfg.scale.rate_hz,
                ),
                self._session, cfg.cell,
            ).start()
            self._arm = SimArm(self._sim, ClockMode.REAL_TIME)
            self._endpoint = ArmEndpoint(
                ArmEndpointConfig(cell=cfg.cell, limb="left", controller_node=cfg.controller_node,
                                  state_rate_hz=cfg.arm_state_rate_hz, watchdog=cfg.watchdog),
                self._session, self._arm, baxter_left_arm_limits(),
            ).start()
            self._turntable_pub = self._session.publisher(keys.turntable_state(cfg.cell),
                                                          STATE_QOS)
            self._turntable_thread = threading.Thread(
                target=self._run_turntable, name=f"sim-turntable-{cfg.cell}", daemon=True)
            self._turntable_thread.start()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        self._stop.set()
        thread, self._turntable_thread = self._turntable_thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        endpoint, self._endpoint = self._endpoint, None
        scale, self._scale = self._scale, None
        session, self._session = self._session, None
        sim, self._sim = self._sim, None
        self._arm = None
        try:
            if endpoint is not None:
                endpoint.close()  # holds the arm and stops its stepping thread
            if scale is not None:
                scale.close()
        finally:
            try:
                if session is not None:
                    session.close()
            finally:
                if sim is not None:
                    sim.close()
                resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop(self) -> None:
        """Ask :meth:`wait_stopped` to return (safe from a signal handler or another thread)."""
        self._stop.set()

    def wait_stopped(self, timeout_s: float | None = None) -> bool:
        """Block until :meth:`stop` is called; True if it was (False on timeout)."""
        return self._stop.wait(timeout_s)

    def _run_turntable(self) -> None:
        arm = self._arm
        assert arm is not None
        speed = self.config.sim.cell.angular_speed_rad_s
        period = 1.0 / self.config.turntable_rate_hz
        next_t = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            angle = arm.sim_state().turntable_angle_rad
            seq += 1
            self._turntable_pub.put(encode(TurntableState(
                seq=seq, stamp_ns=time.time_ns(),
                angle_rad=math.remainder(angle, 2 * math.pi), speed_rad_s=speed,
            )))
            self.turntable_published = seq
            next_t += period
            now = time.monotonic()
            if next_t < now:
                next_t = now
            self._stop.wait(next_t - now)


def run_sim_cell(config: SimCellConfig, stop: threading.Event | None = None) -> int:
    """Serve the simulated cell until ``stop`` is set, or (``stop`` None, main thread)
    until SIGINT or SIGTERM. Returns 0 (an exit status)."""
    event = stop if stop is not None else threading.Event()
    previous: dict[signal.Signals, Callable[[int, FrameType | None], Any] | int | None] = {}
    if stop is None:
        def on_signal(signum: int, frame: FrameType | None) -> None:
            event.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        with SimCellNode(config):
            while not event.wait(0.5):  # a timed wait: signal handlers get to run
                pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0
