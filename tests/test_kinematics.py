"""Forward, differential and velocity kinematics against independent references: the seed's
printed X, Y, Z, the DH product, finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.arm import kinematics as kin
from twin.arm.ik import ik_closed_form
from twin.errors import InvalidInput, JointLimitError

EPS = 1e-6


def seed_xyz(L, q):
    """The seed's Topic 03 expressions, transcribed term by term (sp. -> math.)."""
    L1, L2, L3, L4 = L
    q1, q2, q3, q4 = q
    sin, cos = math.sin, math.cos
    X = (L1 * cos(q1) + L2 * cos(q1) * cos(q2) - L3 * sin(q2) * sin(q3) * cos(q1)
         + L3 * cos(q1) * cos(q2) * cos(q3)
         + L4 * (-sin(q2) * sin(q3) * cos(q1) + cos(q1) * cos(q2) * cos(q3)) * cos(q4)
         + L4 * (-sin(q2) * cos(q1) * cos(q3) - sin(q3) * cos(q1) * cos(q2)) * sin(q4))
    Y = (L1 * sin(q1) + L2 * sin(q1) * cos(q2) - L3 * sin(q1) * sin(q2) * sin(q3)
         + L3 * sin(q1) * cos(q2) * cos(q3)
         + L4 * (-sin(q1) * sin(q2) * sin(q3) + sin(q1) * cos(q2) * cos(q3)) * cos(q4)
         + L4 * (-sin(q1) * sin(q2) * cos(q3) - sin(q1) * sin(q3) * cos(q2)) * sin(q4))
    Z = (L2 * sin(q2) + L3 * sin(q2) * cos(q3) + L3 * sin(q3) * cos(q2)
         + L4 * (-sin(q2) * sin(q3) + cos(q2) * cos(q3)) * sin(q4)
         + L4 * (sin(q2) * cos(q3) + sin(q3) * cos(q2)) * cos(q4))
    return np.array([X, Y, Z])


def test_tool_point_equals_the_seed_expressions(model, random_q):
    for q in random_q(500):
        assert np.allclose(kin.tool_point(model, q), seed_xyz(model.lengths, q), atol=1e-14)


def test_closed_form_pose_equals_the_dh_product(model, random_q):
    for q in random_q(300):
        F = kin.frames(model, q)
        assert np.allclose(kin.tool_pose(model, q), F[-1], atol=1e-14)
        assert np.allclose(F[-1][:3, 3], kin.tool_point(model, q), atol=1e-14)
        R = F[-1][:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
        # the DH product's x_tool in the arm's vertical plane: its elevation over the radial
        # direction (cos q1, sin q1, 0), signed, so every quadrant of the pitch is checked
        radial = R[0, 0] * math.cos(q[0]) + R[1, 0] * math.sin(q[0])
        pitch = math.atan2(R[2, 0], radial)
        assert abs(kin.wrap_angle(pitch - kin.tool_pitch(model, q))) < 1e-12
        assert -math.pi <= kin.tool_pitch(model, q) < math.pi


def test_cup_points_straight_down_at_pitch_minus_half_pi(model):
    q = model.pose("home")
    assert math.isclose(kin.tool_pitch(model, q), -math.pi / 2, abs_tol=1e-15)
    assert np.allclose(kin.tool_pose(model, q)[:3, 0], [0, 0, -1], atol=1e-15)


def test_position_jacobian_matches_finite_differences(model, random_q):
    for q in random_q(200, seed=3):
        J = kin.jacobian_position(model, q, check_limits=False)
        fd = np.column_stack([
            (kin.tool_point(model, q + EPS * e, check_limits=False)
             - kin.tool_point(model, q - EPS * e, check_limits=False)) / (2 * EPS)
            for e in np.eye(4)])
        assert np.allclose(J, fd, atol=1e-8)


def test_angular_jacobian_matches_finite_differences_of_rotation(model, random_q):
    for q in random_q(100, seed=4):
        J = kin.jacobian(model, q, check_limits=False)
        R = kin.tool_pose(model, q, check_limits=False)[:3, :3]
        for i, e in enumerate(np.eye(4)):
            Rp = kin.tool_pose(model, q + EPS * e, check_limits=False)[:3, :3]
            Rm = kin.tool_pose(model, q - EPS * e, check_limits=False)[:3, :3]
            W = (Rp - Rm) / (2 * EPS) @ R.T  # skew(omega)
            assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=1e-8)
        assert np.allclose(J[:3], kin.jacobian_position(model, q, check_limits=False))


def test_batch_equals_single(model, random_q):
    Q = random_q(2000, seed=5)
    P = kin.tool_points_batch(model, Q)
    assert np.allclose(P, [kin.tool_point(model, q) for q in Q], atol=1e-15)
    assert np.allclose(kin.tool_pitch_batch(model, Q), [kin.tool_pitch(model, q) for q in Q])
    JT = kin.jacobian_task_batch(model, Q[:50])
    assert np.allclose(JT, [kin.jacobian_task(model, q) for q in Q[:50]], atol=1e-15)


def test_task_bias_is_the_derivative_of_the_jacobian(model, random_q):
    Q, Qd = random_q(50, seed=6), np.random.default_rng(7).uniform(-2, 2, (50, 4))
    h = 1e-6
    Jp = kin.jacobian_task_batch(model, Q + h * Qd)
    Jm = kin.jacobian_task_batch(model, Q - h * Qd)
    expected = np.einsum("nij,nj->ni", (Jp - Jm) / (2 * h), Qd)
    assert np.allclose(kin.task_bias_batch(model, Q, Qd), expected, atol=1e-7)


def test_singularities_are_detected(model):
    stretched = kin.singularity(model, [0.0, 0.3, 0.0, 0.2])
    assert stretched.singular and "arm stretched" in stretched.reasons
    assert math.isclose(stretched.task_determinant, 0.0, abs_tol=1e-15)
    on_axis = ik_closed_form(model, [0.0, 0.0, 0.6], math.pi / 2).joints  # on the j1 axis
    over = kin.singularity(model, on_axis)
    assert over.reasons == ("tool over the base axis",)
    assert math.isclose(np.linalg.det(kin.jacobian_task(model, on_axis)), 0.0, abs_tol=1e-12)
    away = kin.singularity(model, model.pose("home"))
    assert not away.singular and away.manipulability > 0.01
    J = kin.jacobian_task(model, model.pose("home"))
    assert math.isclose(np.linalg.det(J), away.task_determinant, rel_tol=1e-12)


def test_forward_velocity_is_j_times_qd(model, random_q):
    q = random_q(1, seed=8)[0]
    qd = np.array([0.1, -0.2, 0.3, 0.05])
    h = 1e-6
    v = (kin.tool_point(model, q + h * qd, check_limits=False)
         - kin.tool_point(model, q - h * qd, check_limits=False)) / (2 * h)
    assert np.allclose(kin.tool_velocity(model, q, qd)[:3], v, atol=1e-8)


def test_inverse_velocity_reproduces_the_tool_velocity(model):
    q = model.pose("home")
    v = np.array([0.05, -0.02, 0.1])
    for pitch_rate in (None, 0.0, 0.2):
        result = kin.joint_velocity(model, q, v, pitch_rate)
        assert result.scale == 1.0 and result.damping == 0.0
        assert np.allclose(kin.jacobian_position(model, q) @ result.qd, v, atol=1e-12)
        if pitch_rate is not None:
            assert math.isclose(result.qd[1:].sum(), pitch_rate, abs_tol=1e-12)


def test_inverse_velocity_scales_to_limits_and_damps_near_singularity(model):
    fast = kin.joint_velocity(model, model.pose("home"), [3.0, 0.0, 0.0], 0.0)
    assert fast.scale < 1.0
    assert np.max(np.abs(fast.qd) / model.limits.velocity) == pytest.approx(1.0)
    assert np.allclose(fast.achieved[:3] / fast.scale, [3.0, 0.0, 0.0], atol=1e-9)
    near = kin.joint_velocity(model, [0.0, 0.3, 1e-4, 0.2], [0.1, 0.0, 0.0], 0.0)
    assert near.damping > 0 and np.all(np.isfinite(near.qd))
    assert np.all(np.abs(near.qd) <= model.limits.velocity + 1e-12)


@pytest.mark.parametrize("bad", [[0, 0, 0], [0, 0, 0, 0, 0], [0, math.nan, 0, 0],
                                 [0, 0, math.inf, 0], "abcd", None])
def test_bad_joints_are_a_clear_error(model, bad):
    with pytest.raises(InvalidInput):
        kin.tool_point(model, bad)
    with pytest.raises(InvalidInput):
        kin.jacobian(model, bad)


def test_joints_outside_limits_name_the_joint(model):
    with pytest.raises(JointLimitError, match="j2") as info:
        kin.tool_point(model, [0.0, 3.0, 0.0, 0.0])
    assert info.value.joint == "j2" and info.value.limit == model.limits.upper[1]
    assert kin.tool_point(model, [0.0, 3.0, 0.0, 0.0], check_limits=False).shape == (3,)
    with pytest.raises(JointLimitError, match="configuration 1"):
        kin.tool_points_batch(model, np.array([[0, 0, 0, 0], [4.0, 0, 0, 0]]))
    with pytest.raises(InvalidInput, match="not finite"):
        kin.tool_points_batch(model, np.array([[0, 0, 0, 0], [math.nan, 0, 0, 0]]))
    with pytest.raises(InvalidInput, match="shape"):
        kin.tool_points_batch(model, np.zeros((3, 3)))


def test_cos_sin_from_half_angle_tangent_matches_numpy():
    x = np.random.default_rng(9).uniform(-10, 10, 100_000)
    c, s = kin.cos_sin(np.append(x, [0.0, math.pi, -math.pi, math.pi / 2]))
    assert np.abs(c[:-4] - np.cos(x)).max() < 5e-16
    assert np.abs(s[:-4] - np.sin(x)).max() < 5e-16
    assert np.allclose(c[-4:], [1, -1, -1, 0], atol=1e-15)


def test_closed_form_task_solve_matches_lapack(model, random_q):
    Q = random_q(1000, seed=10)
    X = np.random.default_rng(11).normal(size=(1000, 4))
    reference = np.linalg.solve(kin.jacobian_task_batch(model, Q), X[..., None])[..., 0]
    assert np.allclose(kin.solve_task_batch(model, Q, X), reference, rtol=1e-9, atol=1e-12)
    singular = np.array([[0.0, 0.3, 0.0, 0.2]])  # elbow straight
    assert np.isnan(kin.solve_task_batch(model, singular, np.ones((1, 4)))).all()


def test_task_rates_match_lapack_with_the_bias_between(model, random_q):
    """qd and qdd from one pass (a line's sampling) against LAPACK's solve of J_task, with
    task_bias_batch (checked against the Jacobian's derivative above) between them."""
    Q = random_q(500, seed=12)
    rng = np.random.default_rng(13)
    xd, xdd = rng.normal(size=(500, 4)), rng.normal(size=(500, 4))
    J = kin.jacobian_task_batch(model, Q)
    qd, qdd = kin.task_rates_batch(model, Q, xd, xdd)
    qd_ref = np.linalg.solve(J, xd[..., None])[..., 0]
    bias = kin.task_bias_batch(model, Q, qd_ref)
    qdd_ref = np.linalg.solve(J, (xdd - bias)[..., None])[..., 0]
    assert np.allclose(qd, qd_ref, rtol=1e-9, atol=1e-12)
    # (qdd carries qd squared through the bias: judged where J_task is well conditioned;
    # near a singularity both sides are huge and agree only to the conditioning)
    tame = np.linalg.cond(J) < 1e3
    assert tame.sum() > 400
    assert np.allclose(qdd[tame], qdd_ref[tame], rtol=1e-9, atol=1e-10)
    singular = np.array([[0.0, 0.3, 0.0, 0.2]])  # elbow straight: whole rows NaN
    assert all(np.isnan(v).all() for v in kin.task_rates_batch(model, singular,
                                                               np.ones((1, 4)),
                                                               np.ones((1, 4))))


def test_batch_errors_name_the_row_across_blocks(model):
    Q = np.zeros((kin.BLOCK + 10, 4))
    Q[kin.BLOCK + 3, 1] = 3.0
    with pytest.raises(JointLimitError, match=f"configuration {kin.BLOCK + 3}"):
        kin.tool_points_batch(model, Q)
