"""Second looks: observe poses that see the scene from another side.

In clutter an object can be hidden behind its neighbours from the one observe pose (a
ball behind a bowl: "no ball detected"), where a robotics engineer would move the
wrist camera and look again. :func:`look_again_poses` turns the observe pose's camera
about the vertical line through the point where its optical axis meets the table, by
each of the given angles: the camera keeps its height, its distance and its 45 deg
look down (paper, Figure 24) and sees the same table point from another azimuth. Each
camera pose becomes a joint target by IK closest to the observe pose (the same arm
configuration); a pose the arm cannot reach there is left out.

The camera is the nominal one on the flange (``eyegrasp.hands.T_FLANGE_CAMERA_DEFAULT``);
a calibrated camera a few mm or deg off it changes only where the view is taken from,
not the clouds, which perception builds with its own calibration from the joints of
each frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from eyegrasp import hands, kinematics
from eyegrasp.errors import InvalidArgument
from eyegrasp.transforms import rot_z

#: Largest joint change from the observe pose to a second look, rad: a pose further off
#: would swing the arm through the workspace.
MAX_JOINT_CHANGE = 1.2


def _camera(q: np.ndarray, T_flange_camera: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(T_base_camera at ``q``, T_flange_camera): the nominal camera when None."""
    T_fc = hands.T_FLANGE_CAMERA_DEFAULT if T_flange_camera is None else np.asarray(T_flange_camera)
    return kinematics.fk(q) @ T_fc, T_fc


def _aim(T_c: np.ndarray, table_height: float) -> np.ndarray:
    eye, axis = T_c[:3, 3], T_c[:3, 2]
    if not axis[2] < -1e-3:
        raise InvalidArgument("the observe pose's camera does not look down at the table")
    return np.asarray(eye + (table_height - eye[2]) / axis[2] * axis, dtype=float)


def aim_point(q_observe: np.ndarray, table_height: float = 0.0,
              T_flange_camera: np.ndarray | None = None) -> np.ndarray:
    """Where the camera's optical axis at ``q_observe`` meets the table plane, base frame."""
    return _aim(_camera(q_observe, T_flange_camera)[0], table_height)


def look_again_poses(q_observe: Sequence[float], degrees: Sequence[float], *,
                     table_height: float = 0.0,
                     T_flange_camera: np.ndarray | None = None) -> list[np.ndarray]:
    """Joint targets of the observe pose's camera turned about the vertical line through
    its aim point (:func:`aim_point`) by each of ``degrees`` (counter-clockwise seen from
    above), in that order; unreachable ones, and ones more than
    :data:`MAX_JOINT_CHANGE` from the observe pose, are left out."""
    q0 = np.asarray(q_observe, dtype=float)
    T_c, T_fc = _camera(q0, T_flange_camera)
    aim = _aim(T_c, table_height)
    X_inv = np.linalg.inv(T_fc)
    out: list[np.ndarray] = []
    for deg in degrees:
        M = np.eye(4)
        M[:3, :3] = rot_z(np.radians(float(deg)))
        M[:3, 3] = aim - M[:3, :3] @ aim
        try:
            q = kinematics.ik_closest(M @ T_c @ X_inv, q0)
        except kinematics.Unreachable:
            continue
        if np.abs(q - q0).max() <= MAX_JOINT_CHANGE:
            out.append(q)
    return out
