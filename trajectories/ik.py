"""Inverse kinematics of the spout frame: warm-started damped least squares.

Two solvers share one error definition (world-aligned: position error in metres, then the
rotation vector of ``R_desired · Rᵀ`` in radians):

* :func:`solve_ik` — one pose at a time through Pinocchio, Levenberg–Marquardt damped least
  squares; when a step would leave the joint range, the step is recomputed as a small
  box-constrained QP with clarabel (joint limits as bounds) instead of being clipped.
* :func:`refine_ik_batch` — N poses at once in numpy (Gauss–Newton with minimum-norm steps,
  so the redundant self-motion of the 7-joint arm stays where the initial guesses put it);
  the planner uses it to polish an interpolated guess at every output sample.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import clarabel
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy import sparse

from trajectories.robot import ArmModel

__all__ = [
    "IkResult",
    "newton_step_ik",
    "pose_error",
    "pose_error_batch",
    "refine_ik_batch",
    "solve_ik",
]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class IkResult:
    """One IK solution: ``q`` (7,) rad and its residual errors."""

    q: FloatArray
    converged: bool
    iterations: int
    position_error_m: float
    rotation_error_rad: float


def _log3_batch(M: FloatArray) -> FloatArray:
    """Rotation vectors of rotation matrices ``M`` (N, 3, 3)."""
    cos = np.clip((np.trace(M, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    vee = 0.5 * np.stack(
        [M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=-1
    )
    sin = np.sin(theta)
    small = sin < 1e-9
    scale = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, sin))
    if np.any(small & (theta > 1.0)):  # angle near π: fall back to Pinocchio per item
        out = vee * scale[:, None]
        for i in np.flatnonzero(small & (theta > 1.0)):
            out[i] = pin.log3(M[i])
        return out
    return vee * scale[:, None]


def pose_error(R: FloatArray, p: FloatArray, R_des: FloatArray, p_des: FloatArray) -> FloatArray:
    """(6,) error of pose (R, p) against the desired one: [Δp (m), rotation vector (rad)]."""
    return np.concatenate([p_des - p, pin.log3(R_des @ R.T)])


def pose_error_batch(
    R: FloatArray, p: FloatArray, R_des: FloatArray, p_des: FloatArray
) -> FloatArray:
    """(N, 6) errors of N poses, as :func:`pose_error`."""
    return np.concatenate([p_des - p, _log3_batch(R_des @ np.swapaxes(R, 1, 2))], axis=1)


def _qp_step(J: FloatArray, e: FloatArray, damping: float, lo: FloatArray,
             hi: FloatArray) -> FloatArray | None:
    """min ½‖J dq − e‖² + ½ λ ‖dq‖²  s.t.  lo ≤ dq ≤ hi, with clarabel."""
    n = J.shape[1]
    P = sparse.csc_matrix(np.triu(J.T @ J + damping * np.eye(n)))
    c = -(J.T @ e)
    A = sparse.csc_matrix(np.vstack([np.eye(n), -np.eye(n)]))
    b = np.concatenate([hi, -lo])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(P, c, A, b, [clarabel.NonnegativeConeT(2 * n)], settings)
    sol = solver.solve()
    if str(sol.status) not in ("Solved", "AlmostSolved"):
        return None
    return np.asarray(sol.x, dtype=np.float64)


def solve_ik(
    arm: ArmModel,
    R_des: FloatArray,
    p_des: FloatArray,
    q_seed: npt.ArrayLike,
    *,
    tol: float = 1e-9,
    max_iter: int = 100,
    damping: float = 1e-6,
) -> IkResult:
    """Spout pose (``R_des``, ``p_des``) in world → joint angles, starting from ``q_seed``.

    Joint positions stay within the arm's limits (with their margin). Converged when both
    the position error (m) and the rotation error (rad) are below ``tol``. Never raises on
    non-convergence: callers decide (the planner raises :class:`InfeasiblePour`).
    """
    model, data, fid = arm.model, arm.data, arm.spout_frame_id
    lo, hi = arm.limits.lower_safe_rad, arm.limits.upper_safe_rad
    q = np.clip(np.asarray(q_seed, dtype=np.float64), lo, hi)
    lam = damping
    e = np.full(6, np.inf)
    it = 0
    cost = np.inf
    for _ in range(max_iter):
        it += 1
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, data, fid)
        oMf = data.oMf[fid]
        e = pose_error(oMf.rotation, oMf.translation, R_des, p_des)
        if np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol:
            break
        cost = float(e @ e)
        for _ in range(30):
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), e)
            q_new = q + dq
            if np.any(q_new < lo) or np.any(q_new > hi):
                step = _qp_step(J, e, lam, lo - q, hi - q)
                if step is None:
                    break
                q_new = q + step
            pin.framesForwardKinematics(model, data, q_new)
            f_new = data.oMf[fid]
            e_new = pose_error(f_new.rotation, f_new.translation, R_des, p_des)
            if float(e_new @ e_new) < cost:
                q = q_new
                lam = max(lam / 10.0, damping)
                break
            lam *= 10.0
        else:
            break  # no step reduces the error: a local minimum (e.g. out of reach)
    return IkResult(
        q=q,
        converged=bool(np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol),
        iterations=it,
        position_error_m=float(np.linalg.norm(e[:3])),
        rotation_error_rad=float(np.linalg.norm(e[3:])),
    )


def newton_step_ik(
    arm: ArmModel,
    R_des: FloatArray,
    p_des: FloatArray,
    q_guess: FloatArray,
    *,
    steps: int = 2,
    tol: float = 1e-7,
) -> FloatArray | None:
    """The warm-start fast path: ``steps`` plain Gauss–Newton steps from a guess that is
    already close (the previous solution extrapolated along the path).

    Returns the solution if it is within ``tol`` (m and rad) and inside the joint
    limits, else None (the caller falls back to :func:`solve_ik`).
    """
    model, data, fid = arm.model, arm.data, arm.spout_frame_id
    q = q_guess
    tol2 = tol * tol
    for _ in range(steps + 1):
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, data, fid)
        oMf = data.oMf[fid]
        e = pose_error(oMf.rotation, oMf.translation, R_des, p_des)
        ep, er = e[:3], e[3:]
        if ep @ ep < tol2 and er @ er < tol2:
            lim = arm.limits
            if np.all(q >= lim.lower_safe_rad) and np.all(q <= lim.upper_safe_rad):
                return q
            return None
        q = q + J.T @ np.linalg.solve(J @ J.T, e)
    return None


def refine_ik_batch(
    arm: ArmModel,
    R_des: FloatArray,
    p_des: FloatArray,
    Q0: FloatArray,
    *,
    tol: float = 1e-12,
    max_iterations: int = 6,
    damping: float = 1e-12,
) -> tuple[FloatArray, FloatArray]:
    """Gauss–Newton polish of N initial guesses ``Q0`` (N, 7) towards N spout poses.

    Iterates until every pose error component (m and rad) is below ``tol``, at most
    ``max_iterations`` times (quadratic convergence from close guesses takes two or
    three; the default ``tol`` keeps the finite-differenced jerk free of IK noise even at
    1 kHz). Returns the joint angles (N, 7) and the final errors (N, 6);
    callers check the errors. Minimum-norm steps keep each solution's self-motion (elbow)
    where its guess put it; the guesses must already be close (the planner interpolates
    exact IK solutions at knots).
    """
    Q = np.array(Q0, dtype=np.float64, copy=True)
    eye = damping * np.eye(6)
    R, p, J = arm.spout_fk_jacobian_batch(Q)
    E = pose_error_batch(R, p, R_des, p_des)
    for _ in range(max_iterations):
        if float(np.max(np.abs(E))) < tol:
            break
        JJt = J @ np.swapaxes(J, 1, 2) + eye
        Q += np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, E[:, :, None])[:, :, 0])
        R, p, J = arm.spout_fk_jacobian_batch(Q)
        E = pose_error_batch(R, p, R_des, p_des)
    return Q, E
