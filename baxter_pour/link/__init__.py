"""The Zenoh link: key expressions (:mod:`.keys`), messages and codec (:mod:`.messages`),
session setup (:mod:`.session`)."""

from baxter_pour.link.errors import KeyError_, LinkError, MessageError, SessionError, VersionError

__all__ = ["KeyError_", "LinkError", "MessageError", "SessionError", "VersionError"]
