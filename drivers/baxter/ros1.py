"""zenoh-bridge-ros1's wire format, with rosbags (no ROS install).

Keys (zenoh-plugin-ros1, ``topic_utilities.rs``: ``ros_mapping_format``; the topic loses its
leading and trailing ``/``), in one of two :class:`BridgeFormat` formats:

- ``NAMESPACED``: ``<hex of the ROS1 type name>/<md5>/<bridge namespace>/<topic>`` (the
  bridge's main branch since commit 3d90897, PR #225, Feb 2025, in no release; the namespace
  is ``*`` unless the bridge runs with ``--bridge_namespace``);
- ``LEGACY``: ``<hex of the ROS1 type name>/<md5>/<topic>`` (releases 0.11.x, 1.0.0-rc).

A namespace on the command side must be explicit: a publication on ``*`` reaches every
bridge on the network (:func:`check_command_namespace`). Payload: the raw ROS1-serialized
message.

The baxter_core_msgs definitions are vendored in ``msg/`` (BSD licence,
RethinkRobotics/baxter_common, ``msg/README.md`` says from which tags): RSDK 1.2 in
``msg/baxter_core_msgs``, the ones that differ on RSDK 1.0/1.1 robots in
``msg/rsdk-1.1/baxter_core_msgs`` (``AssemblyState`` without ``ready``). The md5 a robot
uses picks the definition (:func:`resolve`). sensor_msgs and std_msgs come with rosbags'
ROS1 Noetic typestore.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import zenoh
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from drivers.errors import ArmError

__all__ = [
    "ASSEMBLY_STATE",
    "ASSEMBLY_STATE_RSDK_1_1",
    "BOOL",
    "EMPTY",
    "FLOAT64",
    "JOINT_COMMAND",
    "JOINT_STATE",
    "MSG_DIR",
    "UINT16",
    "BridgeFormat",
    "RosType",
    "UnknownMd5",
    "assembly_ready",
    "bridge_key",
    "check_command_namespace",
    "deserialize",
    "from_sample",
    "resolve",
    "serialize",
    "typestore",
]

logger = logging.getLogger(__name__)

MSG_DIR = Path(__file__).with_name("msg")
_BASE = ""
"""The variant of the RSDK 1.2 definitions (``msg/baxter_core_msgs``)."""


class BridgeFormat(enum.Enum):
    """zenoh-bridge-ros1's two key formats (module doc)."""

    NAMESPACED = "namespaced"
    LEGACY = "legacy"

    @property
    def layout(self) -> str:
        if self is BridgeFormat.NAMESPACED:
            return ("<hex type>/<md5>/<namespace>/<topic> (zenoh-bridge-ros1 main branch "
                    "since 3d90897, Feb 2025)")
        return "<hex type>/<md5>/<topic> (zenoh-bridge-ros1 0.11.x and 1.0.0-rc releases)"


class UnknownMd5(ArmError):
    """The robot uses a message definition none of the vendored ones matches."""


@cache
def typestore(variant: str = _BASE) -> Any:
    """ROS1 Noetic types plus the vendored baxter_core_msgs; ``variant`` names a directory
    under ``msg/`` whose definitions replace the RSDK 1.2 ones of the same name."""
    store = get_typestore(Stores.ROS1_NOETIC)
    by_name: dict[str, Path] = {}
    for root in (MSG_DIR, MSG_DIR / variant) if variant else (MSG_DIR,):
        for path in sorted((root / "baxter_core_msgs").glob("*.msg")):
            by_name[path.stem] = path
    types: dict[str, Any] = {}
    for stem, path in sorted(by_name.items()):
        types.update(get_types_from_msg(path.read_text(), f"baxter_core_msgs/msg/{stem}"))
    store.register(types)
    return store


@cache
def _md5(store_name: str, variant: str) -> str:
    return str(typestore(variant).generate_msgdef(store_name, ros_version=1)[1])


@dataclass(frozen=True)
class RosType:
    """A ROS1 message type as the bridge names it: ``pkg/Name`` (no ``/msg/``), in the
    definition of ``variant`` (a directory under ``msg/``; ``""``: RSDK 1.2)."""

    name: str
    variant: str = _BASE
    release: str = "RSDK 1.2"
    """Which robots use this definition (for messages)."""

    @property
    def store_name(self) -> str:
        pkg, _, msg = self.name.partition("/")
        return f"{pkg}/msg/{msg}"

    @property
    def hex(self) -> str:
        return self.name.encode().hex()

    @property
    def md5(self) -> str:
        return _md5(self.store_name, self.variant)

    def cls(self) -> Any:
        return typestore(self.variant).types[self.store_name]


JOINT_COMMAND = RosType("baxter_core_msgs/JointCommand")
ASSEMBLY_STATE = RosType("baxter_core_msgs/AssemblyState")
ASSEMBLY_STATE_RSDK_1_1 = RosType("baxter_core_msgs/AssemblyState", "rsdk-1.1", "RSDK 1.0/1.1")
JOINT_STATE = RosType("sensor_msgs/JointState", release="ROS")
BOOL = RosType("std_msgs/Bool", release="ROS")
FLOAT64 = RosType("std_msgs/Float64", release="ROS")
UINT16 = RosType("std_msgs/UInt16", release="ROS")
EMPTY = RosType("std_msgs/Empty", release="ROS")

_KNOWN: dict[str, tuple[RosType, ...]] = {}
for _t in (JOINT_COMMAND, ASSEMBLY_STATE, ASSEMBLY_STATE_RSDK_1_1, JOINT_STATE, BOOL, FLOAT64,
           UINT16, EMPTY):
    _KNOWN[_t.name] = (*_KNOWN.get(_t.name, ()), _t)


def resolve(expected: RosType, md5: str | None, topic: str) -> RosType:
    """The vendored definition of ``expected``'s type whose md5 is ``md5`` (the one the
    robot uses on ``topic``, from discovery; None: not discovered, ``expected`` itself).
    :class:`UnknownMd5` naming both sums if none matches."""
    if md5 is None or md5 == expected.md5:
        return expected
    for candidate in _KNOWN.get(expected.name, ()):
        if candidate.md5 == md5:
            return candidate
    known = ", ".join(f"{t.md5} ({t.release})" for t in _KNOWN.get(expected.name, (expected,)))
    message = (f"the robot uses md5 {md5} for {expected.name} on {topic}; expected {known}: "
               f"a robot software version whose message definitions are not vendored")
    logger.error(message)
    raise UnknownMd5(message)


def assembly_ready(msg: Any) -> bool | None:
    """``AssemblyState.ready`` (RSDK 1.2), or None on RSDK 1.0/1.1 which has no such field."""
    ready = getattr(msg, "ready", None)
    return None if ready is None else bool(ready)


def _chunk(value: str, what: str) -> str:
    if not value or "/" in value or value != value.strip():
        raise ArmError(f"{what} {value!r} is not one key chunk (non-empty, no '/')")
    return value


def check_command_namespace(namespace: str) -> str:
    """``namespace`` if commands may be published in it: one chunk, no wildcard. A ``*``
    (the bridge's default) would reach every bridge on the network: two robots both move."""
    _chunk(namespace, "bridge namespace")
    if "*" in namespace or "$" in namespace or "?" in namespace or "#" in namespace:
        message = (f"bridge namespace {namespace!r} is a wildcard: commands published there "
                   f"reach every zenoh-bridge-ros1 on the network (two robots would both "
                   f"move); start the bridge with --bridge_namespace NAME and set that name")
        logger.error(message)
        raise ArmError(message)
    return namespace


def bridge_key(ros_type: RosType, topic: str, fmt: BridgeFormat,
               namespace: str | None = None) -> str:
    """The Zenoh key zenoh-bridge-ros1 of format ``fmt`` uses for ``topic`` of ``ros_type``
    (``namespace``: the bridge's, NAMESPACED only)."""
    topic = topic.strip("/")
    if not topic:
        raise ArmError("empty ROS topic")
    if fmt is BridgeFormat.LEGACY:
        if namespace is not None:
            raise ArmError(f"a {fmt.value} bridge has no namespace (got {namespace!r}): its "
                           f"keys are {fmt.layout}")
        return f"{ros_type.hex}/{ros_type.md5}/{topic}"
    if namespace is None:
        raise ArmError(f"a {fmt.value} bridge key needs the bridge's namespace: {fmt.layout}")
    return f"{ros_type.hex}/{ros_type.md5}/{_chunk(namespace, 'bridge namespace')}/{topic}"


def serialize(ros_type: RosType, message: Any) -> bytes:
    return bytes(typestore(ros_type.variant).serialize_ros1(message, ros_type.store_name))


def deserialize(ros_type: RosType, data: bytes) -> Any:
    """ROS1 bytes → message; :class:`ArmError` naming the type if they do not parse."""
    try:
        return typestore(ros_type.variant).deserialize_ros1(data, ros_type.store_name)
    except Exception as exc:  # rosbags raises assorted errors on truncated input
        raise ArmError(f"{len(data)} bytes are not a ROS1 {ros_type.name} "
                       f"({ros_type.release}): {exc}") from exc


def from_sample(ros_type: RosType, sample: zenoh.Sample) -> Any | None:
    """The message a bridged Zenoh sample carries, or None (logged) if its bytes do not
    parse: in a subscriber callback a garbled message is dropped, never raised."""
    try:
        return deserialize(ros_type, sample.payload.to_bytes())
    except ArmError as exc:
        # A fault, but one that may repeat at the stream's rate: warn once per type.
        level = logging.DEBUG if ros_type.name in _garbled else logging.WARNING
        _garbled.add(ros_type.name)
        logger.log(level, "dropped a garbled %s on %s: %s", ros_type.name, sample.key_expr, exc)
        return None


_garbled: set[str] = set()
