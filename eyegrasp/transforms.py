"""Rigid transforms named by frames: ``T_a_b`` is the pose of frame b in frame a.

All functions are pure: they never modify their inputs and return new arrays.
Quaternions are (w, x, y, z), Hamilton convention. UR tool poses are
``p[x, y, z, rx, ry, rz]`` with an axis-angle rotation vector (rad).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def make_T(R: ArrayLike | None = None, p: ArrayLike | None = None) -> F64:
    """Homogeneous 4x4 transform from a rotation matrix and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=float)
    if p is not None:
        T[:3, 3] = np.asarray(p, dtype=float).reshape(3)
    return T


def inv_T(T: ArrayLike) -> F64:
    """Inverse of a rigid transform (uses R^T, not a general matrix inverse)."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def rot_x(a: float) -> F64:
    """Rotation matrix of angle ``a`` (rad) about the x axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> F64:
    """Rotation matrix of angle ``a`` (rad) about the y axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> F64:
    """Rotation matrix of angle ``a`` (rad) about the z axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_to_R(q: ArrayLike) -> F64:
    """Rotation matrix of a quaternion (w, x, y, z); the quaternion is normalised."""
    w, x, y, z = np.asarray(q, dtype=float).reshape(4)
    n = w * w + x * x + y * y + z * z
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion must be finite and non-zero, got {q!r}")
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
        ]
    )


def R_to_quat(R: ArrayLike) -> F64:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q_unit: F64 = q / np.linalg.norm(q)
    return -q_unit if q_unit[0] < 0 else q_unit


def rotvec_to_R(v: ArrayLike) -> F64:
    """Rodrigues: rotation matrix of an axis-angle vector (rad)."""
    v = np.asarray(v, dtype=float).reshape(3)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        K0 = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R0: F64 = np.eye(3) + K0  # first order; the error is O(|v|^2) < 1e-24
        return R0
    k = v / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R: F64 = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)
    return R


def R_to_rotvec(R: ArrayLike) -> F64:
    """Axis-angle vector (rad, angle in [0, pi]) of a rotation matrix."""
    q = R_to_quat(R)
    w = float(np.clip(q[0], -1.0, 1.0))
    xyz = q[1:]
    s = float(np.linalg.norm(xyz))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, w)
    out: F64 = xyz / s * angle
    return out


def ur_pose_to_T(p: ArrayLike) -> F64:
    """4x4 transform of a UR pose ``p[x, y, z, rx, ry, rz]``."""
    p = np.asarray(p, dtype=float).reshape(6)
    return make_T(rotvec_to_R(p[3:]), p[:3])


def T_to_ur_pose(T: ArrayLike) -> F64:
    """UR pose ``[x, y, z, rx, ry, rz]`` of a 4x4 transform."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], R_to_rotvec(T[:3, :3])])


def transform_points(T_a_b: ArrayLike, pts_b: ArrayLike) -> NDArray[np.floating]:
    """Points (N, 3) given in frame b, expressed in frame a. Keeps float32 input float32."""
    pts = np.asarray(pts_b)
    T = np.asarray(T_a_b, dtype=pts.dtype if pts.dtype == np.float32 else float)
    out: NDArray[np.floating] = pts @ T[:3, :3].T + T[:3, 3]
    return out


def angle_xy(u: ArrayLike, v: ArrayLike) -> float:
    """Signed angle (rad, in (-pi, pi], counter-clockwise seen from +z) from the xy part
    of ``u`` to the xy part of ``v``."""
    a = np.asarray(u, dtype=float)
    b = np.asarray(v, dtype=float)
    return math.atan2(float(a[0] * b[1] - a[1] * b[0]), float(a[0] * b[0] + a[1] * b[1]))


def angle_between(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Geodesic angle (rad) between two rotation matrices."""
    Rd = np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float)
    c = (np.trace(Rd) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def log_R(R: ArrayLike) -> F64:
    """Rotation vector (axis * angle, angle in [0, pi]) of a rotation matrix, from the
    trace (angle = acos((tr R - 1) / 2)) and, at a half turn, the symmetric part."""
    Ra = np.asarray(R, dtype=float)
    c = np.clip((np.trace(Ra) - 1) / 2, -1.0, 1.0)
    th = math.acos(c)
    if th < 1e-9:
        return np.zeros(3)
    if th > math.pi - 1e-6:
        A = (Ra + np.eye(3)) / 2
        axis = A[:, int(np.argmax(np.diag(A)))]
        half_turn: F64 = axis / np.linalg.norm(axis) * th
        return half_turn
    v = np.array([Ra[2, 1] - Ra[1, 2], Ra[0, 2] - Ra[2, 0], Ra[1, 0] - Ra[0, 1]])
    out: F64 = v * th / (2 * math.sin(th))
    return out


def slerp_R(R0: ArrayLike, R1: ArrayLike, w: ArrayLike) -> F64:
    """Rotations on the shortest geodesic from R0 (w = 0) to R1 (w = 1), (n, 3, 3):
    ``R0 exp(w log(R0^T R1))``, the exponential by Rodrigues' formula."""
    R0a = np.asarray(R0, dtype=float)
    rv = log_R(R0a.T @ np.asarray(R1, dtype=float))
    out = np.empty((np.size(w), 3, 3))
    for i, wi in enumerate(np.asarray(w, dtype=float).reshape(-1)):
        rvi = rv * wi
        th = float(np.linalg.norm(rvi))
        if th < 1e-12:
            out[i] = R0a @ np.eye(3)
            continue
        k = rvi / th
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        out[i] = R0a @ (np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K)
    return out


def look_at(eye: ArrayLike, target: ArrayLike) -> F64:
    """``T_base_camera`` of an OpenCV camera (z forward, y down) at ``eye`` looking at
    ``target`` (base frame, z up), its image x axis horizontal with x[1] >= 0."""
    eye_a = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye_a
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x = x / np.linalg.norm(x)
    x = -x if x[1] < 0 else x
    y = np.cross(z, x)
    if y[2] > 0:  # image down must point down in the world
        x, y = -x, -y
    return make_T(np.column_stack([x, y, z]), eye_a)
