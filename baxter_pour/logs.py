"""Logging of the ``baxter-pour`` command: Python's ``logging`` to stderr at
``--log-level``, and Zenoh's own log initialised from the environment.

Every module logs through ``logging.getLogger(__name__)``: one line per hold, rejection,
abort, retry and fault, with its reason. stdout is left to each command's own output.

Zenoh (a Rust tracing subscriber) writes its log to *stdout*, and warns in normal
operation (e.g. while its peers are still coming up), so unless ``RUST_LOG`` says
otherwise it logs errors only at ``WARNING`` and above, and follows ``--log-level`` at
``INFO`` and ``DEBUG``. Zenoh takes its level once per process (the first call wins).
"""

from __future__ import annotations

import logging
import sys

import zenoh

log = logging.getLogger(__name__)

__all__ = ["LOG_FORMAT", "LOG_LEVELS", "configure_logging", "zenoh_level"]

#: The ``--log-level`` choices.
LOG_LEVELS: tuple[str, ...] = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
#: One line per record: wall time, level, module, message.
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
#: Zenoh's level for each of ours (see the module doc for why WARNING maps to "error").
_ZENOH_LEVELS = {"DEBUG": "debug", "INFO": "info", "WARNING": "error", "ERROR": "error",
                 "CRITICAL": "error"}


def zenoh_level(level: str) -> str:
    """Zenoh's log level (when ``RUST_LOG`` is not set) for our ``level``."""
    try:
        return _ZENOH_LEVELS[level.upper()]
    except KeyError:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LOG_LEVELS)}") from None


def configure_logging(level: str = "WARNING") -> None:
    """Log records at ``level`` and above to stderr; initialise Zenoh's log from
    ``RUST_LOG``, else at :func:`zenoh_level` of ``level``."""
    zlevel = zenoh_level(level)
    numeric = logging.getLevelNamesMapping()[level.upper()]
    logging.basicConfig(stream=sys.stderr, level=numeric, format=LOG_FORMAT)
    logging.getLogger().setLevel(numeric)
    zenoh.init_log_from_env_or(zlevel)
    log.debug("logging at %s (zenoh: RUST_LOG or %s)", level.upper(), zlevel)
