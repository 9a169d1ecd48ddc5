"""Recorded-frame folder format: writer and reader round trip, bad folders, `eyegrasp record`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from eyegrasp.errors import FailedPrecondition, InvalidArgument, Unavailable
from eyegrasp.kinematics import fk
from services.perception import pipeline as pl
from services.perception.recording import RecordedSource, RecordingWriter
from services.perception.synthetic import tabletop_scene


def test_round_trip_png16_and_npy(tmp_path: Path) -> None:
    frame, _ = tabletop_scene(2, 2)
    for fmt, tol in (("png16", 0.0005 + 1e-7), ("npy", 0.0)):
        w = RecordingWriter(tmp_path / fmt, frame.intrinsics, fmt, 0.001)
        w.write(frame)
        w.write(frame)
        src = RecordedSource(tmp_path / fmt, loop=False)
        assert len(src) == 2
        a = src.grab()
        # 16-bit mm quantisation: error <= half a unit
        assert np.abs(a.depth - frame.depth).max() <= tol
        np.testing.assert_array_equal(a.rgb, frame.rgb)           # PNG is lossless
        np.testing.assert_array_equal(a.segmentation, frame.segmentation)
        np.testing.assert_allclose(a.T_base_camera, frame.T_base_camera, atol=1e-15)
        assert a.seg_labels == frame.seg_labels
        src.grab()
        with pytest.raises(Unavailable, match="end of recording"):
            src.grab()


def test_pose_from_joints_and_flange_camera(tmp_path: Path) -> None:
    frame, _ = tabletop_scene(0, 1)
    q = np.array([0.1, -1.2, 1.4, -1.8, -1.57, 0.3])
    T_fc = np.eye(4)
    T_fc[:3, 3] = [0.0, -0.08, 0.03]
    w = RecordingWriter(tmp_path, frame.intrinsics, "npy", T_flange_camera=T_fc)
    frame.joints, frame.T_base_camera = q, None
    w.write(frame)
    got = RecordedSource(tmp_path).grab()
    np.testing.assert_allclose(got.T_base_camera, fk(q) @ T_fc, atol=1e-12)
    np.testing.assert_allclose(got.joints, q)
    # the service option overrides camera.json
    T2 = T_fc.copy()
    T2[0, 3] = 0.01
    got2 = RecordedSource(tmp_path, T_flange_camera=T2).grab()
    np.testing.assert_allclose(got2.T_base_camera, fk(q) @ T2, atol=1e-12)


def test_user_folder_by_hand_jpg_and_no_pose(tmp_path: Path) -> None:
    """A folder written by someone else's tool: JPG colour, 16-bit PNG depth, no json."""
    (tmp_path / "camera.json").write_text(json.dumps(
        {"width": 8, "height": 6, "fx": 5.0, "fy": 5.0, "cx": 3.5, "cy": 2.5,
         "depth_scale": 0.0001}))
    cv2.imwrite(str(tmp_path / "a.color.jpg"), np.full((6, 8, 3), 128, np.uint8))
    cv2.imwrite(str(tmp_path / "a.depth.png"), np.full((6, 8), 5000, np.uint16))
    f = RecordedSource(tmp_path).grab()
    np.testing.assert_allclose(f.depth, 0.5, atol=1e-6)
    assert f.T_base_camera is None
    with pytest.raises(FailedPrecondition, match="unknown camera pose"):
        pl.object_cloud(f, (0, 0, 8, 6), pl.CloudParams(min_points=1))


def test_bad_folders(tmp_path: Path) -> None:
    with pytest.raises(Unavailable):
        RecordedSource(tmp_path / "missing")
    with pytest.raises(InvalidArgument, match="camera.json"):
        RecordedSource(tmp_path)
    (tmp_path / "camera.json").write_text("{not json")
    with pytest.raises(InvalidArgument, match="not valid JSON"):
        RecordedSource(tmp_path)
    (tmp_path / "camera.json").write_text(json.dumps({"width": 8, "height": 6, "fx": 5}))
    with pytest.raises(InvalidArgument, match="lack"):
        RecordedSource(tmp_path)
    (tmp_path / "camera.json").write_text(json.dumps(
        {"width": 8, "height": 6, "fx": 5.0, "fy": 5.0, "cx": 3.5, "cy": 2.5}))
    with pytest.raises(InvalidArgument, match="no frames"):
        RecordedSource(tmp_path)
    cv2.imwrite(str(tmp_path / "a.color.png"), np.zeros((6, 8, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "a.depth.png"), np.zeros((6, 8), np.uint8))  # 8-bit: wrong
    with pytest.raises(InvalidArgument, match="16-bit"):
        RecordedSource(tmp_path).grab()
    cv2.imwrite(str(tmp_path / "a.depth.png"), np.zeros((6, 8), np.uint16))  # all zero
    with pytest.raises(FailedPrecondition, match="all zero"):
        RecordedSource(tmp_path).grab()
    cv2.imwrite(str(tmp_path / "a.depth.png"), np.ones((5, 8), np.uint16))  # wrong size
    with pytest.raises(InvalidArgument, match="intrinsics"):
        RecordedSource(tmp_path).grab()


def test_record_cli_from_fake_source(tmp_path: Path) -> None:
    from services.perception.cli import record_main

    cfg = tmp_path / "cell.toml"
    cfg.write_text('[cell]\nname = "t"\n[services.perception]\nbackend = "fake"\n'
                   '[services.perception.options]\nfake_objects = 2\n')
    out = tmp_path / "rec"
    assert record_main(["--config", str(cfg), "--out", str(out), "--frames", "2"]) == 0
    src = RecordedSource(out)
    assert len(src) == 2
    f = src.grab()
    assert f.T_base_camera is not None and len(f.seg_labels) == 2
    assert record_main(["--config", str(cfg), "--out", str(out), "--frames", "0"]) == 2


def test_writer_appends_but_refuses_another_camera(tmp_path: Path) -> None:
    frame, _ = tabletop_scene(0, 1)
    RecordingWriter(tmp_path, frame.intrinsics, "npy").write(frame)
    w = RecordingWriter(tmp_path, frame.intrinsics, "npy")
    assert w.write(frame) == "000001"
    from services.perception.frame import Intrinsics

    other = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    with pytest.raises(InvalidArgument, match="another camera"):
        RecordingWriter(tmp_path, other, "npy")
