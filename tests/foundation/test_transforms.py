"""Transforms and proto conversions against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eyegrasp import transforms as tf
from eyegrasp.convert import (
    cloud_from_proto,
    cloud_to_proto,
    image_from_proto,
    image_to_proto,
    joints_from_proto,
    joints_to_proto,
    pose_from_proto,
    pose_to_proto,
)
from eyegrasp.errors import InvalidArgument, ResourceExhausted
from eyegrasp.v1 import common_pb2

vec3 = st.lists(st.floats(-3, 3), min_size=3, max_size=3)


def test_elementary_rotations_closed_form() -> None:
    a = 0.3
    np.testing.assert_allclose(tf.rot_z(a) @ [1, 0, 0], [np.cos(a), np.sin(a), 0], atol=1e-15)
    np.testing.assert_allclose(tf.rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(tf.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    # 90 deg about z as a quaternion: (cos 45, 0, 0, sin 45).
    np.testing.assert_allclose(tf.R_to_quat(tf.rot_z(np.pi / 2)), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(tf.rotvec_to_R([0, 0, np.pi / 2]), tf.rot_z(np.pi / 2), atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(rv=vec3, p=vec3)
def test_round_trips(rv: list[float], p: list[float]) -> None:
    T = tf.make_T(tf.rotvec_to_R(rv), p)
    T_copy = T.copy()
    np.testing.assert_allclose(tf.ur_pose_to_T(tf.T_to_ur_pose(T)), T, atol=1e-12)
    np.testing.assert_allclose(tf.quat_to_R(tf.R_to_quat(T[:3, :3])), T[:3, :3], atol=1e-12)
    np.testing.assert_allclose(tf.inv_T(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(pose_from_proto(pose_to_proto(T)), T, atol=1e-12)
    np.testing.assert_array_equal(T, T_copy)  # inputs never modified
    assert np.linalg.norm(tf.T_to_ur_pose(T)[3:]) <= np.pi + 1e-12


def test_transform_points_matches_homogeneous_product() -> None:
    rng = np.random.default_rng(1)
    T = tf.make_T(tf.rotvec_to_R(rng.normal(size=3)), rng.normal(size=3))
    pts = rng.normal(size=(50, 3))
    homo = (T @ np.c_[pts, np.ones(50)].T).T[:, :3]
    np.testing.assert_allclose(tf.transform_points(T, pts), homo, atol=1e-12)
    assert tf.transform_points(T, pts.astype(np.float32)).dtype == np.float32


def test_cloud_validation() -> None:
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    msg = cloud_to_proto(pts, "base", 2.0)
    np.testing.assert_array_equal(cloud_from_proto(msg, expected_frame="base"), pts)
    with pytest.raises(InvalidArgument, match="must be in frame 'camera'"):
        cloud_from_proto(msg, expected_frame="camera")
    bad = common_pb2.PointCloud(count=11, xyz=msg.xyz)
    with pytest.raises(InvalidArgument, match="needs 132 bytes"):
        cloud_from_proto(bad)
    with pytest.raises(InvalidArgument, match="at least 1"):
        cloud_from_proto(common_pb2.PointCloud())
    nan = pts.copy()
    nan[3, 1] = np.nan
    with pytest.raises(InvalidArgument, match="NaN"):
        cloud_from_proto(cloud_to_proto(nan))
    with pytest.raises(ResourceExhausted):
        cloud_from_proto(common_pb2.PointCloud(count=10**7))
    with pytest.raises(InvalidArgument, match=r"shape \(N, 3\)"):
        cloud_to_proto(np.zeros((4, 2)))


def test_pose_and_joint_validation() -> None:
    with pytest.raises(InvalidArgument, match="unit quaternion"):
        pose_from_proto(common_pb2.Pose())  # unset orientation is not a pose
    with pytest.raises(InvalidArgument, match="6 values"):
        joints_from_proto(joints_to_proto([0.0] * 5))
    with pytest.raises(InvalidArgument, match="NaN"):
        joints_from_proto(joints_to_proto([0, 0, float("nan"), 0, 0, 0]))
    np.testing.assert_array_equal(joints_from_proto(joints_to_proto(np.arange(6.0))), np.arange(6.0))


def test_images_round_trip_and_reject_bad_sizes() -> None:
    depth = np.linspace(0, 2, 12, dtype=np.float32).reshape(3, 4)
    np.testing.assert_array_equal(image_from_proto(image_to_proto(depth, "32FC1")), depth)
    rgb = np.zeros((3, 4, 3), np.uint8)
    assert image_from_proto(image_to_proto(rgb, "rgb8")).shape == (3, 4, 3)
    msg = image_to_proto(depth, "32FC1")
    msg.width = 5
    with pytest.raises(InvalidArgument, match="needs 60 bytes"):
        image_from_proto(msg)
    with pytest.raises(InvalidArgument, match="unknown image encoding"):
        image_to_proto(depth, "bgr16")


def test_pose_with_huge_quaternion_is_rejected_not_crashing() -> None:
    msg = common_pb2.Pose(orientation=common_pb2.Quaternion(w=1e308))
    with pytest.raises(InvalidArgument, match="unit quaternion"):
        pose_from_proto(msg)


@pytest.mark.parametrize("deg", [0.0, 20.0, -43.0, 90.0, -135.0, 179.0])
def test_angle_xy_is_the_signed_turn_about_z(deg: float) -> None:
    """Closed form: v = rot_z(deg) u (any length, any z) -> angle_xy(u, v) = deg."""
    u = np.array([0.8, -0.6, 0.3]) * 2.5
    v = tf.rot_z(np.radians(deg)) @ u * 0.4 + np.array([0.0, 0.0, 1.0])
    assert tf.angle_xy(u, v) == pytest.approx(np.radians(deg), abs=1e-12)
    assert tf.angle_xy(v, u) == pytest.approx(-np.radians(deg), abs=1e-12)
