"""A CANopen node's NMT state, followed from its error-control frames (``0x700 + node``).

CiA 301 §7.2.8.3: a node sends one boot-up frame (state byte 0x00) after every power-up or
reset, and is then pre-operational until an NMT start; with a producer heartbeat time
(object 0x1017, ms; 0 = off) it sends a heartbeat with its state (0x04 stopped, 0x05
operational, 0x7F pre-operational) every period. The top bit of the state byte is node
guarding's toggle bit, not part of the state. A heartbeat consumer judges the producer
lost when no heartbeat arrived within its consumer time, which CiA 301 requires to be
longer than the producer time; here it is ``heartbeat_time_s * tolerance``.

The clock is injected (``now_s``): the wall clock's ``time.monotonic`` on a real bus, the
simulated cell's time line there, so that loss is judged on the time the frames live on.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from enum import StrEnum

from drivers.cia301.cob import NmtState
from drivers.errors import Cia301Error

__all__ = ["HEARTBEAT_TOLERANCE", "NmtEvent", "NmtTracker", "nmt_state_name"]

logger = logging.getLogger(__name__)

#: Heartbeat consumer time / producer time: 1.5 periods without a heartbeat = lost.
HEARTBEAT_TOLERANCE = 1.5


class NmtEvent(StrEnum):
    """What an error-control frame (or its absence) told the tracker."""

    BOOT_UP = "boot_up"
    """The node (re)booted: it is pre-operational and lost its volatile settings."""
    STATE = "state"
    """A heartbeat with another state than the last one."""
    HEARTBEAT_LOST = "heartbeat_lost"
    """No heartbeat within the consumer time."""
    HEARTBEAT_BACK = "heartbeat_back"
    """A heartbeat (or boot-up) after a loss."""


def nmt_state_name(state: NmtState | None) -> str:
    return "unknown" if state is None else state.name.lower().replace("_", "-")


class NmtTracker:
    """The NMT state of node ``node_id`` from its error-control frames.

    ``on_frame(data)`` with each frame's data (0x700 + node id) → the event it makes, or
    None; ``check()`` (call it at least once per heartbeat period) → HEARTBEAT_LOST once
    when the heartbeat stopped. ``heartbeat_time_s``: the producer time configured in the
    device (0 = no heartbeat expected: never lost). :meth:`arm` restarts the loss timer
    (call it when the heartbeat is switched on).
    """

    def __init__(self, node_id: int, *, now_s: Callable[[], float],
                 heartbeat_time_s: float = 0.0,
                 tolerance: float = HEARTBEAT_TOLERANCE) -> None:
        if not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise Cia301Error(f"node_id={node_id!r} is not a CANopen node id (1..127)")
        if not math.isfinite(heartbeat_time_s) or heartbeat_time_s < 0:
            raise Cia301Error(f"heartbeat_time_s={heartbeat_time_s!r} must be finite and >= 0")
        if not math.isfinite(tolerance) or tolerance <= 1.0:
            raise Cia301Error(f"tolerance={tolerance!r} must be > 1 (CiA 301: the consumer "
                              "time exceeds the producer time)")
        self.node_id = node_id
        self._now_s = now_s
        self.tolerance = tolerance
        self.heartbeat_time_s = heartbeat_time_s
        self.timeout_s = heartbeat_time_s * tolerance
        self.state: NmtState | None = None
        self.boots = 0
        """Boot-up frames seen."""
        self.lost = False
        self.last_frame_s = now_s()

    def arm(self, heartbeat_time_s: float | None = None) -> None:
        """Restart the loss timer now (and set a new producer time, if given)."""
        if heartbeat_time_s is not None:
            if not math.isfinite(heartbeat_time_s) or heartbeat_time_s < 0:
                raise Cia301Error(
                    f"heartbeat_time_s={heartbeat_time_s!r} must be finite and >= 0")
            self.heartbeat_time_s = heartbeat_time_s
            self.timeout_s = heartbeat_time_s * self.tolerance
        self.last_frame_s = self._now_s()
        self.lost = False

    def on_frame(self, data: bytes | bytearray) -> NmtEvent | None:
        """One error-control frame's data → its event (raises Cia301Error if malformed)."""
        if len(data) != 1:
            raise Cia301Error(f"node {self.node_id}: error-control frame of {len(data)} bytes "
                              f"{bytes(data).hex()}, expected 1")
        try:
            state = NmtState(data[0] & 0x7F)
        except ValueError:
            raise Cia301Error(f"node {self.node_id}: unknown NMT state "
                              f"0x{data[0] & 0x7F:02X} in error-control frame") from None
        self.last_frame_s = self._now_s()
        was_lost, self.lost = self.lost, False
        previous = self.state
        if state == NmtState.BOOT_UP:
            self.boots += 1
            self.state = NmtState.PRE_OPERATIONAL
            logger.info("node %d: boot-up (pre-operational; was %s)", self.node_id,
                        nmt_state_name(previous))
            return NmtEvent.BOOT_UP
        self.state = state
        if was_lost:
            logger.info("node %d: heartbeat back (%s)", self.node_id, nmt_state_name(state))
            return NmtEvent.HEARTBEAT_BACK
        if state != previous:
            logger.info("node %d: NMT %s (was %s)", self.node_id, nmt_state_name(state),
                        nmt_state_name(previous))
            return NmtEvent.STATE
        return None

    def check(self) -> NmtEvent | None:
        """HEARTBEAT_LOST the first time the heartbeat is overdue, else None."""
        if self.timeout_s <= 0 or self.lost:
            return None
        silent = self._now_s() - self.last_frame_s
        if silent <= self.timeout_s:
            return None
        self.lost = True
        logger.warning("node %d: heartbeat lost (none for %.3f s, consumer time %.3f s)",
                       self.node_id, silent, self.timeout_s)
        return NmtEvent.HEARTBEAT_LOST

    @property
    def silent_s(self) -> float:
        """Seconds since the last error-control frame."""
        return self._now_s() - self.last_frame_s
