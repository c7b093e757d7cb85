"""Arm endpoints: the interface, the watchdog, the link endpoint, implementations."""
