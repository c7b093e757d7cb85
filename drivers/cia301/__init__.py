"""CANopen (CiA 301) helpers shared by the CANopen devices (the scale, the turntable).

A foundation package below the devices: it may import ``canopen``, ``can``,
:mod:`drivers.errors` and :mod:`drivers.resources`, nothing of the devices.

- :mod:`.codec`: a PDO's frame layout compiled ONCE (from a ``canopen`` PDO map, a list of
  object-dictionary variables, or the raw mapping entries read back over SDO) into a
  :class:`struct.Struct`: the per-frame path of a driver (decode) and of an emulator
  (encode) costs one ``unpack``/``pack``, not ``canopen``'s per-variable decoding.
- :mod:`.nmt`: the node's NMT state from its boot-up and heartbeat frames, and heartbeat
  loss judged on an injected clock (a simulated cell's time line, or the wall clock).
- :mod:`.emcy`: EMCY frames decoded to a typed :class:`~.emcy.EmcyFault`.
- :mod:`.frame`: :class:`~.frame.CanFrame`, a ``can.Message`` that deep-copies cheaply
  (python-can's virtual bus copies every frame per receiver).
- :mod:`.network`: a ``canopen.Network`` on a given python-can bus, fed either by the
  owner (polled, e.g. on a simulated clock) or by a receive thread (also only for a while:
  around a blocking SDO exchange in a polled owner).

CANopen numbers (COB-ID bases of the pre-defined connection set, NMT states, mapping
objects) are CiA 301's and live here once: :mod:`.cob`.
"""

import logging

from drivers.cia301.cob import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    RPDO_BASES,
    SDO_RX_BASE,
    SDO_TX_BASE,
    TPDO_BASES,
    NmtCommand,
    NmtState,
)
from drivers.cia301.codec import PdoCodec, PdoEntry
from drivers.cia301.emcy import EmcyFault, decode_emcy, encode_emcy
from drivers.cia301.frame import CanFrame
from drivers.cia301.network import Cia301Network
from drivers.cia301.nmt import NmtEvent, NmtTracker

__all__ = [
    "EMCY_BASE",
    "HEARTBEAT_BASE",
    "NMT_COB_ID",
    "RPDO_BASES",
    "SDO_RX_BASE",
    "SDO_TX_BASE",
    "TPDO_BASES",
    "CanFrame",
    "Cia301Network",
    "EmcyFault",
    "NmtCommand",
    "NmtEvent",
    "NmtState",
    "NmtTracker",
    "PdoCodec",
    "PdoEntry",
    "decode_emcy",
    "encode_emcy",
]

logger = logging.getLogger(__name__)
