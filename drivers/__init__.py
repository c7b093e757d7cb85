"""Hardware endpoints of a real pouring cell: Baxter's arm and the CAN scale."""

from drivers.errors import DriverError

__all__ = ["DriverError"]
