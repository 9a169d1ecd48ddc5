"""The RGB-D frame every source produces and every later stage consumes.

Pure data and validation: no gRPC, no proto. A :class:`Frame` holds everything
needed to lift depth pixels into the robot base frame (paper section 3.3):
colour, metric z-depth, pinhole intrinsics with OpenCV distortion, the
acquisition stamp, the arm joint state at capture (the camera rides on the arm)
and ``T_base_camera`` (``T_base_flange(q) @ T_flange_camera``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eyegrasp.errors import FailedPrecondition, InvalidArgument

#: Object classes of the paper plus everything else (mirrors common.proto ObjectClass).
CLASSES = ("bottle", "bowl", "ball", "other")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (OpenCV convention, pixels) and distortion k1 k2 p1 p2 k3."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy, *self.distortion)
        if self.width <= 0 or self.height <= 0:
            raise InvalidArgument(
                f"unknown camera: image size {self.width}x{self.height} must be positive")
        if not all(np.isfinite(v) for v in vals):
            raise InvalidArgument(f"unknown camera: intrinsics must be finite, got {vals}")
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidArgument(
                f"unknown camera: focal lengths must be > 0, got fx={self.fx} fy={self.fy}")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            raise InvalidArgument(
                "distortion must have 0, 4, 5, 8, 12 or 14 OpenCV coefficients, "
                f"got {len(self.distortion)}")

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.distortion)

    def to_dict(self) -> dict[str, object]:
        d = dataclasses.asdict(self)
        d["distortion"] = list(self.distortion)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> Intrinsics:
        need = ("width", "height", "fx", "fy", "cx", "cy")
        missing = [k for k in need if k not in d]
        if missing:
            raise InvalidArgument(f"intrinsics lack {missing} (need {list(need)})")
        dist: Any = d.get("distortion", ()) or ()
        v: Any = d
        try:
            return cls(int(v["width"]), int(v["height"]), float(v["fx"]), float(v["fy"]),
                       float(v["cx"]), float(v["cy"]), tuple(float(x) for x in dist))
        except (TypeError, ValueError) as e:
            raise InvalidArgument(f"intrinsics have a non-numeric value: {e}") from e


@dataclass(frozen=True)
class SegLabel:
    """What a segmentation id stands for (sim ground truth)."""

    name: str
    object_class: str
    catalogue: str = ""


@dataclass
class Frame:
    """One RGB-D frame of the wrist camera.

    ``depth`` is metric z-depth along the optical axis in metres, 0 (or NaN) = no
    return; depth is aligned to colour, so both share ``intrinsics``.
    """

    rgb: np.ndarray                      # (H, W, 3) uint8
    depth: np.ndarray                    # (H, W) float32, m
    intrinsics: Intrinsics
    stamp: float = 0.0
    joints: np.ndarray | None = None     # (6,) rad, UR order
    T_base_camera: np.ndarray | None = None   # (4, 4)
    segmentation: np.ndarray | None = None    # (H, W) int32, 0 = background
    seg_labels: dict[int, SegLabel] = field(default_factory=dict)
    source: str = ""
    seq: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.depth.shape[0]), int(self.depth.shape[1])

    def validate(self) -> Frame:
        """Check shapes, types and content; raise with the reason. Returns self."""
        d = self.depth
        if not isinstance(d, np.ndarray) or d.ndim != 2:
            raise InvalidArgument(f"depth must be an (H, W) array, got {getattr(d, 'shape', d)}")
        H, W = d.shape
        if (W, H) != (self.intrinsics.width, self.intrinsics.height):
            raise InvalidArgument(
                f"depth is {W}x{H} but the intrinsics are for "
                f"{self.intrinsics.width}x{self.intrinsics.height}")
        if d.dtype != np.float32:
            raise InvalidArgument(f"depth must be float32 metres, got {d.dtype}")
        if self.rgb.shape != (H, W, 3) or self.rgb.dtype != np.uint8:
            raise InvalidArgument(
                f"rgb must be ({H}, {W}, 3) uint8 to match depth, got "
                f"{self.rgb.shape} {self.rgb.dtype}")
        if self.segmentation is not None and self.segmentation.shape != (H, W):
            raise InvalidArgument(
                f"segmentation must be ({H}, {W}), got {self.segmentation.shape}")
        if self.joints is not None:
            q = np.asarray(self.joints, dtype=float)
            if q.shape != (6,) or not np.all(np.isfinite(q)):
                raise InvalidArgument(f"joints must be 6 finite values, got {self.joints!r}")
        if self.T_base_camera is not None:
            check_transform(self.T_base_camera, "T_base_camera")
        # 0, NaN, negative and infinite depth are "no return" pixels; the pipeline skips
        # them. A frame without a single valid pixel is refused.
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(d) & (d > 0)
        if not valid.any():
            what = "NaN" if np.isnan(d).all() else "zero/invalid"
            raise FailedPrecondition(
                f"bad frame from {self.source or 'source'}: depth is all {what} "
                "(camera covered, too close, or not streaming)")
        return self


def check_transform(T: np.ndarray, name: str, tol: float = 1e-6) -> np.ndarray:
    """Return ``T`` as a float 4x4 rigid transform, or raise InvalidArgument."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidArgument(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if (not np.allclose(R @ R.T, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1) > tol
            or not np.allclose(T[3], [0, 0, 0, 1], atol=tol)):
        raise InvalidArgument(f"{name} is not a rigid transform (rotation not orthonormal)")
    return T
