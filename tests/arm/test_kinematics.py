"""UR5 kinematics: FK against closed forms, IK round trips and an independent IK.

Tolerances: 1e-9 m / 1e-9 in rotation-matrix entries / 1e-9 rad for round trips
(measured worst case ~7e-13 m, ~6e-12); the independent package (ur_analytic_ik,
C++ Hawkins solver whose FK matches ours to 2e-16) agrees to 1e-9 rad.
"""

from __future__ import annotations

import numpy as np
import pytest

from eyegrasp import kinematics as k
from eyegrasp.errors import InvalidArgument

ur_ik = pytest.importorskip("ur_analytic_ik")

N_POSES = 10_000
TOL = 1e-9


def _random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(-np.pi, np.pi, (n, 6))


def _pose_err(Ta: np.ndarray, Tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dp = np.linalg.norm(Ta[..., :3, 3] - Tb[..., :3, 3], axis=-1)
    dR = np.abs(Ta[..., :3, :3] - Tb[..., :3, :3]).max(axis=(-1, -2))
    return dp, dR


def test_fk_zero_pose_closed_form() -> None:
    # q = 0: the arm stretches along -x of the DH base, flange z along -y; from the DH
    # table: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
    T = k.fk(np.zeros(6))
    np.testing.assert_allclose(
        T[:3, 3], [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465], atol=1e-15
    )
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_fk_shoulder_up_closed_form() -> None:
    # shoulder -pi/2: upper arm and forearm vertical, height d1 + |a2| + |a3| + d5.
    q = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])
    p = k.fk(q)[:3, 3]
    np.testing.assert_allclose(
        p, [0.0, -(0.10915 + 0.0823), 0.089159 + 0.425 + 0.39225 + 0.09465], atol=1e-12
    )


def test_base_link_is_dh_base_rotated_pi_about_z() -> None:
    T = k.T_BASELINK_BASE
    np.testing.assert_allclose(T @ T, np.eye(4), atol=0)
    np.testing.assert_allclose(T[:3, :3], [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=0)
    # ur_description (ROS) reports tool0 at (0.81725, 0.19145, -0.00549) in base_link
    # for the zero configuration.
    p = (T @ k.fk(np.zeros(6)))[:3, 3]
    np.testing.assert_allclose(p, [0.81725, 0.19145, -0.005491], atol=1e-12)
    assert k.T_BASE_BASELINK is k.T_BASELINK_BASE


def test_fk_batch_matches_single_and_fk_all_ends_at_flange() -> None:
    rng = np.random.default_rng(3)
    q = _random_q(rng, 50)
    Tb = k.fk(q)
    Fa = k.fk_all(q)
    assert Tb.shape == (50, 4, 4) and Fa.shape == (50, 7, 4, 4)
    for i in range(50):
        np.testing.assert_allclose(Tb[i], k.fk(q[i]), atol=1e-15)
        np.testing.assert_allclose(Fa[i, 6], Tb[i], atol=1e-15)
        np.testing.assert_allclose(Fa[i, 0], np.eye(4), atol=0)
    # frame 1 sits d1 above the base on the base axis, whatever q is
    np.testing.assert_allclose(Fa[:, 1, :3, 3], np.tile([0, 0, 0.089159], (50, 1)), atol=1e-15)


def test_fk_matches_independent_package() -> None:
    rng = np.random.default_rng(4)
    for q in _random_q(rng, 200):
        np.testing.assert_allclose(k.fk(q), ur_ik.ur5.forward_kinematics(*q), atol=1e-14)


def test_tool_offset() -> None:
    T_ft = np.eye(4)
    T_ft[2, 3] = 0.15
    q = np.array([0.2, -1.2, 1.4, -1.7, -1.57, 0.3])
    T_bf = k.fk(q)
    T_bt = k.fk(q, T_ft)
    np.testing.assert_allclose(T_bt[:3, 3], T_bf[:3, 3] + 0.15 * T_bf[:3, 2], atol=1e-15)
    q2 = k.ik_closest(T_bt, q, T_flange_tool=T_ft)
    np.testing.assert_allclose(q2, q, atol=TOL)


def test_round_trip_10000_poses_vectorised() -> None:
    rng = np.random.default_rng(0)
    q = _random_q(rng, N_POSES)
    T = k.fk(q)
    S = k.ik_all(T)
    assert S.shape == (N_POSES, 8, 6)
    ok = np.all(np.isfinite(S), axis=-1)
    assert ok.sum(axis=1).min() >= 2  # the original branch always exists
    dp, dR = _pose_err(k.fk(np.nan_to_num(S)), T[:, None])
    assert dp[ok].max() < TOL and dR[ok].max() < TOL
    # the configuration that produced the pose is one of the solutions
    d = np.abs(k.wrap_to_pi(S - q[:, None, :])).max(axis=-1)
    assert np.nanmin(d, axis=1).max() < TOL
    assert np.all(S[ok] >= -np.pi) and np.all(S[ok] < np.pi)
    # the same 10,000 poses through the independent solver: same solution sets
    for i in range(N_POSES):
        theirs = np.array(ur_ik.ur5.inverse_kinematics(np.ascontiguousarray(T[i]))).reshape(-1, 6)
        ours = S[i][ok[i]]
        assert len(theirs) == len(ours), i
        d = np.abs(k.wrap_to_pi(theirs[:, None, :] - ours[None, :, :])).max(axis=-1)
        assert d.min(axis=1).max() < TOL, i


def test_ik_and_ik_closest_round_trip_and_agree_with_ur_analytic_ik() -> None:
    rng = np.random.default_rng(1)
    q = _random_q(rng, 300)
    for qi in q:
        T = k.fk(qi)
        ours = k.ik(T)
        theirs = np.array(ur_ik.ur5.inverse_kinematics(np.ascontiguousarray(T))).reshape(-1, 6)
        assert len(ours) == len(theirs)
        for s in theirs:
            assert np.abs(k.wrap_to_pi(ours - s)).max(axis=1).min() < TOL
        np.testing.assert_allclose(k.ik_closest(T, qi), qi, atol=TOL)


def test_ik_closest_uses_2pi_equivalents_within_limits() -> None:
    rng = np.random.default_rng(2)
    q = rng.uniform(k.JOINT_LOWER, k.JOINT_UPPER, (300, 6))
    for qi in q:
        got = k.ik_closest(k.fk(qi), qi)
        np.testing.assert_allclose(got, qi, atol=TOL)
        assert k.in_limits(got)
    # a reference near +2 pi on the base picks the +2 pi equivalent
    q0 = np.array([-0.5, -1.0, 1.0, -1.5, -1.5, 0.0])
    ref = q0.copy()
    ref[0] += 2 * np.pi - 0.01
    assert k.ik_closest(k.fk(q0), ref)[0] == pytest.approx(q0[0] + 2 * np.pi, abs=TOL)


def test_wrist_singularity_uses_theta6_ref() -> None:
    q = np.array([0.3, -1.2, 1.5, -0.4, 0.0, 0.7])  # theta5 = 0: theta4 + theta6 coupled
    T = k.fk(q)
    sols = k.ik(T, theta6_ref=0.7)
    assert len(sols) >= 1
    dp, dR = _pose_err(k.fk(sols), T)
    assert dp.max() < TOL and dR.max() < TOL
    np.testing.assert_allclose(k.ik_closest(T, q), q, atol=TOL)
    # a different free theta6 still reproduces the pose
    sols2 = k.ik(T, theta6_ref=-1.0)
    dp, dR = _pose_err(k.fk(sols2), T)
    assert dp.max() < TOL and dR.max() < TOL


def test_elbow_and_shoulder_singular_solutions_deduplicated() -> None:
    q = np.array([0.0, -0.5, 0.0, -1.0, 1.0, 0.0])  # elbow straight: theta3 = +-0 coincide
    T = k.fk(q)
    raw = k.ik_all(T)
    sols = k.ik(T)
    assert np.all(np.isfinite(raw), axis=1).sum() > len(sols) >= 1  # +-0 elbow merged
    np.testing.assert_allclose(k.ik_closest(T, q), q, atol=TOL)
    for i in range(len(sols)):
        for j in range(i):
            assert np.abs(k.wrap_to_pi(sols[i] - sols[j])).max() > 1e-6


@pytest.mark.parametrize(
    "position",
    [[2.0, 0.0, 0.3], [0.0, 0.0, 1.5], [0.0, 0.0, -1.2]],
)
def test_unreachable_raises_clear_error(position: list[float]) -> None:
    T = np.eye(4)
    T[:3, 3] = position
    assert k.ik(T).shape == (0, 6)
    with pytest.raises(k.Unreachable, match="no UR5 joint configuration"):
        k.ik_closest(T, np.zeros(6))
    assert issubclass(k.Unreachable, InvalidArgument)


def test_wrist_centre_inside_base_cylinder_unreachable() -> None:
    # wrist centre on the base axis: closer than d4 to z0, no theta1 exists
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5 + 0.0823]  # flange z up: wrist centre at (0, 0, 0.5)
    assert k.ik(T).shape == (0, 6)


def test_inputs_not_modified() -> None:
    q = np.array([0.1, -1.0, 1.0, -1.0, 1.0, 0.5])
    q_copy = q.copy()
    T_ft = np.eye(4)
    T_ft[2, 3] = 0.1
    T_ft_copy = T_ft.copy()
    T = k.fk(q, T_ft)
    T_copy = T.copy()
    k.fk_all(q)
    k.jacobian(q, T_ft)
    k.ik(T, T_ft)
    k.ik_all(T)
    k.ik_closest(T, q, T_ft)
    np.testing.assert_array_equal(q, q_copy)
    np.testing.assert_array_equal(T, T_copy)
    np.testing.assert_array_equal(T_ft, T_ft_copy)
    # constants are read-only
    with pytest.raises(ValueError):
        k.JOINT_UPPER[0] = 0.0


@pytest.mark.parametrize(
    "bad",
    [np.zeros(5), np.array([0, 0, 0, 0, np.nan, 0]), "abc", np.zeros((6, 2)).T[:, :5]],
)
def test_bad_q_rejected(bad: object) -> None:
    with pytest.raises(InvalidArgument):
        k.fk(bad)


def test_bad_pose_rejected() -> None:
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(InvalidArgument, match="orthonormal"):
        k.ik(T)
    with pytest.raises(InvalidArgument, match="4x4"):
        k.ik(np.eye(3))
    M = np.diag([1.0, 1.0, -1.0, 1.0])  # reflection
    with pytest.raises(InvalidArgument):
        k.ik(M)
    T = np.eye(4)
    T[0, 3] = np.inf
    with pytest.raises(InvalidArgument, match="finite"):
        k.ik(T)


def test_jacobian_matches_finite_difference() -> None:
    q = np.array([0.4, -1.1, 1.3, -1.2, 0.9, 0.2])
    J = k.jacobian(q)
    h = 1e-7
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        dp = (k.fk(q + dq)[:3, 3] - k.fk(q - dq)[:3, 3]) / (2 * h)
        np.testing.assert_allclose(J[:3, i], dp, atol=1e-7)


def test_limits_constants() -> None:
    np.testing.assert_allclose(k.JOINT_UPPER, [2 * np.pi] * 2 + [np.pi] + [2 * np.pi] * 3)
    np.testing.assert_allclose(k.JOINT_LOWER, -k.JOINT_UPPER)
    np.testing.assert_allclose(k.MAX_JOINT_SPEED, np.pi)
    np.testing.assert_allclose(k.MAX_JOINT_TORQUE, [150, 150, 150, 28, 28, 28])
    assert k.in_limits(np.zeros(6)) and not k.in_limits([0, 0, 3.2, 0, 0, 0])
