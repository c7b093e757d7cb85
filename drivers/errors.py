"""The drivers' exceptions: one root, one subclass per kind of failure.

Every message names the offending value (a frame, a joint, a limit) so that the operator
sees what went wrong without a debugger.
"""

from __future__ import annotations

import logging

__all__ = [
    "ArmError",
    "Cia301Error",
    "CommandRejected",
    "CommandReplayed",
    "CommandStale",
    "DriverError",
    "FrameError",
    "JumpTooLarge",
    "LimitViolation",
    "NotConnected",
    "RateLimitExceeded",
    "ScaleConfigError",
    "ScaleError",
    "TareRefused",
    "TurntableConfigError",
    "TurntableError",
    "TurntableStale",
    "UnknownController",
    "VelocityInconsistent",
    "VelocityLimitExceeded",
]

logger = logging.getLogger(__name__)


class DriverError(Exception):
    """Root of every error a hardware driver raises."""


class NotConnected(DriverError):
    """An operation needs ``connect()`` first (or the device was closed)."""


class Cia301Error(DriverError, ValueError):
    """A CANopen object, mapping, frame or setting that does not fit (the message names
    the object and the value): :mod:`drivers.cia301`'s errors."""


class ScaleError(DriverError):
    """The CAN scale failed (bus error, no confirmation, refused command)."""


class ScaleConfigError(ScaleError, ValueError):
    """A scale or emulated-transmitter setting out of its range (the message names it)."""


class FrameError(ScaleError):
    """A CAN frame that does not match the scale's frame profile (id, length, fields)."""


class TareRefused(ScaleError):
    """A tare or zero was refused (scale unstable, faulted, or no confirmation)."""


class ArmError(DriverError):
    """An arm endpoint failed (not enabled, no state, bridge unreachable)."""


class CommandRejected(ArmError):
    """A joint command was rejected, not clipped: the message says which joint and why."""


class LimitViolation(CommandRejected):
    """A commanded position outside the joint's limits."""


class JumpTooLarge(CommandRejected):
    """A commanded position further than the configured step from the previous command."""


class VelocityLimitExceeded(CommandRejected):
    """A commanded (feed-forward) joint velocity above the joint's URDF limit."""


class VelocityInconsistent(CommandRejected):
    """A commanded velocity the set point's step over the command period does not explain."""


class RateLimitExceeded(CommandRejected):
    """Set points that together move a joint faster than its velocity limit (per second,
    however finely the motion is cut into commands)."""


class CommandReplayed(CommandRejected):
    """A command whose sequence number does not increase (replayed or reordered)."""


class CommandStale(CommandRejected):
    """A command whose stamp is too old or in the future."""


class UnknownController(CommandRejected):
    """A command from a controller other than the one the arm is bound to (or none)."""


class TurntableError(DriverError):
    """The turntable's source failed (no drive on the bus, a mapping without its position,
    a device of another profile)."""


class TurntableConfigError(TurntableError, ValueError):
    """A turntable setting out of its range (the message names it)."""


class TurntableStale(TurntableError):
    """No current turntable state: none yet, or the latest is ``age_s`` old (or the source
    judges itself stale: heartbeat lost, drive not operational); the message says which."""

    def __init__(self, message: str, age_s: float) -> None:
        super().__init__(message)
        self.age_s = age_s
