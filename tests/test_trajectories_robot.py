"""Kinematics: Pinocchio vs batched numpy FK/Jacobians, numerical Jacobians, IK round trips."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from trajectories.cell import BottleGeometry
from trajectories.ik import pose_error, solve_ik
from trajectories.limits import LEFT_ARM_JOINTS
from trajectories.robot import ArmModel, baxter_urdf_path, load_arm


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return load_arm()


def _random_q(arm: ArmModel, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(arm.limits.lower_safe_rad, arm.limits.upper_safe_rad, size=(n, 7))


def test_urdf_exists_and_limits_come_from_it(arm: ArmModel) -> None:
    assert baxter_urdf_path().name == "baxter.urdf"
    assert arm.joint_names == LEFT_ARM_JOINTS
    assert arm.limits.lower_rad[3] == pytest.approx(-0.05)
    assert arm.limits.upper_rad[3] == pytest.approx(2.618)
    assert arm.limits.velocity_rad_s.tolist() == [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0]


def test_batched_fk_and_jacobian_match_pinocchio(arm: ArmModel) -> None:
    Q = _random_q(arm, np.random.default_rng(0), 20)
    R, p, J = arm.spout_fk_jacobian_batch(Q)
    for i, q in enumerate(Q):
        pose = arm.frame_pose(q, "spout")
        np.testing.assert_allclose(p[i], pose.translation, atol=1e-12)
        np.testing.assert_allclose(R[i], pose.rotation, atol=1e-12)
        np.testing.assert_allclose(J[i], arm.frame_jacobian(q, "spout"), atol=1e-12)


def test_jacobian_matches_finite_differences(arm: ArmModel) -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    for q in _random_q(arm, rng, 5):
        J = arm.frame_jacobian(q)
        base = arm.frame_pose(q)
        num = np.empty((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            plus, minus = arm.frame_pose(q + dq), arm.frame_pose(q - dq)
            num[:3, j] = (plus.translation - minus.translation) / (2 * h)
            num[3:, j] = (pin.log3(plus.rotation @ base.rotation.T)
                          - pin.log3(minus.rotation @ base.rotation.T)) / (2 * h)
        np.testing.assert_allclose(J, num, atol=1e-6)


def test_spout_frame_is_the_bottle_geometry(arm: ArmModel) -> None:
    q = _random_q(arm, np.random.default_rng(2), 1)[0]
    bottle, spout = arm.frame_pose(q, "bottle"), arm.frame_pose(q, "spout")
    np.testing.assert_allclose(
        spout.translation, bottle.translation + bottle.rotation @ arm.bottle.spout_in_bottle_m,
        atol=1e-12)
    gripper = arm.frame_pose(q, "gripper")
    np.testing.assert_allclose(
        bottle.translation,
        gripper.translation + gripper.rotation @ np.array(arm.bottle.grasp_offset_in_gripper_m),
        atol=1e-12)


def test_grasp_offset_moves_the_spout() -> None:
    a = load_arm(BottleGeometry())
    b = load_arm(BottleGeometry(grasp_offset_in_gripper_m=(0.0, 0.0, 0.05)))
    q = np.zeros(7)
    assert np.linalg.norm(a.frame_pose(q).translation - b.frame_pose(q).translation) == (
        pytest.approx(0.03, abs=1e-9))


#: Smallest singular value of the spout Jacobian for a pose to count as well-conditioned.
#: Near singularities (σ_min ~ 1e-4, e.g. w1 ≈ 0 aligning e0 and w0) damped least squares
#: converges too slowly for 100 iterations; the planner's paths stay far from them.
_MIN_SIGMA = 0.05


# Derandomized: local IK from a perturbed seed can, rarely (~0.2% of well-conditioned
# poses), be blocked by a joint bound on its way; CI must not depend on the draw.
@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1))
def test_ik_round_trip_at_random_reachable_poses(seed: int) -> None:
    arm = _ARM
    rng = np.random.default_rng(seed)
    q_true = _random_q(arm, rng, 1)[0]
    assume(np.linalg.svd(arm.frame_jacobian(q_true), compute_uv=False).min() >= _MIN_SIGMA)
    target = arm.frame_pose(q_true)
    q_seed = np.clip(q_true + rng.normal(0, 0.15, 7), arm.limits.lower_safe_rad,
                     arm.limits.upper_safe_rad)
    res = solve_ik(arm, target.rotation, target.translation, q_seed)
    assert res.converged, res
    got = arm.frame_pose(res.q)
    err = pose_error(got.rotation, got.translation, target.rotation, target.translation)
    assert np.linalg.norm(err[:3]) < 1e-8
    assert np.linalg.norm(err[3:]) < 1e-8
    assert np.all(res.q >= arm.limits.lower_safe_rad - 1e-12)
    assert np.all(res.q <= arm.limits.upper_safe_rad + 1e-12)


def test_ik_reports_an_unreachable_pose(arm: ArmModel) -> None:
    target = arm.frame_pose(np.zeros(7))
    res = solve_ik(arm, target.rotation, target.translation + np.array([3.0, 0, 0]),
                   np.zeros(7))
    assert not res.converged
    assert res.position_error_m > 1.0


_ARM = load_arm()
