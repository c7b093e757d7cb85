"""The link's exceptions: one root, one subclass per kind of failure."""

from __future__ import annotations

import logging

from drivers.errors import DriverError

__all__ = ["KeyNameError", "LinkError", "MessageError", "SessionError", "VersionError"]

logger = logging.getLogger(__name__)


class LinkError(DriverError):
    """Root of every error the Zenoh link raises (the link is the drivers' foundation, so a
    :class:`~drivers.errors.DriverError`)."""


class KeyNameError(LinkError, ValueError):
    """A cell, limb or node name that cannot be part of a key expression."""


class MessageError(LinkError, ValueError):
    """A payload that does not decode to a valid message (type, lengths, finite numbers)."""


class VersionError(MessageError):
    """A payload whose envelope carries a major version this reader does not speak."""


class SessionError(LinkError):
    """A Zenoh session that cannot be configured or opened, or a query that timed out."""
