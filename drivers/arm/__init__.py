"""Arm endpoints: the interface, the watchdog, the link endpoint, implementations."""

import logging

logger = logging.getLogger(__name__)
