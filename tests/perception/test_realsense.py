"""RealSense source: a clear error without pyrealsense2, and its frame conversion
against a stand-in module that mimics the pyrealsense2 calls the source makes (no
camera exists on any of our machines; the stand-in checks the calls, not the USB)."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pytest

from eyegrasp.errors import InvalidArgument, Unavailable
from eyegrasp.kinematics import fk


def test_missing_package_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails
    from services.perception.backends.realsense import RealSenseSource

    with pytest.raises(Unavailable, match="pip install 'eyegrasp\\[realsense\\]'"):
        RealSenseSource()


def _fake_rs(depth_units: np.ndarray, rgb: np.ndarray, fmt: str = "rgb8") -> types.ModuleType:
    rs = types.ModuleType("pyrealsense2")
    rs.calls = []  # type: ignore[attr-defined]
    rs.stream = types.SimpleNamespace(depth="depth", color="color")
    rs.format = types.SimpleNamespace(z16="z16", rgb8="rgb8", bgr8="bgr8")
    rs.distortion = types.SimpleNamespace(brown_conrady="bc", inverse_brown_conrady="ibc")
    H, W = depth_units.shape

    class Intr:
        width, height, fx, fy, ppx, ppy = W, H, 612.0, 611.0, 314.5, 238.5
        model, coeffs = "ibc", [0.0] * 5

    class Profile:
        def as_video_stream_profile(self):  # type: ignore[no-untyped-def]
            return types.SimpleNamespace(intrinsics=Intr())

        def format(self) -> str:
            return fmt

    class VF:
        def __init__(self, data: np.ndarray) -> None:
            self.data, self.profile = data, Profile()

        def get_data(self) -> np.ndarray:
            return self.data

        def get_timestamp(self) -> float:
            return 1234.5

        def __bool__(self) -> bool:
            return True

    class Frames:
        def get_depth_frame(self) -> VF:
            return VF(depth_units)

        def get_color_frame(self) -> VF:
            return VF(rgb)

    class config:  # mirrors pyrealsense2
        def enable_stream(self, *a) -> None:  # type: ignore[no-untyped-def]
            rs.calls.append(("enable_stream", a))  # type: ignore[attr-defined]

        def enable_device(self, serial: str) -> None:
            rs.calls.append(("enable_device", serial))  # type: ignore[attr-defined]

        @staticmethod
        def enable_device_from_file(cfg, path, repeat_playback=True) -> None:  # type: ignore[no-untyped-def]
            rs.calls.append(("from_file", path, repeat_playback))  # type: ignore[attr-defined]

    class Device:
        def first_depth_sensor(self):  # type: ignore[no-untyped-def]
            return types.SimpleNamespace(get_depth_scale=lambda: 0.001)

        def as_playback(self):  # type: ignore[no-untyped-def]
            return types.SimpleNamespace(set_real_time=lambda v: rs.calls.append(("rt", v)))  # type: ignore[attr-defined]

    class pipeline:
        def start(self, cfg):  # type: ignore[no-untyped-def]
            return types.SimpleNamespace(get_device=Device)

        def wait_for_frames(self, timeout_ms: int) -> Frames:
            return Frames()

        def stop(self) -> None:
            rs.calls.append(("stop",))  # type: ignore[attr-defined]

    class align:
        def __init__(self, to: str) -> None:
            rs.calls.append(("align", to))  # type: ignore[attr-defined]

        def process(self, frames: Frames) -> Frames:
            return frames

    rs.config, rs.pipeline, rs.align = config, pipeline, align
    return rs


@pytest.mark.parametrize("fmt", ["rgb8", "bgr8"])
def test_frame_conversion(monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    units = np.full((48, 64), 750, np.uint16)
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 200
    rs = _fake_rs(units, rgb if fmt == "rgb8" else rgb[..., ::-1].copy(), fmt)
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    from services.perception.backends.realsense import RealSenseSource

    q = np.array([0.1, -1.2, 1.3, -1.6, -1.57, 0.2])
    T_fc = np.eye(4)
    T_fc[:3, 3] = [0, -0.08, 0.03]
    src = RealSenseSource(serial="123", width=64, height=48, T_flange_camera=T_fc,
                          joints_fn=lambda: q)
    f = src.grab().validate()
    np.testing.assert_allclose(f.depth, 0.75, atol=1e-6)
    assert f.rgb[0, 0, 0] == 200 and f.rgb[0, 0, 2] == 0
    assert (f.intrinsics.fx, f.intrinsics.cx, f.intrinsics.distortion) == (612.0, 314.5, ())
    np.testing.assert_allclose(f.T_base_camera, fk(q) @ T_fc, atol=1e-12)
    assert f.stamp == pytest.approx(1.2345)
    assert ("enable_device", "123") in rs.calls and ("align", "color") in rs.calls
    src.close()
    assert ("stop",) in rs.calls


def test_bag_replay(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    rs = _fake_rs(np.ones((4, 4), np.uint16), np.zeros((4, 4, 3), np.uint8))
    monkeypatch.setitem(sys.modules, "pyrealsense2", rs)
    from services.perception.backends.realsense import RealSenseSource

    with pytest.raises(InvalidArgument, match="does not exist"):
        RealSenseSource(bag=str(tmp_path / "none.bag"))
    bag = tmp_path / "rec.bag"
    bag.write_bytes(b"")
    RealSenseSource(bag=str(bag))
    assert ("from_file", str(bag), False) in rs.calls and ("rt", False) in rs.calls
