"""hands.py: the mounts are proper rigid transforms and the conventions hold."""

import numpy as np
import pytest

from eyegrasp import hands
from eyegrasp.v1 import common_pb2


@pytest.mark.parametrize("name", ["two_finger", "five_finger"])
def test_tcp_is_rigid_transform(name):
    T = hands.T_FLANGE_TCP[name]
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    with pytest.raises(ValueError):
        T[0, 3] = 1.0  # read-only: the single source of truth cannot be mutated


def test_camera_looks_along_tool_tilted_outward():
    T = hands.T_FLANGE_CAMERA_DEFAULT
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    z = R[:, 2]
    assert np.degrees(np.arccos(z[2])) == pytest.approx(10.0, abs=1e-9)
    assert z[0] < 0 and T[0, 3] < 0  # tilted away from the palm side (+x)


def test_hand_names_roundtrip_and_errors():
    assert hands.hand_name(common_pb2.GRIPPER_KIND_FIVE_FINGER) == "five_finger"
    assert hands.hand_name(common_pb2.GRIPPER_KIND_TWO_FINGER) == "two_finger"
    for k in (common_pb2.GRIPPER_KIND_FIVE_FINGER, common_pb2.GRIPPER_KIND_TWO_FINGER):
        assert hands.hand_kind(hands.hand_name(k)) == k
    with pytest.raises(ValueError, match="unspecified"):
        hands.hand_name(common_pb2.GRIPPER_KIND_UNSPECIFIED)
    with pytest.raises(ValueError):
        hands.hand_kind("three_finger")


def test_two_finger_datasheet_and_intrinsics():
    assert hands.TWO_FINGER.stroke == pytest.approx(0.032)
    assert hands.TWO_FINGER.aperture_max - hands.TWO_FINGER.aperture_min == pytest.approx(0.032)
    K = hands.camera_intrinsics()
    # fy = (H/2)/tan(fovy/2); 640x480 at 42.5 deg -> about 617 px (D435 colour ~611)
    assert K[1, 1] == pytest.approx(240 / np.tan(np.radians(42.5 / 2)))
    assert 600 < K[0, 0] < 630
    assert K[0, 2] == pytest.approx(319.5) and K[1, 2] == pytest.approx(239.5)
