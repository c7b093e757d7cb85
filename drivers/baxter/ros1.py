"""zenoh-bridge-ros1's wire format, with rosbags (no ROS install).

Key: ``<hex of the ROS1 type name>/<md5 of the type>/<bridge namespace>/<topic without
the leading slash>`` (zenoh-plugin-ros1 since its PR #225, Feb 2025; the namespace is
``*`` unless the bridge was started with one). Payload: the raw ROS1-serialized message.

The baxter_core_msgs definitions are vendored in ``msg/baxter_core_msgs`` (BSD licence,
RethinkRobotics/baxter_common, LICENSE beside them); sensor_msgs and std_msgs come with
rosbags' ROS1 Noetic typestore.
"""

from __future__ import annotations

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
    "BOOL",
    "FLOAT64",
    "JOINT_COMMAND",
    "JOINT_STATE",
    "MSG_DIR",
    "RosType",
    "bridge_key",
    "deserialize",
    "from_sample",
    "serialize",
    "typestore",
]

logger = logging.getLogger(__name__)

MSG_DIR = Path(__file__).with_name("msg")


@cache
def typestore() -> Any:
    """ROS1 Noetic types plus the vendored baxter_core_msgs."""
    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for path in sorted((MSG_DIR / "baxter_core_msgs").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"baxter_core_msgs/msg/{path.stem}"))
    store.register(types)
    return store


@cache
def _md5(store_name: str) -> str:
    return str(typestore().generate_msgdef(store_name, ros_version=1)[1])


@dataclass(frozen=True)
class RosType:
    """A ROS1 message type as the bridge names it: ``pkg/Name`` (no ``/msg/``)."""

    name: str

    @property
    def store_name(self) -> str:
        pkg, _, msg = self.name.partition("/")
        return f"{pkg}/msg/{msg}"

    @property
    def hex(self) -> str:
        return self.name.encode().hex()

    @property
    def md5(self) -> str:
        return _md5(self.store_name)

    def cls(self) -> Any:
        return typestore().types[self.store_name]


JOINT_COMMAND = RosType("baxter_core_msgs/JointCommand")
ASSEMBLY_STATE = RosType("baxter_core_msgs/AssemblyState")
JOINT_STATE = RosType("sensor_msgs/JointState")
BOOL = RosType("std_msgs/Bool")
FLOAT64 = RosType("std_msgs/Float64")


def bridge_key(ros_type: RosType, topic: str, namespace: str = "*") -> str:
    """The Zenoh key zenoh-bridge-ros1 uses for ``topic`` of ``ros_type``."""
    topic = topic.lstrip("/")
    if not topic:
        raise ArmError("empty ROS topic")
    return f"{ros_type.hex}/{ros_type.md5}/{namespace}/{topic}"


def serialize(ros_type: RosType, message: Any) -> bytes:
    return bytes(typestore().serialize_ros1(message, ros_type.store_name))


def deserialize(ros_type: RosType, data: bytes) -> Any:
    """ROS1 bytes → message; :class:`ArmError` naming the type if they do not parse."""
    try:
        return typestore().deserialize_ros1(data, ros_type.store_name)
    except Exception as exc:  # rosbags raises assorted errors on truncated input
        raise ArmError(f"{len(data)} bytes are not a ROS1 {ros_type.name}: {exc}") from exc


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
