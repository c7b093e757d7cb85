"""CiA 301's numbers: the pre-defined connection set's COB-ID bases (the node id is added),
the NMT command specifiers and states, and the PDO communication / mapping objects.

Source: CiA 301 v4.2 §7.3.5 (pre-defined connection set), §7.2.8.3 (NMT, error control);
the same values as ``canopen``'s ``nmt.NMT_STATES`` / ``NMT_COMMANDS`` and its PDO classes
(``canopen/pdo/__init__.py``: TPDO communication 0x1800, mapping 0x1A00; RPDO 0x1400 /
0x1600).
"""

from __future__ import annotations

import logging
from enum import IntEnum

__all__ = [
    "COB_ID_INVALID",
    "DEVICE_TYPE_INDEX",
    "EMCY_BASE",
    "HEARTBEAT_BASE",
    "HEARTBEAT_TIME_INDEX",
    "IDENTITY_INDEX",
    "NMT_COB_ID",
    "RPDO_BASES",
    "RPDO_COMM_INDEX",
    "RPDO_MAP_INDEX",
    "SDO_RX_BASE",
    "SDO_TX_BASE",
    "SYNC_COB_ID",
    "TPDO_BASES",
    "TPDO_COMM_INDEX",
    "TPDO_MAP_INDEX",
    "NmtCommand",
    "NmtState",
    "cob_id",
]

logger = logging.getLogger(__name__)

NMT_COB_ID = 0x000
#: SYNC (§7.2.5) shares 0x080 with the EMCY base: SYNC is 0x080 itself, EMCY 0x080 + node.
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
#: TPDO1..4 (device → master) and RPDO1..4 (master → device) COB-ID bases.
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

#: Device type (U32: profile number in the low 16 bits) and identity (sub1 vendor id, sub2
#: product code, sub3 revision, sub4 serial), CiA 301 §7.5.2.1/§7.5.2.30.
DEVICE_TYPE_INDEX = 0x1000
IDENTITY_INDEX = 0x1018

#: TPDOn communication parameter = TPDO_COMM_INDEX + n - 1 (sub1 COB-ID, sub2
#: transmission type, sub3 inhibit time, sub5 event timer); mapping = TPDO_MAP_INDEX + n - 1.
TPDO_COMM_INDEX = 0x1800
TPDO_MAP_INDEX = 0x1A00
RPDO_COMM_INDEX = 0x1400
RPDO_MAP_INDEX = 0x1600
#: A PDO's COB-ID entry (sub 1 of its communication parameter) with bit 31 set: the PDO
#: is not valid (off), CiA 301 §7.5.2.35.
COB_ID_INVALID = 1 << 31
#: Producer heartbeat time, ms (0 = off).
HEARTBEAT_TIME_INDEX = 0x1017


def cob_id(base: int, node_id: int) -> int:
    """``base + node_id``, the pre-defined connection set's COB-ID of a node's object."""
    return base + node_id


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of the NMT frame ``[command, node_id]``)."""

    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """The state byte of the NMT error-control frame (boot-up / heartbeat), toggle bit off."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F
