"""The EDS files the scale ships: the one place that names them.

- :data:`TRANSMITTER_EDS`: the emulated transmitter's object dictionary (the contract between
  :mod:`drivers.scale.emulator` and the driver), a PC6D-like CiA 401 device.
- :data:`PC6D_EDS`: the Flintec PC6D family, written from its CANopen manual's facts (the
  file's [Comments] name the source and mark what is inferred).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["EDS_DIR", "PC6D_EDS", "TRANSMITTER_EDS"]

EDS_DIR = Path(__file__).resolve().parent
TRANSMITTER_EDS = EDS_DIR / "baxter-pour-transmitter.eds"
PC6D_EDS = EDS_DIR / "flintec-pc6d.eds"
