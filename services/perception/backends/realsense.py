"""Intel RealSense D435 source through ``pyrealsense2`` (optional extra ``realsense``).

Live from a device (first one, or by serial) or replaying a ``.bag`` recording
(``rs.config.enable_device_from_file(path, repeat_playback=False)``, no camera
needed). Depth is aligned to colour with ``rs.align(rs.stream.color)``, so depth and
colour share the colour intrinsics; depth units are the device's depth scale
(0.001 m on the D435). The joint state at capture comes from the arm service
(``joints_fn``), and ``T_base_camera = fk(q) @ T_flange_camera``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from eyegrasp.errors import InvalidArgument, Unavailable
from services.perception.frame import Frame, Intrinsics
from services.perception.pipeline import ChopBox


def import_rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise Unavailable(
            "the realsense source needs pyrealsense2, which is not installed: "
            "pip install 'eyegrasp[realsense]' (Linux x86_64 wheels on PyPI)") from None
    return rs


class RealSenseSource:
    def __init__(self, serial: str = "", bag: str = "", width: int = 640, height: int = 480,
                 fps: int = 30, T_flange_camera: np.ndarray | None = None,
                 joints_fn: Callable[[], np.ndarray] | None = None,
                 timeout_ms: int = 2000) -> None:
        rs = import_rs()
        self.rs = rs
        self.T_flange_camera = T_flange_camera
        self.joints_fn = joints_fn
        self.timeout_ms = timeout_ms
        self.pipeline = rs.pipeline()
        cfg = rs.config()
        if bag:
            if not Path(bag).is_file():
                raise InvalidArgument(f"RealSense recording {bag} does not exist")
            rs.config.enable_device_from_file(cfg, bag, repeat_playback=False)
            self.name = f"realsense:{bag}"
        else:
            if serial:
                cfg.enable_device(serial)
            cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
            cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
            self.name = f"realsense:{serial or 'first'}"
        try:
            profile = self.pipeline.start(cfg)
        except RuntimeError as e:
            raise Unavailable(f"cannot start the RealSense pipeline ({self.name}): {e}") from e
        dev = profile.get_device()
        if bag:
            dev.as_playback().set_real_time(False)
        self.depth_scale = float(dev.first_depth_sensor().get_depth_scale())
        self.align = rs.align(rs.stream.color)
        self._seq = 0

    def intrinsics_of(self, color_frame: Any) -> Intrinsics:
        i = color_frame.profile.as_video_stream_profile().intrinsics
        coeffs = tuple(float(c) for c in i.coeffs)
        if i.model != self.rs.distortion.brown_conrady and any(coeffs):
            # D435 colour reports inverse Brown-Conrady, normally with zero coefficients
            coeffs = ()
        return Intrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy), float(i.ppx),
                          float(i.ppy), coeffs if any(coeffs) else ())

    def grab(self) -> Frame:
        try:
            frames = self.pipeline.wait_for_frames(self.timeout_ms)
        except RuntimeError as e:
            raise Unavailable(f"{self.name}: no frames within {self.timeout_ms} ms ({e})") from e
        aligned = self.align.process(frames)
        d, c = aligned.get_depth_frame(), aligned.get_color_frame()
        if not d or not c:
            raise Unavailable(f"{self.name}: incomplete frame set (depth or colour missing)")
        depth = np.asanyarray(d.get_data()).astype(np.float32) * np.float32(self.depth_scale)
        rgb = np.asanyarray(c.get_data())
        if c.profile.format() == self.rs.format.bgr8:
            rgb = rgb[..., ::-1]
        q = None if self.joints_fn is None else np.asarray(self.joints_fn(), float)
        T = None
        if q is not None and self.T_flange_camera is not None:
            from eyegrasp.kinematics import fk

            T = fk(q) @ self.T_flange_camera
        self._seq += 1
        return Frame(rgb=np.ascontiguousarray(rgb, dtype=np.uint8), depth=depth,
                     intrinsics=self.intrinsics_of(c), stamp=float(c.get_timestamp()) / 1e3,
                     joints=q, T_base_camera=T, source=self.name, seq=self._seq)

    def workspace(self) -> ChopBox | None:
        return None

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass
