"""The Zenoh link: key expressions (:mod:`.keys`), messages and codec (:mod:`.messages`),
session setup (:mod:`.session`)."""

import logging

from drivers.link.errors import (
    KeyNameError,
    LinkError,
    MessageError,
    SessionError,
    VersionError,
)

__all__ = ["KeyNameError", "LinkError", "MessageError", "SessionError", "VersionError"]

logger = logging.getLogger(__name__)
