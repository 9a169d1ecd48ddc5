"""Second looks (orchestrator/views.py): the camera turned about the point it looks at.

Checked against the closed form: each look-again pose's camera (forward kinematics and
the nominal flange camera) is at the observe camera's height, its optical axis meets the
table at the observe camera's aim point, and its horizontal direction is the observe
camera's turned by the asked angle; its elevation (the 45 deg look down) is kept.
"""

from __future__ import annotations

import numpy as np
import pytest
from orch_scripted import poses

from eyegrasp import hands, kinematics
from eyegrasp.errors import InvalidArgument
from orchestrator.options import OBSERVE_Q
from orchestrator.views import MAX_JOINT_CHANGE, aim_point, look_again_poses

# the sim's observe pose (SceneInfo.observe_q) and the one of cells without a simulator
SIM_OBSERVE = np.array([0.73986784, -1.67464457, 1.48768297, -1.08645996, -2.49820785, 0.36580445])


def _camera(q: np.ndarray) -> np.ndarray:
    return kinematics.fk(q) @ hands.T_FLANGE_CAMERA_DEFAULT


@pytest.mark.parametrize("q_obs", [SIM_OBSERVE, np.array(OBSERVE_Q), poses().observe],
                         ids=["sim", "options", "scripted"])
@pytest.mark.parametrize("deg", [25.0, -25.0, 15.0])
def test_a_look_again_pose_sees_the_same_table_point_from_another_azimuth(q_obs, deg) -> None:
    (q,) = look_again_poses(q_obs, [deg])
    c0, c1 = _camera(q_obs), _camera(q)
    assert c1[2, 3] == pytest.approx(c0[2, 3], abs=1e-6)  # the same height
    np.testing.assert_allclose(aim_point(q), aim_point(q_obs), atol=1e-6)
    a0 = np.arctan2(c0[1, 2], c0[0, 2])
    a1 = np.arctan2(c1[1, 2], c1[0, 2])
    turned = np.degrees((a1 - a0 + np.pi) % (2 * np.pi) - np.pi)
    assert turned == pytest.approx(deg, abs=1e-6)
    assert c1[2, 2] == pytest.approx(c0[2, 2], abs=1e-6)  # the same look down
    # the eye on the circle about the aim point: the same horizontal distance
    aim = aim_point(q_obs)
    assert np.linalg.norm(c1[:2, 3] - aim[:2]) == pytest.approx(np.linalg.norm(c0[:2, 3] - aim[:2]), abs=1e-6)
    assert np.abs(q - q_obs).max() <= MAX_JOINT_CHANGE


def test_the_poses_come_in_the_order_asked_and_far_ones_are_left_out() -> None:
    near = look_again_poses(SIM_OBSERVE, [25.0, -25.0])
    assert len(near) == 2 and not np.allclose(near[0], near[1])
    np.testing.assert_allclose(look_again_poses(SIM_OBSERVE, [-25.0])[0], near[1])
    # turned 180 deg the camera would look back at the robot from the far side of the
    # table: out of reach or a swing of the whole arm, so it is not offered
    assert look_again_poses(SIM_OBSERVE, [180.0]) == []


def test_a_camera_that_does_not_look_down_has_no_aim_point() -> None:
    q_up = SIM_OBSERVE.copy()
    T = _camera(q_up)
    assert T[2, 2] < 0  # the observe camera looks down ...
    q_up[3] += np.pi  # ... turned over by the wrist it looks up
    assert _camera(q_up)[2, 2] > 0
    with pytest.raises(InvalidArgument, match="does not look down"):
        aim_point(q_up)
