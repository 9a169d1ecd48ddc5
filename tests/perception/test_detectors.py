"""Detectors: ground truth from segmentation, geometric (no weights) on analytic
scenes with known classes, and the ONNX YOLO path with tiny models built here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eyegrasp.errors import ConfigError, FailedPrecondition
from services.perception.detectors.base import Detection, box_from_mask, box_iou
from services.perception.detectors.geometric import GeometricDetector, fit_sphere
from services.perception.detectors.ground_truth import GroundTruthDetector
from services.perception.detectors.onnx_yolo import OnnxYoloDetector, decode, letterbox
from services.perception.frame import Frame, Intrinsics
from services.perception.synthetic import Cylinder, look_at, render, tabletop_scene
from tests.perception.tiny_onnx import build


def test_box_helpers() -> None:
    m = np.zeros((10, 10), bool)
    m[2:5, 3:9] = True
    assert box_from_mask(m) == (3, 2, 9, 5)
    assert box_iou((0, 0, 2, 2), (1, 1, 3, 3)) == pytest.approx(1 / 7)
    assert box_iou((0, 0, 1, 1), (2, 2, 3, 3)) == 0.0
    with pytest.raises(ValueError):
        Detection((0, 0, 1, 1), "cat", 1.0, "cat", "x")


def test_ground_truth_detector() -> None:
    frame, shapes = tabletop_scene(5, 3)
    dets = GroundTruthDetector().detect(frame)
    assert sorted(d.object_class for d in dets) == sorted(s.object_class for s in shapes)
    for d in dets:
        assert d.mask is not None and box_from_mask(d.mask) == d.box and d.score == 1.0
    frame.segmentation = None
    with pytest.raises(FailedPrecondition, match="segmentation"):
        GroundTruthDetector().detect(frame)


def test_fit_sphere_exact() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(300, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 2] > 0.2]  # a cap only, like a visible ball
    c, r, rms = fit_sphere(np.array([0.1, -0.2, 0.3]) + 0.05 * v)
    np.testing.assert_allclose(c, [0.1, -0.2, 0.3], atol=1e-10)
    assert r == pytest.approx(0.05, abs=1e-10) and rms < 1e-10


@pytest.mark.parametrize("seed", range(3))
def test_geometric_detector_finds_classes_and_boxes(seed: int) -> None:
    frame, _shapes = tabletop_scene(seed, 2)
    truth = GroundTruthDetector().detect(frame)
    frame.segmentation = None  # the geometric detector must not need it
    dets = GeometricDetector().detect(frame)
    assert len(dets) == len(truth)
    for t in truth:
        best = max(dets, key=lambda d: box_iou(d.box, t.box))
        assert box_iou(best.box, t.box) > 0.85
        assert best.object_class == t.object_class, (best.label, t.object_class)


def test_geometric_detector_with_depth_noise() -> None:
    """D435-like noise (RMS ~ Z^2 * 0.08 / (f * 0.05)) does not change the classes."""
    rng = np.random.default_rng(1)
    frame, _shapes = tabletop_scene(3, 2)
    truth = GroundTruthDetector().detect(frame)
    z = frame.depth
    sigma = z**2 * 0.08 / (frame.intrinsics.fx * 0.05)
    frame.depth = np.where(z > 0, z + rng.normal(0, 1, z.shape) * sigma, 0).astype(np.float32)
    dets = GeometricDetector().detect(frame)
    assert sorted(d.object_class for d in dets) == sorted(t.object_class for t in truth)


def test_geometric_detector_empty_table_and_other() -> None:
    T = look_at(np.array([0.15, 0.0, 0.45]), np.array([0.5, 0.0, 0.05]))
    assert GeometricDetector().detect(render([], T)) == []
    # a squat wide cylinder (a tin lid): neither ball, bowl nor bottle
    lid = Cylinder((0.5, 0.0), 0.06, 0.0, 0.03, object_class="other")
    dets = GeometricDetector().detect(render([lid], T))
    assert [d.object_class for d in dets] == ["other"]


def _rows(layout: str) -> np.ndarray:
    C = 80
    rows = np.zeros((100, 4 + C), np.float32)
    rows[:, :4] = [5, 5, 2, 2]                 # background anchors, zero scores
    rows[0, :4], rows[0, 4 + 32] = [32, 32, 20, 10], 0.9   # sports ball
    rows[1, :4], rows[1, 4 + 32] = [33, 32, 20, 10], 0.8   # duplicate: NMS removes it
    rows[2, :4], rows[2, 4 + 39] = [10, 40, 8, 16], 0.7    # bottle
    rows[3, :4], rows[3, 4 + 0] = [50, 20, 8, 8], 0.95     # person: not ours, dropped
    if layout == "v5":
        rows = np.c_[rows[:, :4], np.ones(100, np.float32), rows[:, 4:]]
    return rows


@pytest.mark.parametrize("layout", ["v8", "v5"])
def test_onnx_detector_with_tiny_model(tmp_path: Path, layout: str) -> None:
    path = build(tmp_path / "tiny.onnx", _rows(layout), 64, layout)
    det = OnnxYoloDetector(path, input_size=64, conf_threshold=0.25)
    K = Intrinsics(128, 96, 100.0, 100.0, 63.5, 47.5)
    frame = Frame(rgb=np.full((96, 128, 3), 128, np.uint8), depth=np.ones((96, 128), np.float32),
                  intrinsics=K)
    dets = det.detect(frame)
    # letterbox 128x96 -> 64x48 at scale 0.5, padded 8 px top: x/0.5, (y - 8)/0.5
    assert [(d.object_class, d.label) for d in dets] == [("ball", "sports ball"),
                                                         ("bottle", "bottle")]
    np.testing.assert_allclose(dets[0].box, (44, 38, 84, 58), atol=1e-4)
    np.testing.assert_allclose(dets[1].box, (12, 48, 28, 80), atol=1e-4)
    # score = stored * 2 * mean(letterboxed input): (0.75 * 128 + 0.25 * 114) / 255
    gain = 2 * (0.75 * 128 + 0.25 * 114) / 255
    assert dets[0].score == pytest.approx(0.9 * gain, abs=1e-3)
    frame.rgb[:] = 0  # black image: the network's scores vanish
    assert det.detect(frame) == []


def test_onnx_bad_model_and_decode(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        OnnxYoloDetector(tmp_path / "none.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ConfigError, match="cannot load"):
        OnnxYoloDetector(tmp_path / "junk.onnx")
    with pytest.raises(FailedPrecondition):
        decode(np.zeros((1, 3, 2)), 0.5, "v5")
    img, s, px, py = letterbox(np.zeros((96, 128, 3), np.uint8), 64)
    assert img.shape == (64, 64, 3) and s == 0.5 and (px, py) == (0, 8)


def test_factory_builds_every_detector(tmp_path: Path) -> None:
    from services.perception.factory import make_detector
    from services.perception.options import PerceptionOptions

    path = build(tmp_path / "tiny.onnx", _rows("v8"), 64, "v8")
    det = make_detector(PerceptionOptions(detector="onnx", onnx_model=str(path),
                                          onnx_input_size=64))
    assert isinstance(det, OnnxYoloDetector) and det.input_size == 64
    assert isinstance(make_detector(PerceptionOptions(detector="geometric")), GeometricDetector)
    assert isinstance(make_detector(PerceptionOptions()), GroundTruthDetector)
    with pytest.raises(ConfigError, match="onnx_model"):
        make_detector(PerceptionOptions(detector="onnx"))
    with pytest.raises(ConfigError, match="detector must be"):
        PerceptionOptions(detector="yolo")
