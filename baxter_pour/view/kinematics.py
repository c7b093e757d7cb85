"""Every URDF link's pose from the arm's joint states: the transforms of Foxglove's
``/tf`` (``foxglove.FrameTransforms``) that move the URDF layer's robot.

The model is the whole ``baxter_description`` URDF of example-robot-data (the one
:mod:`trajectories.robot` plans with), built by Pinocchio; joints other than those in a
joint state keep their :data:`~trajectories.robot.LOCKED_Q` value (the right arm in its
neutral pose; head and grippers at 0), as the planner assumes. One transform per URDF
joint, parent link → child link (the frames are the links' names, as Foxglove's URDF layer
names them), so the tree is the URDF's and the layer's own fixed-joint transforms agree;
plus ``world`` → the root link (identity: the planner's world frame is the URDF root's,
see :mod:`trajectories.cell`).
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from baxter_pour.errors import CommandError
from trajectories.robot import LOCKED_Q, baxter_urdf_path

log = logging.getLogger(__name__)

__all__ = ["WORLD_FRAME", "LinkTransform", "RobotKinematics", "UrdfJoint", "urdf_joints"]

#: The frame the scene (cup, turntable, bottle) is drawn in: the planner's world.
WORLD_FRAME = "world"


@dataclass(frozen=True)
class UrdfJoint:
    """One ``<joint>`` of a URDF: its name, type and the links it connects."""

    name: str
    type: str
    parent: str
    child: str


@dataclass(frozen=True)
class LinkTransform:
    """The pose of ``child`` in ``parent``: translation (m) and unit quaternion
    (x, y, z, w)."""

    parent: str
    child: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


def urdf_joints(urdf_text: str) -> list[UrdfJoint]:
    """The joints of a URDF document, in document order."""
    root = ET.fromstring(urdf_text)
    out = []
    for j in root.findall("joint"):  # direct children: <transmission> nests <joint>s too
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise CommandError(f"URDF joint {j.get('name')!r} lacks a parent or child link")
        out.append(UrdfJoint(str(j.get("name")), str(j.get("type")), str(parent.get("link")),
                             str(child.get("link"))))
    return out


def root_link(joints: Sequence[UrdfJoint]) -> str:
    """The link that is no joint's child."""
    children = {j.child for j in joints}
    roots = sorted({j.parent for j in joints} - children)
    if len(roots) != 1:
        raise CommandError(f"URDF has {len(roots)} root links {roots}, expected one")
    return roots[0]


def _transform(parent: str, child: str, m: pin.SE3) -> LinkTransform:
    q = pin.Quaternion(m.rotation)
    t = m.translation
    return LinkTransform(parent, child, (float(t[0]), float(t[1]), float(t[2])),
                         (float(q.x), float(q.y), float(q.z), float(q.w)))


class RobotKinematics:
    """Forward kinematics of every link of the URDF at ``path`` (default: Baxter's).
    Not thread-safe (one Pinocchio ``Data``): the view calls it under its lock."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path if path is not None else baxter_urdf_path()
        self.urdf = self.path.read_text()
        self.joints = urdf_joints(self.urdf)
        self.root = root_link(self.joints)
        self.model = pin.buildModelFromUrdf(str(self.path))
        self.data = self.model.createData()
        self._q0 = pin.neutral(self.model)
        self._idx_q: dict[str, int] = {}
        for jid in range(1, self.model.njoints):
            name = self.model.names[jid]
            if self.model.joints[jid].nq == 1:
                self._idx_q[name] = self.model.joints[jid].idx_q
        for name, value in LOCKED_Q.items():
            if name in self._idx_q:
                self._q0[self._idx_q[name]] = value
        self._frame_of: dict[str, int] = {}
        for j in self.joints:
            for link in (j.parent, j.child):
                if link not in self._frame_of:
                    fid = self.model.getFrameId(link, pin.FrameType.BODY)
                    if fid >= self.model.nframes:
                        raise CommandError(f"URDF link {link!r} has no Pinocchio body frame")
                    self._frame_of[link] = fid

    def configuration(self, names: Sequence[str],
                      positions_rad: Sequence[float]) -> npt.NDArray[np.float64]:
        """The model's q: the locked defaults with ``names`` set to ``positions_rad``
        (names the model lacks are ignored, e.g. a gripper's)."""
        q = self._q0.copy()
        for name, value in zip(names, positions_rad, strict=True):
            i = self._idx_q.get(name)
            if i is not None:
                q[i] = value
        return q

    def link_poses(self, names: Sequence[str],
                   positions_rad: Sequence[float]) -> dict[str, pin.SE3]:
        """Every link's pose in the root link's frame at these joint positions."""
        pin.framesForwardKinematics(self.model, self.data,
                                    self.configuration(names, positions_rad))
        return {link: self.data.oMf[fid] for link, fid in self._frame_of.items()}

    def transforms(self, names: Sequence[str],
                   positions_rad: Sequence[float]) -> list[LinkTransform]:
        """``world`` → root, then parent → child of every URDF joint."""
        poses = self.link_poses(names, positions_rad)
        out = [_transform(WORLD_FRAME, self.root, pin.SE3.Identity())]
        for j in self.joints:
            out.append(_transform(j.parent, j.child, poses[j.parent].actInv(poses[j.child])))
        return out
