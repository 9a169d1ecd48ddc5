"""Output standardisation to the arm's working range (paper section 5.2, Table 2).

"During the training period, the predicted output (joint angles or TCP) was
standardization. The standardization range (Table 2) is set according to the working
range of the arm." The printed text of Table 2 is not available, so the ranges are
derived here from the UR5 (CB3) joint limits and workspace and documented in
docs/predictor.md. Every output ``y_i`` with range ``[lo_i, hi_i]`` is mapped
linearly to ``[-1, 1]``::

    s_i = 2 (y_i - lo_i) / (hi_i - lo_i) - 1,      y_i = lo_i + (s_i + 1) (hi_i - lo_i) / 2

Joint output (rad), from the UR5 joint limits (:mod:`eyegrasp.kinematics`):
base, shoulder, wrist 1-3 ``[-2 pi, 2 pi]``; elbow ``[-pi, pi]``.

TCP output: ``[x, y, z, rx, ry, rz]``; ``x, y`` in ``[-0.85, 0.85]`` m (UR5 reach),
``z`` in ``[-0.20, 1.00]`` m (from below the mounting plane to above the shoulder),
and ``r`` the rotation vector (rad, ``[-pi, pi]``) of ``R_DOWN^T R`` where ``R_DOWN`` is
a tool pointing straight down (``diag(1, -1, -1)``). Expressing the orientation
relative to "pointing down" keeps top-down grasps away from the +-pi wrap of the UR
``p[...]`` rotation vector, so the 6 regression targets are continuous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eyegrasp import kinematics
from eyegrasp.errors import InvalidArgument
from eyegrasp.transforms import R_to_rotvec, rotvec_to_R

OUTPUT_KINDS = ("joints", "tcp")
R_DOWN = np.diag([1.0, -1.0, -1.0])

#: Table 2 (derived): (lo, hi) per output.
JOINT_RANGE = (kinematics.JOINT_LOWER.copy(), kinematics.JOINT_UPPER.copy())
TCP_RANGE = (
    np.array([-0.85, -0.85, -0.20, -np.pi, -np.pi, -np.pi]),
    np.array([0.85, 0.85, 1.00, np.pi, np.pi, np.pi]),
)
#: Narrowest data-fitted range per output (rad for joints; m, rad for the TCP).
MIN_SPAN = {"joints": np.full(6, 0.1), "tcp": np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1])}
OUTPUT_NAMES = {
    "joints": ("base", "shoulder", "elbow", "wrist1", "wrist2", "wrist3"),
    "tcp": ("x", "y", "z", "rx", "ry", "rz"),
}


@dataclass(frozen=True)
class Standardizer:
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=np.float64).copy()
        hi = np.asarray(self.hi, dtype=np.float64).copy()
        if lo.shape != (6,) or hi.shape != (6,) or not np.all(hi > lo):
            raise InvalidArgument("standardisation ranges must be 6 (lo < hi) pairs")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def for_output(cls, output: str) -> Standardizer:
        if output == "joints":
            return cls(*JOINT_RANGE)
        if output == "tcp":
            return cls(*TCP_RANGE)
        raise InvalidArgument(f"output must be one of {OUTPUT_KINDS}, got {output!r}")

    @classmethod
    def from_data(cls, y: np.ndarray, output: str, margin: float = 0.1) -> Standardizer:
        """Ranges fitted to training labels: ``[min - m, max + m]`` per output with
        ``m = margin * (max - min)``, at least ``MIN_SPAN`` wide and clipped to the
        arm's working range (the Table 2 ranges). ``--norm data`` in training."""
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != 6 or len(y) == 0:
            raise InvalidArgument(f"labels must have shape (n, 6), got {y.shape}")
        arm = cls.for_output(output)
        lo, hi = y.min(axis=0), y.max(axis=0)
        mid = (lo + hi) / 2
        half = np.maximum((hi - lo) * (0.5 + margin), MIN_SPAN[output] / 2)
        return cls(np.maximum(mid - half, arm.lo), np.minimum(mid + half, arm.hi))

    def forward(self, y: np.ndarray) -> np.ndarray:
        return 2.0 * (np.asarray(y, dtype=np.float64) - self.lo) / (self.hi - self.lo) - 1.0

    def inverse(self, s: np.ndarray) -> np.ndarray:
        return self.lo + (np.asarray(s, dtype=np.float64) + 1.0) * (self.hi - self.lo) / 2.0

    def to_dict(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Standardizer:
        return cls(np.array(d["lo"]), np.array(d["hi"]))


def tcp_to_vector(T: np.ndarray) -> np.ndarray:
    """``T_base_tcp`` (..., 4, 4) -> ``[x, y, z, r]`` (..., 6) with r = rotvec(R_DOWN^T R)."""
    T = np.asarray(T, dtype=np.float64)
    flat = T.reshape(-1, 4, 4)
    out = np.empty((flat.shape[0], 6))
    for i, Ti in enumerate(flat):
        out[i, :3] = Ti[:3, 3]
        out[i, 3:] = R_to_rotvec(R_DOWN.T @ Ti[:3, :3])
    return out.reshape(*T.shape[:-2], 6)


def vector_to_tcp(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`tcp_to_vector`."""
    v = np.asarray(v, dtype=np.float64)
    flat = v.reshape(-1, 6)
    out = np.zeros((flat.shape[0], 4, 4))
    for i, vi in enumerate(flat):
        out[i, :3, :3] = R_DOWN @ rotvec_to_R(vi[3:])
        out[i, :3, 3] = vi[:3]
        out[i, 3, 3] = 1.0
    return out.reshape(*v.shape[:-1], 4, 4)
