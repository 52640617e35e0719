"""Jacobians against finite differences; IK round trips, limits and the paper's linear step."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from controllers.soft import ik, pcc
from controllers.soft.arm import arm_params_from_config
from controllers.soft.jacobian import damped_pinv, geometric_jacobian_uvl, pose_jacobian
from controllers.soft.pose import pose_difference, pose_from_transform
from server.config import load_config


@pytest.fixture(scope="module")
def arm():
    return arm_params_from_config(load_config()["soft"])


def _random_q(rng, n, limits):
    q = np.empty((n, 6))
    q[:, 0::3] = rng.uniform(-np.pi, np.pi, (n, 2))
    q[:, 1::3] = rng.uniform(0.0, 1.0, (n, 2)) * limits.theta_max
    q[:, 2::3] = rng.uniform(limits.length_min, limits.length_max, (n, 2))
    return q


def _pose(q):
    return pose_from_transform(pcc.forward(q))


def test_pose_jacobian_matches_central_differences(arm):
    rng = np.random.default_rng(10)
    q = _random_q(rng, 200, arm.limits)
    q[:, 1::3] = rng.uniform(0.0, 0.6, (200, 2))  # away from gimbal lock (pitch ±π/2)
    J = pose_jacobian(q)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = h
        fd[:, :, k] = pose_difference(_pose(q + dq), _pose(q - dq)) / (2 * h)
    np.testing.assert_allclose(J, fd, atol=2e-8)


def test_geometric_jacobian_matches_differences_of_scipy_rotations_including_straight(arm):
    rng = np.random.default_rng(11)
    q = _random_q(rng, 100, arm.limits)
    q[:10, 1::3] = 0.0  # both segments straight: a regular point in (u, v, L)
    x = pcc.uvl_from_joints(q)
    T, J = geometric_jacobian_uvl(x)
    np.testing.assert_allclose(T, pcc.forward(q), atol=1e-15)
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = h
        Tp, Tm = pcc.forward(pcc.joints_from_uvl(x + dx)), pcc.forward(pcc.joints_from_uvl(x - dx))
        fd[:, :3, k] = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        dR = Tp[:, :3, :3] @ np.swapaxes(Tm[:, :3, :3], 1, 2)
        fd[:, 3:, k] = Rotation.from_matrix(dR).as_rotvec() / (2 * h)
    np.testing.assert_allclose(J, fd, atol=2e-8)
    # Twist-free arcs: rank 5 everywhere (the tip's roll about its axis follows from the rest),
    # also when straight, where (u, v) still bend the arm in any plane and only ω_z is missing.
    assert np.all(np.linalg.matrix_rank(J, tol=1e-9) == 5)
    np.testing.assert_allclose(J[:10, 5, :], 0.0, atol=1e-15)
    assert np.all(np.linalg.matrix_rank(J[:10, :5, :], tol=1e-9) == 5)


def test_alpha_columns_vanish_for_straight_segments():
    J = pose_jacobian(np.array([0.7, 0.0, 0.3, -1.0, 0.0, 0.25]))
    np.testing.assert_array_equal(J[:, 0], 0.0)
    np.testing.assert_array_equal(J[:, 3], 0.0)
    # Bending a straight arm by θ1 moves the tip along (cos α1, sin α1) at rate ≈ L1/2 + L2.
    np.testing.assert_allclose(J[:2, 1], (0.15 + 0.25) * np.array([np.cos(0.7), np.sin(0.7)]))


def test_damped_pinv_is_moore_penrose_at_zero_damping_and_tikhonov_otherwise():
    rng = np.random.default_rng(12)
    J = rng.normal(size=(30, 6, 6))
    J[:5, :, 0] = 0.0  # rank-deficient ones too
    np.testing.assert_allclose(damped_pinv(J, 0.0), np.linalg.pinv(J), atol=1e-10)
    lam = 0.3
    tik = np.linalg.solve(np.swapaxes(J, 1, 2) @ J + lam**2 * np.eye(6), np.swapaxes(J, 1, 2))
    np.testing.assert_allclose(damped_pinv(J, lam), tik, atol=1e-12)


def test_full_ik_round_trip_from_a_fixed_start_over_3000_random_configurations(arm):
    rng = np.random.default_rng(13)
    q = _random_q(rng, 3000, arm.limits)
    q[:100, 1] = 0.0  # straight segments are in range and must be solved too
    q[50:150, 4] = 0.0
    T = pcc.forward(q)
    start = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.25])
    res = ik.solve_ik(T, start, arm.limits)
    assert res.converged.all(), f"{(~res.converged).sum()} of 3000 did not converge"
    T_ik = pcc.forward(res.q)  # independent check of the reported residuals
    assert np.max(np.linalg.norm(T_ik[:, :3, 3] - T[:, :3, 3], axis=1)) < 1e-6
    assert np.max(np.abs(T_ik[:, :3, :3] - T[:, :3, :3])) < 1e-6
    q_ik = res.q
    assert np.all(q_ik[:, 1::3] >= 0) and np.all(q_ik[:, 1::3] <= arm.limits.theta_max + 1e-12)
    assert np.all(q_ik[:, 2::3] >= arm.limits.length_min - 1e-15)
    assert np.all(q_ik[:, 2::3] <= arm.limits.length_max + 1e-15)


def test_full_ik_from_pose_vectors_and_position_only_mode(arm):
    rng = np.random.default_rng(14)
    q = _random_q(rng, 1000, arm.limits)
    q[:, 1::3] *= 0.6  # pitch away from ±π/2, so pose vectors define the rotation uniquely
    y = _pose(q)
    res = ik.solve_ik(y, None, arm.limits)
    assert res.converged.all()
    np.testing.assert_allclose(pose_difference(_pose(res.q), y), 0, atol=1e-6)
    y_pos = np.concatenate([y[:, :3], np.zeros((1000, 3))], axis=1)  # angles ignored
    pos = ik.solve_ik(y_pos, None, arm.limits, weights=(1, 1, 1, 0, 0, 0))
    assert pos.converged.all()
    assert np.max(np.linalg.norm(pcc.forward(pos.q)[:, :3, 3] - y[:, :3], axis=1)) < 1e-6


def test_unreachable_target_stops_on_the_limits_and_reports_failure(arm):
    far = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # straight, longer than both bellows allow
    res = ik.solve_ik(far, None, arm.limits, weights=(1, 1, 1, 0, 0, 0), restarts=2)
    assert not res.converged
    np.testing.assert_allclose(res.q[2::3], arm.limits.length_max, atol=1e-12)
    np.testing.assert_allclose(res.position_error, 1.0 - arm.limits.length_max.sum(), atol=1e-9)
    assert res.iterations > 0 and res.starts == 3


def test_linearised_step_is_exact_to_first_order(arm):
    q_ref = np.array(arm.ik.linearised_reference)
    rng = np.random.default_rng(15)
    direction = rng.normal(size=6)
    errors = []
    for eps in (1e-2, 1e-3):
        y = _pose(q_ref + eps * direction)  # a reachable pose near the reference
        errors.append(np.linalg.norm(pose_difference(_pose(ik.linearised_ik(y, q_ref)), y)))
    # The pose error of a first-order step shrinks like eps²: 10× smaller eps, ≈100× smaller.
    assert errors[1] < errors[0] / 50
    # And it is the paper's formula with the (SVD) Moore–Penrose inverse.
    y = _pose(q_ref + 0.05 * direction)
    J_plus = np.linalg.pinv(pose_jacobian(q_ref), rcond=1e-10)
    manual = q_ref + J_plus @ pose_difference(y, _pose(q_ref))
    np.testing.assert_allclose(ik.linearised_ik(y, q_ref), manual, atol=1e-12)


def test_linearised_step_batches_over_targets(arm):
    q_ref = np.array(arm.ik.linearised_reference)
    y = _pose(q_ref + np.random.default_rng(16).normal(scale=0.02, size=(7, 6)))
    out = ik.linearised_ik(y, q_ref, damping=1e-4)
    assert out.shape == (7, 6)
    np.testing.assert_allclose(out[3], ik.linearised_ik(y[3], q_ref, damping=1e-4))


def test_derivatives_are_continuous_through_theta_zero():
    # ∂T/∂(u, v, L) approaching the straight segment from any direction tends to its value there.
    from controllers.soft.jacobian import transform_derivatives_uvl

    x0 = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.25])
    _, d0 = transform_derivatives_uvl(x0)
    for eps in (1e-4, 1e-7):
        for angle in (0.0, 1.0, 2.5, -2.0):
            x = x0 + eps * np.array([np.cos(angle), np.sin(angle), 0, -np.sin(angle), 0, 0])
            _, d = transform_derivatives_uvl(x)
            assert np.max(np.abs(d - d0)) < 10 * eps


def test_ik_solves_targets_on_the_joint_limits(arm):
    q = np.array(
        [
            [0.3, np.pi / 2, 0.355, -1.0, np.pi / 2, 0.389],  # both bent fully, both longest
            [0.3, np.pi / 2, 0.255, 2.0, 0.3, 0.138],  # shortest lengths
            [0.0, 0.0, 0.255, 0.0, 0.0, 0.138],  # straight and shortest
            [1.0, 1e-9, 0.3, -2.0, 1e-9, 0.2],  # as good as straight
        ]
    )
    T = pcc.forward(q)
    res = ik.solve_ik(T, np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.25]), arm.limits)
    assert res.converged.all()
    assert np.max(np.linalg.norm(pcc.forward(res.q)[:, :3, 3] - T[:, :3, 3], axis=1)) < 1e-6


def test_single_target_path_matches_the_batched_solve(arm):
    # One target per call runs the same iteration on Python floats: same solutions, same counts.
    rng = np.random.default_rng(17)
    q = _random_q(rng, 40, arm.limits)
    T = pcc.forward(q)
    start = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.25])
    for weights in ((1, 1, 1, 1, 1, 1), (1, 1, 1, 0, 0, 0)):
        batched = ik.solve_ik(T, start, arm.limits, weights)
        for i in range(40):
            one = ik.solve_ik(T[i], start, arm.limits, weights)
            np.testing.assert_allclose(
                pcc.uvl_from_joints(one.q), pcc.uvl_from_joints(batched.q[i]), atol=1e-9
            )
            assert one.iterations == batched.iterations[i] and one.converged


def test_rotation_vectors_match_scipy_including_half_turns():
    from controllers.soft.ik import _rotation_vector, _rotvec_scalar

    rng = np.random.default_rng(18)
    rv = Rotation.random(200, random_state=19).as_rotvec()
    axes = rng.normal(size=(20, 3))
    rv[:20] = np.pi * axes / np.linalg.norm(axes, axis=1, keepdims=True)  # exactly π
    R = Rotation.from_rotvec(rv).as_matrix()
    got = _rotation_vector(R)
    one = np.array([_rotvec_scalar(tuple(Ri.ravel()), tuple(np.eye(3).ravel())) for Ri in R])
    for out in (got, one):
        # At π, +axis and −axis are the same rotation: compare the rotations they make.
        np.testing.assert_allclose(Rotation.from_rotvec(out).as_matrix(), R, atol=1e-7)
        np.testing.assert_allclose(
            np.linalg.norm(out, axis=1), np.linalg.norm(rv, axis=1), atol=1e-7
        )
