"""The engine and the gRPC service on port 0: predictions, batching, bad input, cloud ids."""

from __future__ import annotations

from concurrent import futures

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from eyegrasp import channels, kinematics
from eyegrasp.config import load_config
from eyegrasp.convert import cloud_to_proto, joints_from_proto, pose_from_proto
from eyegrasp.dataset import load_dataset
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from eyegrasp.hands import T_FLANGE_TCP
from eyegrasp.service import make_context, serve
from eyegrasp.v1 import common_pb2, perception_pb2, perception_pb2_grpc, predictor_pb2, predictor_pb2_grpc
from services.predictor.core import Predictor, Request
from services.predictor.server import ROOT, build

from .conftest import NPTS

BALL, BOTTLE = common_pb2.OBJECT_CLASS_BALL, common_pb2.OBJECT_CLASS_BOTTLE
TWO, FIVE = common_pb2.GRIPPER_KIND_TWO_FINGER, common_pb2.GRIPPER_KIND_FIVE_FINGER


# --- engine -------------------------------------------------------------------------------
def test_engine_selects_by_preference_and_kind(tiny_models):
    p = Predictor.from_registry(tiny_models)
    assert p.select("ball", "two_finger").kind == "min_pnet"  # paper: Min-PNet for 2 fingers
    assert p.select("bottle", "five_finger").kind == "cnn"  # paper: CNN for 5 fingers
    assert p.select("ball", "two_finger", "obb").kind == "obb"
    with pytest.raises(FailedPrecondition, match="no obb for class 'bottle'"):
        p.select("bottle", "five_finger", "obb")
    with pytest.raises(FailedPrecondition, match="no model for class 'bowl'"):
        p.select("bowl", "two_finger")
    with pytest.raises(InvalidArgument, match="object class"):
        p.select("cup", "two_finger")


def test_engine_batch_equals_single(tiny_models, tiny_dataset):
    p = Predictor.from_registry(tiny_models)
    ds = load_dataset(tiny_dataset)
    reqs = [Request(ds.cloud[i], str(ds.object_class[i]), str(ds.hand[i])) for i in range(6)]
    reqs.append(Request(ds.cloud[0], "ball", "two_finger", "cnn"))
    batch = p.predict_batch(reqs)
    for r, b in zip(reqs, batch, strict=True):
        s = p.predict(r.cloud, r.object_class, r.hand, r.kind)
        np.testing.assert_allclose(b.joints, s.joints, atol=1e-5)
        assert b.model is s.model
        T = kinematics.fk(b.joints, T_FLANGE_TCP[r.hand]) if b.model.output == "joints" else b.tcp
        np.testing.assert_allclose(b.tcp, T, atol=1e-9)
    # a bad request anywhere in the batch: nothing runs, the message names it
    with pytest.raises(InvalidArgument, match="request 1: .*NaN"):
        p.predict_batch([reqs[0], Request(np.full((NPTS, 3), np.nan), "ball", "two_finger")])


def test_tcp_output_model_gets_joints_from_ik(tiny_models, tiny_dataset):
    p = Predictor.from_registry(tiny_models)
    ds = load_dataset(tiny_dataset).filter(object_class="bottle")
    m = p.select("bottle", "five_finger", "min_pnet")
    assert m.output == "tcp"
    r = p.predict(ds.cloud[0], "bottle", "five_finger", "min_pnet")
    if np.all(np.isfinite(r.joints)):  # reachable: FK of the IK joints is the TCP
        np.testing.assert_allclose(kinematics.fk(r.joints, T_FLANGE_TCP["five_finger"]), r.tcp, atol=1e-6)
        assert r.validation.fk_tcp_error < 1e-6
    else:
        assert not r.validation.ok and "not reachable" in r.validation.reasons[0]


# --- gRPC ---------------------------------------------------------------------------------
class FakePerception(perception_pb2_grpc.PerceptionServiceServicer):
    """A real PerceptionService servicer holding clouds by id (speaks the same interface)."""

    def __init__(self, clouds):
        self.clouds = clouds

    def GetCloud(self, request, context):
        if request.cloud_id not in self.clouds:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no cloud {request.cloud_id}")
        xyz, cls = self.clouds[request.cloud_id]
        return perception_pb2.ObjectCloud(
            cloud_id=request.cloud_id,
            detection=perception_pb2.Detection(object_class=cls),
            cloud=cloud_to_proto(xyz, "base"),
        )


@pytest.fixture(scope="module")
def perception(tiny_dataset):
    ds = load_dataset(tiny_dataset)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    fake = FakePerception({"c1": (ds.cloud[0], BALL)})
    perception_pb2_grpc.add_PerceptionServiceServicer_to_server(fake, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    yield f"127.0.0.1:{port}"
    server.stop(None)


def _start(registry_path, perception_addr=None, **options):
    cell = load_config("configs/fake_cell.toml")
    if perception_addr:
        cell.services["perception"] = type(cell.services["perception"])(
            **{**cell.services["perception"].__dict__, "address": perception_addr}
        )
    ctx = make_context(
        "predictor", cell, address="127.0.0.1:0", options={"registry": str(registry_path), **options}
    )
    server, port, _ = serve(ctx, build)
    return ctx, server, channels.channel(f"127.0.0.1:{port}")


@pytest.fixture(scope="module")
def client(tiny_models, perception):
    ctx, server, ch = _start(tiny_models, perception)
    yield predictor_pb2_grpc.PredictorServiceStub(ch), ch
    ch.close()
    server.stop(None)
    ctx.close()


def _req(cloud, cls=BALL, hand=TWO, **kw):
    return predictor_pb2.PredictRequest(
        cloud=cloud_to_proto(cloud, "base"), object_class=cls, hand=hand, **kw
    )


def test_health_serving_and_list_models(client):
    stub, ch = client
    h = health_pb2_grpc.HealthStub(ch).Check(
        health_pb2.HealthCheckRequest(service="eyegrasp.v1.PredictorService"), timeout=5
    )
    assert h.status == health_pb2.HealthCheckResponse.SERVING
    models = stub.ListModels(predictor_pb2.ListModelsRequest(), timeout=5).models
    assert len(models) == 5
    assert {(m.model, m.object_class, m.hand) for m in models} >= {
        (predictor_pb2.MODEL_KIND_MIN_PNET, BALL, TWO),
        (predictor_pb2.MODEL_KIND_CNN, BOTTLE, FIVE),
    }
    assert all(m.num_points == NPTS for m in models)
    # ids and versions only: no server path anywhere in the listing
    text = str(stub.ListModels(predictor_pb2.ListModelsRequest(), timeout=5))
    assert "/tmp" not in text and ".pt" not in text and str(ROOT) not in text
    assert all(len(m.sha256) == 64 and m.model_id.endswith("@" + m.sha256[:10]) for m in models)
    assert all(m.model_id.count("/") == 3 for m in models)  # kind/class/hand/output@sha


def test_predict_inline(client, tiny_dataset, tiny_models):
    stub, _ = client
    ds = load_dataset(tiny_dataset)
    res = stub.Predict(_req(ds.cloud[0]), timeout=10)
    assert res.model == predictor_pb2.MODEL_KIND_MIN_PNET
    assert res.model_id.startswith("min_pnet/ball/two_finger/joints@")
    q = joints_from_proto(res.joints)
    expected = Predictor.from_registry(tiny_models).predict(ds.cloud[0], "ball", "two_finger")
    np.testing.assert_allclose(q, expected.joints, atol=1e-5)
    np.testing.assert_allclose(
        pose_from_proto(res.tcp), kinematics.fk(q, T_FLANGE_TCP["two_finger"]), atol=1e-6
    )
    assert res.validation.ok == expected.validation.ok
    assert list(res.validation.reasons) == expected.validation.reasons
    assert res.inference_time > 0
    res2 = stub.Predict(_req(ds.cloud[0], model=predictor_pb2.MODEL_KIND_OBB), timeout=10)
    assert res2.model == predictor_pb2.MODEL_KIND_OBB


def test_predict_by_cloud_id(client, tiny_dataset):
    stub, _ = client
    ds = load_dataset(tiny_dataset)
    # class comes from the perception detection when the request leaves it unspecified
    by_id = stub.Predict(predictor_pb2.PredictRequest(cloud_id="c1", hand=TWO), timeout=10)
    inline = stub.Predict(_req(ds.cloud[0]), timeout=10)
    assert list(by_id.joints.position) == pytest.approx(list(inline.joints.position), abs=1e-6)
    with pytest.raises(grpc.RpcError) as e:
        stub.Predict(predictor_pb2.PredictRequest(cloud_id="nope", hand=TWO), timeout=10)
    assert e.value.code() == grpc.StatusCode.NOT_FOUND


def test_predict_batch(client, tiny_dataset):
    stub, _ = client
    ds = load_dataset(tiny_dataset)
    reqs = [_req(ds.cloud[i]) for i in range(4)] + [_req(ds.cloud[-1], BOTTLE, FIVE)]
    out = stub.PredictBatch(predictor_pb2.PredictBatchRequest(requests=reqs), timeout=10)
    assert len(out.predictions) == 5
    assert out.predictions[-1].model_id.startswith("cnn/bottle/five_finger")
    for r, p in zip(reqs[:4], out.predictions[:4], strict=True):
        one = stub.Predict(r, timeout=10)
        assert list(p.joints.position) == pytest.approx(list(one.joints.position), abs=1e-5)


def _with_obstacles(req: predictor_pb2.PredictRequest, *clouds: common_pb2.PointCloud
                    ) -> predictor_pb2.PredictRequest:
    req.obstacles.extend(clouds)
    return req


def _pose(x: float, w: float = 1.0) -> common_pb2.Pose:
    return common_pb2.Pose(position=common_pb2.Vector3(x=x, y=0.0, z=0.1),
                           orientation=common_pb2.Quaternion(w=w))


def _with_avoid(req: predictor_pb2.PredictRequest, *poses: common_pb2.Pose
                ) -> predictor_pb2.PredictRequest:
    req.avoid.extend(poses)
    return req


@pytest.mark.parametrize(
    ("make", "code", "match"),
    [
        (lambda c: _req(c[:10]), grpc.StatusCode.INVALID_ARGUMENT, f"takes {NPTS}"),
        (lambda c: _req(np.full_like(c, np.nan)), grpc.StatusCode.INVALID_ARGUMENT, "NaN"),
        (
            lambda c: predictor_pb2.PredictRequest(
                cloud=common_pb2.PointCloud(count=0), object_class=BALL, hand=TWO
            ),
            grpc.StatusCode.INVALID_ARGUMENT,
            "0 points",
        ),
        (
            lambda c: predictor_pb2.PredictRequest(
                cloud=common_pb2.PointCloud(count=NPTS, xyz=b"\0" * 12), object_class=BALL, hand=TWO
            ),
            grpc.StatusCode.INVALID_ARGUMENT,
            "bytes",
        ),
        (
            lambda c: _req(c, cls=common_pb2.OBJECT_CLASS_UNSPECIFIED),
            grpc.StatusCode.INVALID_ARGUMENT,
            "object_class",
        ),
        (
            lambda c: _req(c, hand=common_pb2.GRIPPER_KIND_UNSPECIFIED),
            grpc.StatusCode.INVALID_ARGUMENT,
            "GripperKind",
        ),
        (lambda c: _req(c, model=7), grpc.StatusCode.INVALID_ARGUMENT, "model kind"),
        (
            lambda c: predictor_pb2.PredictRequest(object_class=BALL, hand=TWO),
            grpc.StatusCode.INVALID_ARGUMENT,
            "no cloud",
        ),
        (
            lambda c: predictor_pb2.PredictRequest(
                cloud=cloud_to_proto(c, "camera"), object_class=BALL, hand=TWO
            ),
            grpc.StatusCode.INVALID_ARGUMENT,
            "base frame",
        ),
        (
            lambda c: _req(c, cls=common_pb2.OBJECT_CLASS_BOWL),
            grpc.StatusCode.FAILED_PRECONDITION,
            "no model for class 'bowl'",
        ),
        (
            lambda c: _req(c, current=common_pb2.JointState(position=[0.0, 1.0])),
            grpc.StatusCode.INVALID_ARGUMENT,
            "6",
        ),
        (
            lambda c: _with_obstacles(_req(c), cloud_to_proto(np.full_like(c, np.nan), "base")),
            grpc.StatusCode.INVALID_ARGUMENT,
            "obstacles[0]: cloud contains NaN",
        ),
        (
            lambda c: _with_obstacles(_req(c), cloud_to_proto(c, "camera")),
            grpc.StatusCode.INVALID_ARGUMENT,
            "obstacles[0] must be in the base frame",
        ),
        (
            lambda c: _with_avoid(_req(c), _pose(np.nan)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "avoid[0]: pose contains NaN",
        ),
        (
            lambda c: _with_avoid(_req(c), _pose(0.0, w=0.5)),
            grpc.StatusCode.INVALID_ARGUMENT,
            "avoid[0]: pose orientation must be a unit quaternion",
        ),
        (
            lambda c: _with_avoid(_req(c), *[_pose(0.0)] * 9),
            grpc.StatusCode.INVALID_ARGUMENT,
            "avoid has 9 poses, at most 8",
        ),
        (
            lambda c: _with_obstacles(_req(c), *[cloud_to_proto(np.zeros((60_000, 3), np.float32), "base")] * 2),
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "at most 100000",
        ),
    ],
)
def test_bad_input(client, tiny_dataset, make, code, match):
    stub, _ = client
    cloud = load_dataset(tiny_dataset).cloud[0]
    with pytest.raises(grpc.RpcError) as e:
        stub.Predict(make(cloud), timeout=10)
    assert e.value.code() == code, e.value.details()
    assert match in e.value.details()


def test_bad_request_in_batch_names_it(client, tiny_dataset):
    stub, _ = client
    c = load_dataset(tiny_dataset).cloud[0]
    reqs = [_req(c), _req(c[:5])]
    with pytest.raises(grpc.RpcError) as e:
        stub.PredictBatch(predictor_pb2.PredictBatchRequest(requests=reqs), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "request 1" in e.value.details()


def test_no_registry_means_not_serving(tmp_path, tiny_dataset):
    ctx, server, ch = _start(tmp_path / "registry.json")
    try:
        h = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
        assert h.status == health_pb2.HealthCheckResponse.NOT_SERVING
        stub = predictor_pb2_grpc.PredictorServiceStub(ch)
        with pytest.raises(grpc.RpcError) as e:
            stub.Predict(_req(load_dataset(tiny_dataset).cloud[0]), timeout=5)
        assert e.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "eyegrasp train" in e.value.details()
        assert len(stub.ListModels(predictor_pb2.ListModelsRequest(), timeout=5).models) == 0
    finally:
        ch.close()
        server.stop(None)
        ctx.close()


def test_unknown_option_is_refused(tiny_models):
    cell = load_config("configs/fake_cell.toml")
    ctx = make_context("predictor", cell, address="127.0.0.1:0", options={"regsitry": "x"})
    with pytest.raises(Exception, match="regsitry"):
        build(ctx)


def test_streamed_cloud_is_cached_and_predicted(tiny_models, tiny_dataset):
    from services.predictor.server import PredictorOptions, PredictorServicer

    ds = load_dataset(tiny_dataset)
    p = Predictor.from_registry(tiny_models)
    sv = PredictorServicer(p, PredictorOptions(publish=True, cache_size=2))
    oc = perception_pb2.ObjectCloud(
        cloud_id="z1",
        detection=perception_pb2.Detection(object_class=BALL),
        cloud=cloud_to_proto(ds.cloud[1], "base"),
    )
    cid, pred = sv.on_cloud(oc.SerializeToString())
    assert cid == "z1" and pred is not None
    assert pred.model_id.startswith("min_pnet/ball/two_finger")
    np.testing.assert_allclose(
        list(pred.joints.position), p.predict(ds.cloud[1], "ball", "two_finger").joints, atol=1e-6
    )
    # cached for cloud_id lookups without perception; the cache is bounded
    assert sv._fetch("z1").cloud_id == "z1"
    for k in ("z2", "z3"):
        sv.on_cloud(perception_pb2.ObjectCloud(cloud_id=k, cloud=oc.cloud).SerializeToString())
    assert sv.cache.get("z1") is None and sv.cache.get("z3") is not None
    # a cloud the models cannot take is logged, not raised into the Zenoh thread
    bad = perception_pb2.ObjectCloud(
        cloud_id="z4",
        detection=perception_pb2.Detection(object_class=BALL),
        cloud=cloud_to_proto(ds.cloud[1][:5], "base"),
    )
    assert sv.on_cloud(bad.SerializeToString()) == ("z4", None)


@pytest.mark.process
def test_service_process_starts_serves_and_stops_on_sigterm(tiny_models, tiny_dataset, tmp_path):
    import re
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from eyegrasp.testing import reaped

    root = Path(__file__).resolve().parents[2]
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        (root / "configs" / "fake_cell.toml").read_text()
        + f'\n[services.predictor.options]\nregistry = "{tiny_models}"\n'
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.predictor", "--config", str(cfg), "--address", "127.0.0.1:0"],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    with reaped(proc):
        line = proc.stdout.readline()
        m = re.search(r"listening on (\S+)", line)
        assert m, line + proc.stderr.read()
        ch = channels.channel(m.group(1))
        h = health_pb2_grpc.HealthStub(ch).Check(
            health_pb2.HealthCheckRequest(service=""), timeout=30, wait_for_ready=True
        )
        assert h.status == health_pb2.HealthCheckResponse.SERVING
        res = predictor_pb2_grpc.PredictorServiceStub(ch).Predict(
            _req(load_dataset(tiny_dataset).cloud[0]), timeout=10
        )
        assert len(res.joints.position) == 6
        ch.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0


def test_fuzzed_requests_never_crash_the_service(client):
    from eyegrasp.testing import fuzz_service

    _, ch = client
    fuzz_service(ch, predictor_pb2.DESCRIPTOR.services_by_name["PredictorService"], max_examples=25)


def test_refused_prediction_is_ok_status_with_reasons_and_grip_mode(client, tiny_dataset):
    """A cloud 40 cm off the training workspace: Predict answers (status OK) with
    validation.ok false and the reasons, and the grip mode the head predicted."""
    stub, _ = client
    ds = load_dataset(tiny_dataset).filter(object_class="ball")
    good = stub.Predict(_req(ds.cloud[0]), timeout=10)
    assert good.grip_mode == predictor_pb2.GRIP_MODE_CLOSE  # trained on closing grasps
    assert 0.5 <= good.grip_mode_confidence <= 1.0
    shifted = ds.cloud[0] + np.array([0.0, 0.4, 0.0], np.float32)
    bad = stub.Predict(_req(shifted), timeout=10)
    assert not bad.validation.ok
    reasons = " | ".join(bad.validation.reasons)
    assert "training envelope" in reasons and "cloud bounds" in reasons, reasons
    assert len(bad.joints.position) == 6  # still reported, for diagnosis
