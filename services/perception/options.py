"""Options of the perception service: the ``[services.perception.options]`` table.

Parsed strictly by the chassis (unknown keys and wrong types are refused). Every
default works for the simulated cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eyegrasp.errors import ConfigError
from services.perception.detectors.base import DETECTORS
from services.perception.pipeline import SAMPLERS, ChopBox, CloudParams

SOURCES = ("sim", "fake", "recorded", "realsense")


@dataclass(frozen=True)
class PerceptionOptions:
    # Frame source: "" = the service's backend name (sim | fake | recorded | realsense).
    source: str = ""
    # Detector: learned (the shipped CenterNet-style network, onnxruntime) | geometric
    # (no weights: table plane + regions on the pixel grid) | ground_truth (the sim's
    # segmentation: ORACLE perception, an ablation) | onnx (a YOLO file).
    detector: str = "ground_truth"
    # Sim camera name and image size (0 = the camera's default, 640 x 480).
    camera: str = "wrist"
    width: int = 0
    height: int = 0
    # Cloud pipeline (paper section 3.3).
    num_points: int = 3000
    sampler: str = "random"            # random | farthest
    min_points: int = 200              # fewer points after crop + outlier removal: refused
    margin_px: int = 8                 # box grown by this many pixels on each side
    # Also restrict to the detector's mask when it has one (the ground-truth detector's
    # segmentation, the geometric detector's region; the learned detector gives boxes
    # only, so its clouds are the same either way). Without the mask the box of a half
    # hidden object holds its occluder's surface too, and stage 5b keeps the largest
    # surface: in 7 of the 300 two-finger oracle clutter scenes that was the top of the
    # neighbour in front, and the grasp was refused as not on the object (docs/perception.md).
    use_mask: bool = True
    isolate: bool = True               # keep the object's own surface (pipeline stage 5b)
    isolate_link: float = 0.01         # m: pixel neighbours closer than this are one surface
    depth_min: float = 0.05            # m
    depth_max: float = 2.0             # m
    # Chop box (workspace crop) in the base frame, m. With chop_from_scene and the sim
    # source, the box is the scene's workspace with z from table height + clearance.
    chop_min: list[float] = field(default_factory=lambda: [-1.0, -1.0, 0.005])
    chop_max: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    chop_from_scene: bool = True
    table_clearance: float = 0.005     # m above the table top
    # Statistical outlier filter (Figure 6): "organized" (pixel-grid neighbours, fast) or
    # "open3d" (remove_statistical_outlier, k-NN in 3-D).
    outlier_method: str = "organized"
    outlier_neighbors: int = 20        # open3d nb_neighbors (0 = off)
    outlier_radius_px: int = 1         # organized neighbourhood radius in pixels (0 = off)
    outlier_std_ratio: float = 2.0
    # T_flange_camera override (4 x 4 rows); empty = eyegrasp.hands default / sim scene.
    T_flange_camera: list[list[float]] = field(default_factory=list)
    # recorded source
    recorded_path: str = ""
    recorded_loop: bool = True
    # realsense source: serial ("" = first device) or a .bag file to replay.
    realsense_serial: str = ""
    realsense_bag: str = ""
    # detectors
    min_score: float = 0.25
    onnx_model: str = ""
    onnx_input_size: int = 640
    onnx_nms: float = 0.45
    # learned detector: model file ("" = models/detector/detector.onnx), onnxruntime
    # intra-op threads, class-agnostic NMS IoU
    learned_model: str = ""
    learned_threads: int = 1
    learned_nms: float = 0.6
    # geometric detector thresholds ([services.perception.options.geometric]; keys of
    # detectors.geometric.GeometricParams, shape rules under .rules = ShapeRules)
    geometric: dict[str, Any] = field(default_factory=dict)
    # fake source (synthetic analytic frames)
    fake_seed: int = 0
    fake_objects: int = 1
    # streams
    publish: bool = True               # ObjectCloud on eyegrasp/<cell>/perception/cloud/...
    ros2_key: str = ""                 # also sensor_msgs/PointCloud2 (CDR) on this key ("" = off)
    # Full-frame coloured cloud (base frame, every stride-th pixel) on
    # eyegrasp/<cell>/perception/frame_cloud/latest, latest wins (DROP).
    publish_frame_cloud: bool = False
    frame_cloud_stride: int = 2
    cache_size: int = 64               # clouds kept for GetCloud
    timeout_s: float = 5.0             # deadline of calls to the sim

    def __post_init__(self) -> None:
        if self.source and self.source not in SOURCES:
            raise ConfigError(f"source must be one of {SOURCES}, got {self.source!r}")
        if self.detector not in DETECTORS:
            raise ConfigError(f"detector must be one of {DETECTORS}, got {self.detector!r}")
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if len(self.chop_min) != 3 or len(self.chop_max) != 3:
            raise ConfigError("chop_min and chop_max need 3 values (x, y, z in m)")
        if self.T_flange_camera:
            T = np.asarray(self.T_flange_camera, dtype=float)
            if T.shape != (4, 4):
                raise ConfigError(f"T_flange_camera must be 4 rows of 4, got shape {T.shape}")
        if not 1 <= self.frame_cloud_stride <= 16:
            raise ConfigError("frame_cloud_stride must be 1..16")
        if self.cache_size < 1:
            raise ConfigError("cache_size must be >= 1")
        if self.timeout_s <= 0:
            raise ConfigError("timeout_s must be > 0")
        self.cloud_params()  # validates the pipeline values
        self.geometric_params()
        if self.learned_threads < 1:
            raise ConfigError(f"learned_threads must be >= 1, got {self.learned_threads}")
        if not 0 < self.learned_nms <= 1:
            raise ConfigError(f"learned_nms must be in (0, 1], got {self.learned_nms}")
        if not 0 <= self.min_score <= 1:
            raise ConfigError(f"min_score must be in [0, 1], got {self.min_score}")

    def geometric_params(self) -> Any:
        """:class:`GeometricParams` of the ``geometric`` table, parsed strictly."""
        from eyegrasp.config import parse_options
        from eyegrasp.errors import InvalidArgument
        from services.perception.detectors.geometric import GeometricParams, ShapeRules

        tbl = dict(self.geometric)
        rules = tbl.pop("rules", {})
        if not isinstance(rules, dict):
            raise ConfigError("options.geometric.rules must be a table")
        try:
            r = parse_options(ShapeRules, rules, where="options.geometric.rules")
            g = parse_options(GeometricParams, tbl, where="options.geometric")
            from dataclasses import replace

            # the detector-wide min_score applies unless the table sets its own
            return replace(g, rules=r,
                           min_score=g.min_score if "min_score" in tbl else self.min_score)
        except InvalidArgument as e:
            raise ConfigError(f"options.geometric: {e}") from e

    def chop_box(self) -> ChopBox:
        return ChopBox(tuple(self.chop_min), tuple(self.chop_max))  # type: ignore[arg-type]

    def cloud_params(self, chop: ChopBox | None = None) -> CloudParams:
        try:
            return CloudParams(
                num_points=self.num_points, margin_px=self.margin_px, depth_min=self.depth_min,
                depth_max=self.depth_max, chop=chop or self.chop_box(),
                outlier_method=self.outlier_method,
                outlier_neighbors=self.outlier_neighbors,
                outlier_radius_px=self.outlier_radius_px,
                outlier_std_ratio=self.outlier_std_ratio, sampler=self.sampler,
                min_points=self.min_points, use_mask=self.use_mask, isolate=self.isolate,
                isolate_link=self.isolate_link)
        except ValueError as e:
            raise ConfigError(str(e)) from e

    def flange_camera(self) -> np.ndarray | None:
        if not self.T_flange_camera:
            return None
        from services.perception.frame import check_transform

        return check_transform(np.asarray(self.T_flange_camera, float), "T_flange_camera")
