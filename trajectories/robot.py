"""Baxter's left arm as a Pinocchio model, with the bottle and its spout attached.

:func:`load_arm` reads the ``baxter_description`` URDF shipped by example-robot-data,
locks every joint but the 7 left-arm joints (:data:`LOCKED_Q`), and adds two frames to
the left gripper: ``bottle`` (grasp point, see :mod:`trajectories.cell`) and ``spout``.

:class:`ArmModel` offers single-configuration FK and Jacobians through Pinocchio, and
batched (N configurations at once) FK and Jacobians of the spout frame in numpy, built
from the same model's joint placements: the planner evaluates hundreds of samples per
call and Python overhead per sample would dominate. Tests check both against each other.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from trajectories.cell import BottleGeometry
from trajectories.errors import PlanningError
from trajectories.limits import LEFT_ARM_JOINTS, JointLimits, urdf_joint_limits

__all__ = ["LOCKED_Q", "ArmModel", "baxter_urdf_path", "load_arm", "reduced_model"]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

#: Configuration of every joint that is not a left-arm joint (rad / m); others are 0.
#: The right arm sits in Baxter's neutral pose.
LOCKED_Q: dict[str, float] = {
    "right_s0": 0.0,
    "right_s1": -0.55,
    "right_e0": 0.0,
    "right_e1": 0.75,
    "right_w0": 0.0,
    "right_w1": 1.26,
    "right_w2": 0.0,
}

GRIPPER_FRAME = "left_gripper"


def baxter_urdf_path() -> Path:
    """Path of ``baxter.urdf`` from the installed example-robot-data package."""
    from example_robot_data.robots_loader import getModelPath

    rel = "baxter_description/urdf/baxter.urdf"
    path = (Path(getModelPath(rel)) / rel).resolve()
    if not path.is_file():
        raise PlanningError(f"Baxter URDF not found at {path} (is example-robot-data installed?)")
    return path


@functools.lru_cache(maxsize=1)
def reduced_model() -> pin.Model:
    """The URDF's model with every joint but the 7 left-arm joints locked (cached: copy it
    before adding frames)."""
    full = pin.buildModelFromUrdf(str(baxter_urdf_path()))
    q_ref = pin.neutral(full)
    lock = []
    for jid in range(1, full.njoints):
        name = full.names[jid]
        if name in LEFT_ARM_JOINTS:
            continue
        lock.append(jid)
        if name in LOCKED_Q:
            q_ref[full.joints[jid].idx_q] = LOCKED_Q[name]
    reduced = pin.buildReducedModel(full, lock, q_ref)
    names = tuple(reduced.names[1:])
    if names != LEFT_ARM_JOINTS:
        raise PlanningError(f"unexpected joints in the reduced Baxter model: {names}")
    return reduced


def _se3(translation: npt.ArrayLike, rpy: npt.ArrayLike = (0.0, 0.0, 0.0)) -> pin.SE3:
    return pin.SE3(pin.rpy.rpyToMatrix(np.asarray(rpy, dtype=float)),
                   np.asarray(translation, dtype=float))


@dataclass(frozen=True, eq=False)
class ArmModel:
    """The left arm with the bottle attached. Build with :func:`load_arm`.

    ``q`` arrays are (7,) in :data:`trajectories.limits.LEFT_ARM_JOINTS` order, rad.
    """

    model: pin.Model
    data: pin.Data
    limits: JointLimits
    bottle: BottleGeometry
    gripper_frame_id: int
    bottle_frame_id: int
    spout_frame_id: int
    # Batched-FK constants: joint placements (7, 3, 3) / (7, 3) relative to the parent
    # joint, and the spout placement relative to the last joint.
    _joint_rot: FloatArray
    _joint_pos: FloatArray
    _tool_rot: FloatArray
    _tool_pos: FloatArray

    @property
    def joint_names(self) -> tuple[str, ...]:
        return LEFT_ARM_JOINTS

    # ------------------------------------------------------------ single q (Pinocchio)
    def frame_pose(self, q: npt.ArrayLike, frame: str = "spout") -> pin.SE3:
        """Pose of ``frame`` (``gripper``, ``bottle`` or ``spout``) in world at ``q``."""
        fid = self._frame_id(frame)
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[fid].copy()

    def frame_jacobian(self, q: npt.ArrayLike, frame: str = "spout") -> FloatArray:
        """(6, 7) Jacobian of ``frame``: rows linear then angular, world-aligned axes at
        the frame's origin (Pinocchio's ``LOCAL_WORLD_ALIGNED``)."""
        fid = self._frame_id(frame)
        J = pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), fid,
            pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
        )
        return np.array(J)

    def _frame_id(self, frame: str) -> int:
        ids = {"gripper": self.gripper_frame_id, "bottle": self.bottle_frame_id,
               "spout": self.spout_frame_id}
        if frame not in ids:
            raise PlanningError(f"unknown frame {frame!r}; known: {sorted(ids)}")
        return ids[frame]

    # ------------------------------------------------------------ batched (numpy)
    def spout_fk_batch(self, Q: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Spout pose for N configurations ``Q`` (N, 7): rotations (N, 3, 3), positions
        (N, 3) in world."""
        R, p, _, _ = self._chain(np.asarray(Q, dtype=float))
        return R, p

    def spout_fk_jacobian_batch(
        self, Q: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Spout pose and (N, 6, 7) world-aligned Jacobians (linear rows first)."""
        R, p, axes, origins = self._chain(np.asarray(Q, dtype=float))
        J = np.empty((R.shape[0], 6, 7))
        J[:, 3:, :] = np.swapaxes(axes, 1, 2)
        J[:, :3, :] = np.swapaxes(np.cross(axes, p[:, None, :] - origins), 1, 2)
        return R, p, J

    def _chain(self, Q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if Q.ndim != 2 or Q.shape[1] != 7:
            raise PlanningError(f"Q must have shape (N, 7), got {Q.shape}")
        n = Q.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        p = np.zeros((n, 3))
        axes = np.empty((n, 7, 3))
        origins = np.empty((n, 7, 3))
        c, s = np.cos(Q), np.sin(Q)
        # R @ M for every configuration at once as one (3N, 3) @ (3, 3) product: one BLAS
        # call instead of N tiny batched matmuls (the planner calls this on ~1000 rows).
        for i in range(7):
            R2 = R.reshape(3 * n, 3)
            p = p + (R2 @ self._joint_pos[i]).reshape(n, 3)
            R = (R2 @ self._joint_rot[i]).reshape(n, 3, 3)
            axes[:, i] = R[:, :, 2]
            origins[:, i] = p
            x = R[:, :, 0] * c[:, i, None] + R[:, :, 1] * s[:, i, None]
            y = R[:, :, 1] * c[:, i, None] - R[:, :, 0] * s[:, i, None]
            R[:, :, 0] = x
            R[:, :, 1] = y
        R2 = R.reshape(3 * n, 3)
        p = p + (R2 @ self._tool_pos).reshape(n, 3)
        R = (R2 @ self._tool_rot).reshape(n, 3, 3)
        return R, p, axes, origins


def load_arm(bottle: BottleGeometry | None = None, limits: JointLimits | None = None) -> ArmModel:
    """Baxter's left arm with ``bottle`` in its gripper.

    ``limits`` defaults to the URDF's position and velocity limits with the default
    acceleration and jerk limits of :mod:`trajectories.limits`; if given, its position and
    velocity limits must not exceed the URDF's.
    """
    bottle = bottle if bottle is not None else BottleGeometry()
    model = reduced_model().copy()
    urdf_limits = urdf_joint_limits()
    if limits is None:
        limits = urdf_limits
    elif (np.any(limits.lower_rad < urdf_limits.lower_rad - 1e-12)
          or np.any(limits.upper_rad > urdf_limits.upper_rad + 1e-12)
          or np.any(limits.velocity_rad_s > urdf_limits.velocity_rad_s + 1e-12)):
        raise PlanningError(
            "limits must lie within the URDF's: position "
            f"{urdf_limits.lower_rad.tolist()}..{urdf_limits.upper_rad.tolist()}, velocity "
            f"{urdf_limits.velocity_rad_s.tolist()}"
        )
    gripper_id = model.getFrameId(GRIPPER_FRAME)
    gripper = model.frames[gripper_id]
    joint = gripper.parentJoint
    grasp = _se3(bottle.grasp_offset_in_gripper_m, bottle.grasp_rpy_in_gripper_rad)
    bottle_in_joint = gripper.placement * grasp
    spout_in_joint = bottle_in_joint * _se3(bottle.spout_in_bottle_m)
    bottle_id = model.addFrame(
        pin.Frame("bottle", joint, gripper_id, bottle_in_joint, pin.FrameType.OP_FRAME)
    )
    spout_id = model.addFrame(
        pin.Frame("spout", joint, bottle_id, spout_in_joint, pin.FrameType.OP_FRAME)
    )
    joint_rot = np.empty((7, 3, 3))
    joint_pos = np.empty((7, 3))
    for i in range(7):
        jid = i + 1
        if model.parents[jid] != i or model.joints[jid].shortname() != "JointModelRZ":
            raise PlanningError(
                f"joint {model.names[jid]} is not a revolute-z joint in a serial chain"
            )
        joint_rot[i] = model.jointPlacements[jid].rotation
        joint_pos[i] = model.jointPlacements[jid].translation
    if joint != 7:
        raise PlanningError(f"{GRIPPER_FRAME} is not attached to the last arm joint")
    return ArmModel(
        model=model,
        data=model.createData(),
        limits=limits,
        bottle=bottle,
        gripper_frame_id=gripper_id,
        bottle_frame_id=bottle_id,
        spout_frame_id=spout_id,
        _joint_rot=joint_rot,
        _joint_pos=joint_pos,
        _tool_rot=np.array(spout_in_joint.rotation),
        _tool_pos=np.array(spout_in_joint.translation),
    )
