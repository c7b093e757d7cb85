"""Every key expression of the link; nothing else in the project spells a key by hand.

| key expression                   | payload                          | direction          |
| -------------------------------- | -------------------------------- | ------------------ |
| ``pour/<cell>/arm/<limb>/command`` | :class:`~.messages.JointCommand` | controller → arm   |
| ``pour/<cell>/arm/<limb>/state``   | :class:`~.messages.JointState`   | arm → anyone       |
| ``pour/<cell>/scale/weight``       | :class:`~.messages.WeightReading`| scale → anyone     |
| ``pour/<cell>/scale/tare``         | queryable (tare / zero request)  | anyone → scale     |
| ``pour/<cell>/turntable/state``    | :class:`~.messages.TurntableState` | turntable → anyone |
| ``pour/<cell>/trial``              | queryable, JSON trial request → result | client → cell |
| ``pour/<cell>/info``               | queryable → :class:`~.messages.CellInfo` | client → cell |
| ``pour/<cell>/alive/<node>``       | liveliness token                 | every node         |
| ``pour/<cell>/alive/<node>/<id>``  | liveliness token of one controller session | controller |

Cell and node names: 1–64 characters of ``[A-Za-z0-9_-]`` starting with a letter or a
digit (no ``/``, ``*``, ``$``, ``?``, ``#``, which are key-expression syntax). Limbs are
``left`` or ``right``.
"""

from __future__ import annotations

import logging
import re

from drivers.link.errors import KeyNameError

__all__ = [
    "LIMBS",
    "PREFIX",
    "alive",
    "alive_all",
    "alive_any_cell",
    "arm_command",
    "arm_command_all",
    "arm_state",
    "cell_all",
    "cell_info",
    "cell_of_alive",
    "controller_alive",
    "controller_alive_all",
    "node_of_alive",
    "scale_tare",
    "scale_weight",
    "trial",
    "turntable_state",
    "validate_name",
]

logger = logging.getLogger(__name__)

PREFIX = "pour"
LIMBS: tuple[str, ...] = ("left", "right")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def validate_name(name: str, what: str = "name") -> str:
    """``name`` if it is a valid cell/node name, else :class:`KeyNameError` naming it."""
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise KeyNameError(
            f"{what} {name!r} is not 1-64 characters of [A-Za-z0-9_-] starting with a letter "
            "or digit"
        )
    return name


def _limb(limb: str) -> str:
    if limb not in LIMBS:
        raise KeyNameError(f"limb {limb!r} is not one of {', '.join(LIMBS)}")
    return limb


def _cell(cell: str) -> str:
    return f"{PREFIX}/{validate_name(cell, 'cell')}"


def arm_command(cell: str, limb: str) -> str:
    """Joint commands for one arm (controller → arm)."""
    return f"{_cell(cell)}/arm/{_limb(limb)}/command"


def arm_command_all(cell: str = "*") -> str:
    """Every arm command key of ``cell`` (``*``: of every cell), e.g. for access control."""
    base = f"{PREFIX}/*" if cell == "*" else _cell(cell)
    return f"{base}/arm/*/command"


def arm_state(cell: str, limb: str) -> str:
    """Joint states of one arm (arm → anyone)."""
    return f"{_cell(cell)}/arm/{_limb(limb)}/state"


def scale_weight(cell: str) -> str:
    """Weight readings of the cell's scale."""
    return f"{_cell(cell)}/scale/weight"


def scale_tare(cell: str) -> str:
    """The scale's tare/zero queryable."""
    return f"{_cell(cell)}/scale/tare"


def turntable_state(cell: str) -> str:
    """Turntable angle and speed."""
    return f"{_cell(cell)}/turntable/state"


def trial(cell: str) -> str:
    """The cell's trial service (queryable, JSON)."""
    return f"{_cell(cell)}/trial"


def cell_info(cell: str) -> str:
    """The cell's identity queryable: a JSON :class:`~.messages.CellInfo` (name, real or
    simulated, geometry and config digests, software version, host and pid serving it)."""
    return f"{_cell(cell)}/info"


def alive(cell: str, node: str) -> str:
    """The liveliness token of one node of the cell."""
    return f"{_cell(cell)}/alive/{validate_name(node, 'node')}"


def controller_alive(cell: str, node: str, controller_id: str) -> str:
    """The liveliness token of one controller session (``controller_id``: its session's
    id): an arm binds to one of these (see :mod:`drivers.arm.watchdog`)."""
    return f"{alive(cell, node)}/{validate_name(controller_id, 'controller id')}"


def controller_alive_all(cell: str, node: str) -> str:
    """Every controller session's token of ``node`` (the last chunk is its id)."""
    return f"{alive(cell, node)}/*"


def alive_all(cell: str) -> str:
    """Every liveliness token of the cell."""
    return f"{_cell(cell)}/alive/*"


def alive_any_cell() -> str:
    """Every liveliness token of every cell (which cells are there?)."""
    return f"{PREFIX}/*/alive/*"


def cell_all(cell: str) -> str:
    """Every key of the cell."""
    return f"{_cell(cell)}/**"


def _alive_parts(key: str) -> list[str]:
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != PREFIX or parts[2] != "alive":
        raise KeyNameError(f"{key!r} is not a liveliness key pour/<cell>/alive/<node>")
    return parts


def node_of_alive(key: str) -> str:
    """The node name of a liveliness key ``pour/<cell>/alive/<node>``."""
    return validate_name(_alive_parts(key)[3], "node")


def cell_of_alive(key: str) -> str:
    """The cell name of a liveliness key ``pour/<cell>/alive/<node>``."""
    return validate_name(_alive_parts(key)[1], "cell")
