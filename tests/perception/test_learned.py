"""The learned detector: network shapes, ONNX vs torch, decoding, the shipped model on
held-out rendered scenes, target choice by class and score, geometric options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eyegrasp.config import parse_options
from eyegrasp.errors import ConfigError, FailedPrecondition, NotFound
from services.perception.core import Perception, choose
from services.perception.detectors.base import Detection
from services.perception.detectors.learned import DEFAULT_MODEL, decode, nms, prep_small
from services.perception.options import PerceptionOptions
from services.perception.pipeline import CloudParams

torch = pytest.importorskip("torch")


def _det(cls: str, score: float, box=(10.0, 10.0, 50.0, 60.0), name: str = "") -> Detection:
    return Detection(box=box, object_class=cls, score=score, label=cls, detector="x", name=name)


def test_choose_by_class_then_score_then_area() -> None:
    dets = [_det("ball", 0.5), _det("bottle", 0.9), _det("ball", 0.8, (0, 0, 10, 10)),
            _det("ball", 0.8, (0, 0, 30, 30))]
    got = choose(dets, "ball")
    assert [d.score for d in got] == [0.8, 0.8, 0.5]
    assert got[0].area == 900.0                       # equal score: the larger box first
    assert [d.object_class for d in choose(dets)] == ["bottle", "ball", "ball", "ball"]
    assert choose(dets, "bowl") == []
    named = [_det("ball", 1.0, name="a"), _det("ball", 1.0, name="target")]
    assert [d.name for d in choose(named, "ball", "target")] == ["target"]


class _Src:
    name = "fake"

    def __init__(self, frame) -> None:  # type: ignore[no-untyped-def]
        self.frame = frame

    def grab(self):  # type: ignore[no-untyped-def]
        return self.frame

    def workspace(self) -> None:
        return None

    def close(self) -> None:
        pass


class _Det:
    def __init__(self, name: str, dets: list[Detection]) -> None:
        self.name, self.dets = name, dets

    def detect(self, frame) -> list[Detection]:  # type: ignore[no-untyped-def]
        return self.dets


def _frame():  # type: ignore[no-untyped-def]
    from services.perception.synthetic import tabletop_scene

    return tabletop_scene(seed=3, n_objects=3)[0]


def test_capture_chooses_among_detections_by_class_and_score() -> None:
    frame = _frame()
    from services.perception.detectors.ground_truth import GroundTruthDetector

    gt = GroundTruthDetector().detect(frame)
    # the same boxes from a detector that sees for itself: scores decide, names are ignored
    dets = [Detection(d.box, d.object_class, s, d.object_class, "learned")
            for d, s in zip(gt, (0.4, 0.9, 0.7), strict=True)]
    eng = Perception(_Src(frame), _Det("learned", dets), CloudParams(min_points=50))
    res = eng.capture(None, object_name="target")        # ignored: not the oracle
    assert [o.detection.score for o in res.objects] == [0.9, 0.7, 0.4]
    cls = dets[0].object_class
    one = eng.capture(cls, max_objects=1)
    best = max((d for d in dets if d.object_class == cls), key=lambda d: d.score)
    assert len(one.objects) == 1 and one.objects[0].detection.score == best.score
    absent = next(c for c in ("ball", "bottle", "bowl", "other") if c != cls)
    eng2 = Perception(_Src(frame), _Det("learned", dets[:1]), CloudParams(min_points=50))
    with pytest.raises(FailedPrecondition, match=f"no {absent} detected by learned"):
        eng2.capture(absent)
    # the oracle keeps its name filter
    eng3 = Perception(_Src(frame), GroundTruthDetector(), CloudParams(min_points=50))
    with pytest.raises(FailedPrecondition, match="no detection of object 'nothere'"):
        eng3.capture(None, object_name="nothere")


def test_capture_returns_the_other_detections_as_neighbours_after_the_objects() -> None:
    """include_neighbours: every detection not returned as an object comes back as a
    neighbour cloud; the objects' clouds are the same points with or without it (the
    neighbours are sampled after them), and neighbours are not cached for GetCloud."""
    frame = _frame()
    from services.perception.detectors.ground_truth import GroundTruthDetector

    gt = GroundTruthDetector().detect(frame)
    dets = [Detection(d.box, d.object_class, s, d.object_class, "learned")
            for d, s in zip(gt, (0.4, 0.9, 0.7), strict=True)]
    eng = Perception(_Src(frame), _Det("learned", dets), CloudParams(min_points=50))
    plain = eng.capture(None, max_objects=1, seed=7)
    res = eng.capture(None, max_objects=1, seed=7, include_neighbours=True)
    assert plain.neighbours == []
    assert len(res.objects) == 1 and res.objects[0].detection.score == 0.9
    np.testing.assert_array_equal(res.objects[0].xyz, plain.objects[0].xyz)
    assert sorted(n.detection.score for n in res.neighbours) == [0.4, 0.7]
    for n in res.neighbours:  # each neighbour's cloud lies in its own box's object, not the target's
        assert np.linalg.norm(n.centroid - res.objects[0].centroid) > 0.02
        assert "-n" in n.cloud_id
        with pytest.raises(NotFound):
            eng.get(n.cloud_id)
    # a class filter: the other classes' detections are the neighbours
    cls = dets[1].object_class
    byc = eng.capture(cls, seed=7, include_neighbours=True)
    assert all(o.detection.object_class == cls for o in byc.objects)
    assert len(byc.objects) + len(byc.neighbours) == 3


def test_network_shapes_and_onnx_matches_torch(tmp_path: Path) -> None:
    import onnxruntime as ort

    from services.perception.detector_train import CenterNetLite, export_onnx

    torch.manual_seed(0)
    net = CenterNetLite()
    with torch.no_grad():  # non-trivial BN statistics so the export has something to fold
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    torch.save(net.state_dict(), tmp_path / "c.pt")
    export_onnx(tmp_path / "c.pt", tmp_path / "d.onnx")
    net.eval()
    rng = np.random.default_rng(0)
    x = prep_small(rng.integers(0, 256, (1, 240, 320, 3), dtype=np.uint8),
                   rng.uniform(0.3, 0.9, (1, 240, 320)).astype(np.float32))
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    assert ref.shape == (1, 8, 60, 80)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    out = ort.InferenceSession(str(tmp_path / "d.onnx"), so).run(None, {"input": x})[0]
    # float32 through two runtimes: box size / offset channels agree to 1e-4 absolute
    # (outputs are O(1)); in the peak-masked heatmaps a near-tie between neighbours may
    # flip which of the two is the peak, so compare the 50 largest peak values, and
    # their cells within one cell
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], atol=1e-4)
    top_o, top_r = (np.argsort(-a[0, :4].ravel(), kind="stable")[:50] for a in (out, ref))
    np.testing.assert_allclose(out[0, :4].ravel()[top_o], ref[0, :4].ravel()[top_r], atol=1e-4)
    co = np.array(np.unravel_index(top_o, (4, 60, 80))).T
    cr = np.array(np.unravel_index(np.argsort(-ref[0, :4].ravel(), kind="stable")[:80],
                                   (4, 60, 80))).T
    for c, y, x in co:  # every ONNX peak has a torch peak of its class within one cell
        near = (cr[:, 0] == c) & (np.abs(cr[:, 1] - y) <= 1) & (np.abs(cr[:, 2] - x) <= 1)
        assert near.any(), (c, y, x)
    heat = out[0, :4]
    assert np.all(heat >= 0) and (heat > 0).sum() < heat.size / 4    # sparse peaks


def test_decode_and_nms_closed_form() -> None:
    out = np.zeros((1, 8, 60, 80), np.float32)
    # one ball centred at cell (x=20.5, y=10.25) -> (82, 41) px at 320 x 240, 32 x 16 px box
    out[0, 2, 10, 20] = 0.9
    out[0, 4, 10, 20], out[0, 5, 10, 20] = np.log(8.0), np.log(4.0)
    out[0, 6, 10, 20], out[0, 7, 10, 20] = 0.5, 0.25
    # a duplicate of another class on the same object, lower score: NMS removes it
    out[0, 3, 10, 21] = 0.5
    out[0, 4, 10, 21], out[0, 5, 10, 21] = np.log(8.0), np.log(4.0)
    boxes, scores, cls = decode(out, 2.0, 2.0, threshold=0.1)
    assert cls.tolist() == [2] and scores[0] == pytest.approx(0.9)
    np.testing.assert_allclose(boxes[0], [2 * (82 - 16), 2 * (41 - 8), 2 * (82 + 16), 2 * (41 + 8)],
                               atol=1e-4)
    b = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], float)
    assert nms(b, np.array([0.5, 0.9, 0.1]), 0.5).tolist() == [1, 2]


def test_options_validate_learned_and_geometric() -> None:
    o = parse_options(PerceptionOptions, {"detector": "learned",
                                          "geometric": {"stride": 2, "rules": {"bottle_ratio": 1.5}}})
    g = o.geometric_params()
    assert g.stride == 2 and g.rules.bottle_ratio == 1.5 and g.min_score == o.min_score
    for bad in ({"geometric": {"strid": 2}}, {"geometric": {"rules": {"nope": 1.0}}},
                {"geometric": {"min_height": 0.5, "max_height": 0.1}},
                {"geometric": {"roi": [10, 10, 5, 50]}}, {"learned_threads": 0},
                {"detector": "yolo"}, {"geometric": {"split_ratio": 1.5}}):
        with pytest.raises(ConfigError):
            parse_options(PerceptionOptions, bad)


def test_geometric_roi_excludes_objects_outside() -> None:
    from services.perception.detectors.geometric import GeometricDetector, GeometricParams

    frame = _frame()
    all_dets = GeometricDetector().detect(frame)
    assert len(all_dets) == 3
    keep = all_dets[0].box
    roi = [keep[0] - 5, keep[1] - 5, keep[2] + 5, keep[3] + 5]
    got = GeometricDetector(GeometricParams(roi=roi)).detect(frame)
    assert len(got) >= 1
    for d in got:  # nothing starts outside the region of interest
        assert d.box[0] >= roi[0] - 3 and d.box[2] <= roi[2] + 3


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model")
def test_shipped_model_on_heldout_rendered_scenes() -> None:
    """The shipped detector on 6 held-out randomised scenes (D435 noise): it finds most
    objects with the right class (the full figures: python -m benchmarks detector)."""
    from services.perception.detector_eval import frame_of, iou_matrix
    from services.perception.detectors.learned import LearnedDetector
    from services.sim.labelled import render_heldout

    det = LearnedDetector()
    hits = total = right = 0
    for r in render_heldout("clutter", 6):
        dets = det.detect(frame_of(r))
        for d in dets:
            assert 0.3 <= d.score <= 1 and d.detector == "learned"
        boxes = np.array([d.box for d in dets]).reshape(-1, 4)
        for j in np.flatnonzero(~r.ignore):
            total += 1
            if len(boxes):
                i = int(np.argmax(iou_matrix(boxes, r.boxes[j:j + 1])[:, 0]))
                if iou_matrix(boxes[i:i + 1], r.boxes[j:j + 1])[0, 0] >= 0.5:
                    hits += 1
                    right += dets[i].object_class == ("bottle", "bowl", "ball", "other")[r.classes[j]]
    assert total >= 15
    assert hits >= 0.7 * total and right >= 0.8 * hits


@pytest.mark.sim
def test_collect_shards_are_atomic_resumable_and_labelled(tmp_path: Path) -> None:
    from eyegrasp.detector_dataset import load_shards
    from eyegrasp.errors import InvalidArgument
    from services.sim.labelled import CollectArgs, collect

    args = CollectArgs(scenes=4, shard_size=2, seed0=5)
    assert collect(tmp_path, args, progress=False) == 2
    first = (tmp_path / "shard_00001.npz").read_bytes()
    (tmp_path / "shard_00000.npz").unlink()
    assert collect(tmp_path, args, progress=False) == 1          # only the missing shard
    assert (tmp_path / "shard_00001.npz").read_bytes() == first
    ds = load_shards(tmp_path)
    assert ds.seeds.tolist() == [5, 6, 7, 8]
    assert ds.rgb.shape == (4, 240, 320, 3) and ds.depth.shape == (4, 240, 320)
    for b, c in zip(ds.boxes, ds.classes, strict=True):
        assert len(b) == len(c) >= 1 and np.all(b[:, 2] >= b[:, 0]) and np.all(c < 4)
    with pytest.raises(InvalidArgument, match="another folder"):
        collect(tmp_path, CollectArgs(scenes=4, shard_size=3, seed0=5), progress=False)
    with pytest.raises(InvalidArgument, match="held-out"):
        CollectArgs(scenes=10, seed0=9_999_995).check()


@pytest.mark.sim
@pytest.mark.slow
def test_train_a_few_steps_and_export(tmp_path: Path) -> None:
    import onnxruntime as ort

    from services.perception.detector_train import train_main
    from services.sim.labelled import CollectArgs, collect

    collect(tmp_path / "d", CollectArgs(scenes=4, shard_size=4), progress=False)
    assert train_main(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "m"),
                       "--work", str(tmp_path / "w"), "--steps", "3", "--batch", "2"]) == 0
    import json

    cfg = json.loads((tmp_path / "m" / "detector.json").read_text())
    assert cfg["classes"] == ["bottle", "bowl", "ball", "other"] and cfg["train"]["steps"] == 3
    assert "--steps 3" in cfg["command"]
    sess = ort.InferenceSession(str(tmp_path / "m" / "detector.onnx"))
    out = sess.run(None, {"input": np.zeros((1, 4, 240, 320), np.float32)})[0]
    assert out.shape == (1, 8, 60, 80)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model")
def test_exported_model_reloads_for_fine_tuning_exactly() -> None:
    """``--init detector.onnx``: the folded convolutions and identity BatchNorms give the
    ONNX model's outputs (onnxruntime, an independent implementation) to 1e-4."""
    import onnxruntime as ort
    import torch

    from services.perception.detector_train import CenterNetLite, _freeze_bn, load_onnx_weights

    net = CenterNetLite()
    load_onnx_weights(net, DEFAULT_MODEL)
    net.train()
    _freeze_bn(net)   # training mode, BN frozen: still the same function
    x = np.random.default_rng(3).normal(size=(2, 4, 240, 320)).astype(np.float32)
    ref = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"]).run(
        None, {"input": x})[0]
    with torch.no_grad():
        got = net(torch.from_numpy(x)).numpy()
    assert np.abs(got - ref).max() < 1e-4 * max(1.0, float(np.abs(ref).max()))
    with pytest.raises(ValueError, match="folded convolutions|shape"):
        load_onnx_weights(CenterNetLite(width=16), DEFAULT_MODEL)


@pytest.mark.sim
@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model")
def test_detector_eval_cli_gets_the_simulators_scenes(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """``eyegrasp detector eval`` through the console dispatcher: the simulator's held-out
    scenes are handed to perception's evaluation (neither imports the other)."""
    import json

    from eyegrasp.cli import main

    out = tmp_path / "m.json"
    assert main(["detector", "eval", "--scenes", "2", "--kind", "single", "--cache", "",
                 "--json", str(out)]) == 0
    m = json.loads(out.read_text())["single"]
    assert m["scenes"] == 2 and 0.0 <= m["map50"] <= 1.0
    assert "mAP@0.5" in capsys.readouterr().out
    assert main(["detector", "nope"]) == 2
