"""Serve an :class:`~drivers.arm.interface.ArmInterface` on the link, behind the watchdog.

Subscribes to ``pour/<cell>/arm/<limb>/command``, watches the controller sessions'
liveliness tokens ``pour/<cell>/alive/<controller>/<id>`` (the watchdog binds to one: see
:mod:`drivers.arm.watchdog`; a controller declares its token with
:func:`declare_controller` and names the id in every command), forwards accepted
commands to the arm, and
publishes :class:`~drivers.link.messages.JointState` on ``.../state`` at
``state_rate_hz`` with the watchdog's status and reason — unless the arm reports a hardware
state (disabled, e-stop, stopped, error, not ready): that one wins, with the arm's reason,
and the watchdog holds. Every arm (the Baxter bridge, the simulated arm) is served by this
one class, so the contract tests cover them all.

Closing stops serving and never disables the arm (a disabled Baxter goes limp holding the
bottle): only an explicit ``disable()`` on the arm does.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Self

import zenoh

from drivers import resources
from drivers.arm.interface import ArmInterface
from drivers.arm.watchdog import Watchdog, WatchdogConfig
from drivers.errors import ArmError, CommandRejected, DriverError, UnknownController
from drivers.limits import JointLimits
from drivers.link import MessageError, keys
from drivers.link.messages import (
    HARDWARE_STATES,
    ArmStatus,
    JointCommand,
    JointState,
    decode,
    encode,
)
from drivers.link.session import STATE_QOS, LinkSession
from drivers.worker import Worker

__all__ = ["ArmEndpoint", "ArmEndpointConfig", "declare_controller"]

# Holds and rejections are logged by the watchdog; the endpoint logs the arm's faults.
logger = logging.getLogger(__name__)


def declare_controller(session: LinkSession, node: str = "controller") -> str:
    """Declare this session's controller token ``pour/<cell>/alive/<node>/<id>`` (``id``:
    the Zenoh session's id; the token lives until the session closes) and return the id,
    which every :class:`JointCommand` of this controller carries as ``controller_id``."""
    controller_id = str(session.raw.zid())
    token = session.raw.liveliness().declare_token(
        keys.controller_alive(session.cell, node, controller_id))
    session._declare(token)  # the session keeps it (a dropped token is undeclared)
    return controller_id


@dataclass(frozen=True)
class ArmEndpointConfig:
    """Which arm of which cell, who commands it, how often states go out."""

    cell: str
    limb: str = "left"
    controller_node: str = "controller"
    state_rate_hz: float = 100.0
    enable_timeout_s: float = 2.0
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)


class ArmEndpoint:
    """``with ArmEndpoint(config, session, arm, limits): ...`` serves the arm until closed."""

    def __init__(
        self,
        config: ArmEndpointConfig,
        session: LinkSession,
        arm: ArmInterface,
        limits: JointLimits,
    ) -> None:
        self.config = config
        self.session = session
        self.arm = arm
        self.watchdog = Watchdog(config.watchdog, limits, arm.joint_names)
        self._worker = Worker(f"arm-endpoint-{config.cell}-{config.limb}", self._run)
        self._seq = 0
        self._pub_lock = threading.Lock()
        self._last_state: JointState | None = None
        self._entities: list[object] = []
        self.rejected = 0
        self.last_error: DriverError | MessageError | None = None

    def start(self) -> Self:
        if self._worker.running:
            return self
        cfg = self.config
        self.arm.connect()
        self.arm.enable(cfg.enable_timeout_s)
        self._last_state = self.arm.read_state(cfg.enable_timeout_s)
        self._state_pub = self.session.publisher(keys.arm_state(cfg.cell, cfg.limb), STATE_QOS)
        self._entities.append(self._state_pub)
        self._entities.append(self.session.watch_liveliness(
            keys.controller_alive_all(cfg.cell, cfg.controller_node),
            lambda key, alive: self._on_controller(key.rsplit("/", 1)[-1], alive),
        ))
        self._entities.append(
            self.session.subscribe(keys.arm_command(cfg.cell, cfg.limb), self._on_command)
        )
        resources.track(self, "arm-endpoint", f"{cfg.cell}/{cfg.limb}")
        self._worker.start()
        return self

    def close(self) -> None:
        self._worker.stop()
        for entity in reversed(self._entities):
            if self.session.is_open:
                self.session.undeclare(entity)
        self._entities.clear()
        try:
            self.arm.hold()  # never disable: see the module doc
        finally:
            self.arm.close()
            resources.untrack(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- callbacks (Zenoh threads: short, never raise) -------------------------------------
    def _on_controller(self, controller_id: str, alive: bool) -> None:
        was = self.watchdog.status
        self.watchdog.controller_token(controller_id, alive)
        if was == ArmStatus.TRACKING and self.watchdog.status == ArmStatus.HOLDING:
            self.arm.hold()
            self._publish_state()

    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            cmd = decode(sample.payload.to_bytes(), JointCommand)
            measured = self._last_state.positions_rad if self._last_state else None
            positions, velocities = self.watchdog.accept_command(
                cmd, self._measured_in_order(measured))
            self.arm.send(positions, velocities)
        except UnknownController:
            self.rejected += 1  # not our controller's: the arm carries on (logged)
        except (MessageError, CommandRejected) as exc:
            # Reported, not swallowed: the next state carries status HOLDING and the reason.
            self.rejected += 1
            self.last_error = exc
            if isinstance(exc, MessageError):
                self.watchdog.hold(f"malformed command: {exc}")
            self.arm.hold()
            self._publish_state()

    def _measured_in_order(self, measured: list[float] | None) -> list[float] | None:
        if measured is None or self._last_state is None:
            return None
        by_name = dict(zip(self._last_state.names, measured, strict=True))
        return [by_name[n] for n in self.arm.joint_names] if all(
            n in by_name for n in self.arm.joint_names) else None

    # -- state loop ----------------------------------------------------------------------
    def _publish_state(self) -> None:
        st = self._last_state
        if st is None:
            return
        with self._pub_lock:
            self._seq += 1
            seq = self._seq
        if st.status in HARDWARE_STATES:  # the robot's own state wins
            status, reason = st.status, st.reason
        else:
            status, reason = self.watchdog.status.value, self.watchdog.reason
        out = JointState(
            seq=seq,
            stamp_ns=time.time_ns(),
            names=st.names,
            positions_rad=st.positions_rad,
            velocities_rad_s=st.velocities_rad_s,
            efforts_nm=st.efforts_nm,
            status=status,
            reason=reason,
            command_seq=self.watchdog.last_seq,
        )
        self._state_pub.put(encode(out))

    def _run(self) -> None:
        period = 1.0 / self.config.state_rate_hz
        next_t = time.monotonic()
        while not self._worker.stop_event.is_set():
            if self.watchdog.poll():
                self.arm.hold()
            try:
                st = self._last_state = self.arm.read_state(timeout_s=period)
                if st.status in HARDWARE_STATES and self.watchdog.status == ArmStatus.TRACKING:
                    self.watchdog.hold(f"arm {st.status}"
                                       + (f": {st.reason}" if st.reason else ""))
                    self.arm.hold()
            except ArmError as exc:
                if self.last_error is None or str(self.last_error) != str(exc):
                    logger.warning("arm endpoint %s/%s: no state: %s", self.config.cell,
                                   self.config.limb, exc)  # once per distinct fault
                self.last_error = exc
            self._publish_state()
            next_t += period
            self._worker.stop_event.wait(max(0.0, next_t - time.monotonic()))
