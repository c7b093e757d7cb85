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
| ``pour/<cell>/home``               | queryable → :class:`~.messages.HomeReply` | client → cell |
| ``pour/<cell>/operator/status``    | queryable → ``OperatorStatus``   | anyone → cell      |
| ``pour/<cell>/operator/confirm``   | queryable, ``OperatorConfirm``   | operator → cell    |
| ``pour/<cell>/alive/<node>``       | liveliness token                 | every node         |
| ``pour/<cell>/alive/<node>/<id>``  | liveliness token of one controller session | controller |

Cell patterns (``baxter-pour cells --cells``, ``campaign --cells``): a chunk is a cell
name, ``*`` (any cell) or a name with ``*`` inside (``sim*``), written ``sim$*`` in the
key expression (:func:`cell_pattern`); :func:`controller_alive_pattern` is the key
expression of the matching controllers' liveliness tokens.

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
    "cell_info_pattern",
    "cell_of_alive",
    "cell_of_info",
    "cell_pattern",
    "cell_pattern_root",
    "cell_root",
    "controller_alive",
    "controller_alive_all",
    "controller_alive_pattern",
    "home",
    "node_of_alive",
    "operator_confirm",
    "operator_status",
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
#: A cell pattern chunk: a name's characters and ``*``, starting with a letter, a digit or
#: ``*``, at most 64 characters (:func:`cell_pattern`).
_PATTERN = re.compile(r"[A-Za-z0-9*][A-Za-z0-9_*-]{0,63}")
#: The node whose token says a cell is served (``baxter-pour cell``); the same name as
#: :data:`baxter_pour.cell.client.CONTROLLER_NODE`, which the application passes.
_CONTROLLER_NODE = "controller"


def validate_name(name: str, what: str = "name") -> str:
    """``name`` if it is a valid cell/node name, else :class:`KeyNameError` naming it."""
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise KeyNameError(
            f"{what} {name!r} is not 1-64 characters of [A-Za-z0-9_-] starting with a letter "
            "or digit"
        )
    return name


def cell_pattern(text: str) -> str:
    """One chunk of a cell pattern as a key-expression chunk: a cell name as it is, ``*``
    (any cell) as ``*``, a name with ``*`` inside as zenoh's ``$*`` (``sim*`` →
    ``sim$*``, ``*-a`` → ``$*-a``). :class:`KeyNameError` naming the chunk if it has
    another character than ``[A-Za-z0-9_-*]``, starts with ``_`` or ``-``, is longer than
    64 characters, or has ``**`` (several chunks: a cell name is one)."""
    if not isinstance(text, str) or _PATTERN.fullmatch(text) is None:
        raise KeyNameError(
            f"cell pattern {text!r} is not 1-64 characters of [A-Za-z0-9_-*] starting with "
            "a letter, a digit or *")
    if "**" in text:
        raise KeyNameError(f"cell pattern {text!r} has '**': a cell name is one chunk, "
                           "write one * for any characters")
    if text == "*" or "*" not in text:
        return text
    return text.replace("*", "$*")


def cell_root(cell: str) -> str:
    """The key of the cell itself, ``pour/<cell>`` (the prefix of all its keys)."""
    return _cell(cell)


def cell_pattern_root(pattern_chunk: str) -> str:
    """``pour/<chunk>`` of a cell pattern chunk (:func:`cell_pattern`): it intersects
    :func:`cell_root` of exactly the cells the chunk matches."""
    return f"{PREFIX}/{cell_pattern(pattern_chunk)}"


def cell_info_pattern(pattern_chunk: str) -> str:
    """The info queryables of the cells a pattern chunk matches, ``pour/<chunk>/info``
    (one query gets every matching cell's :class:`~.messages.CellInfo`)."""
    return f"{cell_pattern_root(pattern_chunk)}/info"


def cell_of_info(key: str) -> str:
    """The cell name of an info key ``pour/<cell>/info``."""
    parts = str(key).split("/")
    if len(parts) != 3 or parts[0] != PREFIX or parts[2] != "info":
        raise KeyNameError(f"{key!r} is not an info key pour/<cell>/info")
    return validate_name(parts[1], "cell")


def controller_alive_pattern(pattern_chunk: str, node: str = _CONTROLLER_NODE) -> str:
    """The liveliness tokens of the controllers of the cells a pattern chunk matches,
    ``pour/<chunk>/alive/<node>`` (``sim*`` → ``pour/sim$*/alive/controller``)."""
    return f"{cell_pattern_root(pattern_chunk)}/alive/{validate_name(node, 'node')}"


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


def home(cell: str) -> str:
    """The cell's move-home queryable (JSON :class:`~.messages.HomeReply`): the arm goes
    home through the cell service, between trials."""
    return f"{_cell(cell)}/home"


def operator_status(cell: str) -> str:
    """What the cell waits for between pours (JSON :class:`~.messages.OperatorStatus`):
    ready, preparing (moving home) or waiting for the operator to empty the cup and refill
    the bottle."""
    return f"{_cell(cell)}/operator/status"


def operator_confirm(cell: str) -> str:
    """The operator's confirmation of the step the cell waits for (JSON
    :class:`~.messages.OperatorConfirm` → :class:`~.messages.OperatorStatus`); a key of its
    own so that access control can allow it to the operator only."""
    return f"{_cell(cell)}/operator/confirm"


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
