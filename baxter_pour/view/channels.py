"""The live view's channels: the recording's (one table,
:mod:`baxter_pour.recording.channels`) and the view's own.

Recorded and served alike (same topics, schemas and message dicts): the joint states,
the arm's status, the scale's readings, the turntable's state. Served only (never
recorded): ``/robot_description``, ``/library`` (JSON, here) and ``/tf``, ``/scene``
(Foxglove's ``foxglove.FrameTransforms`` / ``foxglove.SceneUpdate`` through the SDK's typed
channels, protobuf with the SDK's own schemas: nothing to define here).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from baxter_pour.recording.channels import (
    ARM_STATUS,
    JOINT_STATES,
    SCALE,
    TURNTABLE,
    Channel,
)
from trajectories.tilt import TILT_PARAM_NAMES

__all__ = [
    "LIBRARY",
    "ROBOT_DESCRIPTION",
    "SCENE_TOPIC",
    "TF_TOPIC",
    "VIEW_CHANNELS",
    "ViewChannels",
]


def _obj(props: dict[str, Any], title: str,
         optional: tuple[str, ...] = ()) -> dict[str, Any]:
    """A JSON Schema object with every property but ``optional`` required."""
    return {"type": "object", "title": title, "properties": props,
            "required": [k for k in props if k not in optional]}


_STR = {"type": "string"}
_NUM = {"type": "number"}
_TIME = _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}, "time")

#: The URDF, for Foxglove's URDF layer (source "Topic"): the layout of ROS's
#: ``std_msgs/String`` (one ``data`` string), which that layer reads from a topic.
ROBOT_DESCRIPTION = Channel("/robot_description", "baxter_pour.RobotDescription",
                            _obj({"data": _STR}, "baxter_pour.RobotDescription"))

# One JSON type per field, no anyOf: Foxglove Studio 1.48's JSON-Schema reader (the last
# open-source Studio, and Lichtblick's code) rejects the whole channel otherwise ("Failed to
# parse channel schema on /library: Unsupported type undefined for latest", seen in it).
# So a value that may be missing is an optional field, left out when there is none:
# measured_g of a pour that measured nothing, latest before the first pour.
_POUR = _obj({"trial_id": _STR, "status": _STR, "measured_g": _NUM,
              "finished": _TIME, **{n: _NUM for n in TILT_PARAM_NAMES}},
             "baxter_pour.LibraryPour", optional=("measured_g",))
#: The learner's library so far: every pour of this run (the five tilt parameters by name
#: and the grams it poured) and the latest; sent after each pour and every few seconds.
LIBRARY = Channel("/library", "baxter_pour.Library", _obj({
    "timestamp": _TIME, "param_names": {"type": "array", "items": _STR},
    "count": {"type": "integer"}, "pours": {"type": "array", "items": _POUR},
    "latest": _POUR}, "baxter_pour.Library", optional=("latest",)))

TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"


@dataclass(frozen=True)
class ViewChannels:
    """The JSON channels the view serves, by role."""

    joint_states: Channel = JOINT_STATES
    arm_status: Channel = ARM_STATUS
    weight: Channel = SCALE
    turntable: Channel = TURNTABLE
    robot_description: Channel = ROBOT_DESCRIPTION
    library: Channel = LIBRARY

    def __iter__(self) -> Iterator[Channel]:
        return iter((self.joint_states, self.arm_status, self.weight, self.turntable,
                     self.robot_description, self.library))


VIEW_CHANNELS = ViewChannels()
