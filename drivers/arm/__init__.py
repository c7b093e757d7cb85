"""Arm endpoints: the interface, the watchdog, the link endpoint, implementations."""

import logging

_log = logging.getLogger(__name__)
