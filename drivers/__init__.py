"""Hardware endpoints of a real pouring cell: Baxter's arm and the CAN scale."""

import logging

from drivers.errors import DriverError

__all__ = ["DriverError"]

logger = logging.getLogger(__name__)
