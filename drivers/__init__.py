"""Hardware endpoints of a real pouring cell: Baxter's arm and the CAN scale."""
