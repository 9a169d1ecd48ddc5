"""The perception service over real gRPC with the in-process fake camera, and its
Zenoh streams (two peers on loopback, matched without sleeps)."""

from __future__ import annotations

import threading

import grpc
import numpy as np
import pytest

from eyegrasp import convert
from eyegrasp.v1 import common_pb2, perception_pb2
from tests.perception.conftest import Served, cell_config


def test_capture_returns_clouds_in_base_frame(served_fake: Served) -> None:
    resp = served_fake.stub.Capture(perception_pb2.CaptureRequest(seed=3, include_frame=True),
                                    timeout=20)
    assert len(resp.objects) >= 1
    for obj in resp.objects:
        xyz = convert.cloud_from_proto(obj.cloud, expected_frame="base")
        assert xyz.shape == (3000, 3)
        assert obj.raw_points > 200
        assert obj.detection.detector == "ground_truth"
        assert obj.detection.object_class in (common_pb2.OBJECT_CLASS_BALL,
                                              common_pb2.OBJECT_CLASS_BOTTLE,
                                              common_pb2.OBJECT_CLASS_BOWL)
        # chop box z >= 5 mm: the table (z = 0) is gone
        assert xyz[:, 2].min() >= 0.005 - 1e-6
        np.testing.assert_allclose([obj.centroid.x, obj.centroid.y, obj.centroid.z],
                                   xyz.mean(axis=0), atol=1e-6)
        again = served_fake.stub.GetCloud(perception_pb2.GetCloudRequest(cloud_id=obj.cloud_id),
                                          timeout=5)
        assert again.cloud.xyz == obj.cloud.xyz
    assert resp.frame.depth.encoding == "32FC1" and resp.frame.rgb.width == 640


def test_capture_class_filter_and_num_points(served_fake: Served) -> None:
    resp = served_fake.stub.Capture(perception_pb2.CaptureRequest(num_points=500), timeout=20)
    assert all(o.cloud.count == 500 for o in resp.objects)
    cls = resp.objects[0].detection.object_class
    # fake source: the next capture renders the next seeded scene; ask for a class absent
    # from a fresh scene to see the error
    with pytest.raises(grpc.RpcError) as e:
        served_fake.stub.Capture(
            perception_pb2.CaptureRequest(object_class=common_pb2.OBJECT_CLASS_OTHER), timeout=20)
    assert e.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "no other detected" in e.value.details()
    assert cls != common_pb2.OBJECT_CLASS_OTHER


def test_capture_with_neighbours_over_grpc(served_fake: Served) -> None:
    """One object asked for, the other detections back as neighbours (base frame)."""
    resp = served_fake.stub.Capture(perception_pb2.CaptureRequest(
        max_objects=1, include_neighbours=True), timeout=20)
    assert len(resp.objects) == 1
    assert len(resp.neighbours) >= 1
    ids = {o.cloud_id for o in resp.objects} | {n.cloud_id for n in resp.neighbours}
    assert len(ids) == len(resp.objects) + len(resp.neighbours)
    assert all(n.cloud.header.frame_id == "base" and n.cloud.count > 0 for n in resp.neighbours)
    plain = served_fake.stub.Capture(perception_pb2.CaptureRequest(max_objects=1), timeout=20)
    assert len(plain.neighbours) == 0


def test_get_cloud_unknown_and_bad_requests(served_fake: Served) -> None:
    with pytest.raises(grpc.RpcError) as e:
        served_fake.stub.GetCloud(perception_pb2.GetCloudRequest(cloud_id="nope"), timeout=5)
    assert e.value.code() == grpc.StatusCode.NOT_FOUND
    with pytest.raises(grpc.RpcError) as e:
        served_fake.stub.Capture(perception_pb2.CaptureRequest(object_class=99), timeout=5)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as e:
        served_fake.stub.Capture(perception_pb2.CaptureRequest(num_points=10**7), timeout=5)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_seed_makes_sampling_reproducible() -> None:
    s1, s2 = Served(cell_config(zenoh=False)), Served(cell_config(zenoh=False))
    try:
        a = s1.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
        b = s2.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
        c = s1.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
    finally:
        s1.close()
        s2.close()
    assert a.objects[0].cloud.xyz == b.objects[0].cloud.xyz   # same scene, same seed
    assert a.objects[0].cloud.xyz != c.objects[0].cloud.xyz   # next scene


def test_zenoh_stream_and_queryable(served_fake: Served) -> None:
    from eyegrasp.zenoh_session import key, open_session, wait_for_matching

    cell = served_fake.cell
    got: dict[str, list[perception_pb2.ObjectCloud]] = {"id": [], "latest": []}
    done = threading.Event()

    def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
        msg = perception_pb2.ObjectCloud.FromString(sample.payload.to_bytes())
        k = str(sample.key_expr).rsplit("/", 1)[-1]
        got["latest" if k == "latest" else "id"].append(msg)
        if got["latest"] and got["id"]:
            done.set()

    with open_session(cell.zenoh, "orchestrator") as z:
        sub = z.declare_subscriber(key(cell.name, "perception", "cloud") + "/*", on_sample)
        pub = served_fake.ctx.zenoh().declare_publisher(
            key(cell.name, "perception", "cloud", "probe"))
        assert wait_for_matching(pub, 10.0), "subscriber never matched"
        pub.undeclare()
        resp = served_fake.stub.Capture(perception_pb2.CaptureRequest(seed=1), timeout=20)
        assert done.wait(10.0)
        ids = {o.cloud_id for o in resp.objects}
        assert {m.cloud_id for m in got["id"]} <= ids
        m = got["id"][0]
        sent = next(o for o in resp.objects if o.cloud_id == m.cloud_id)
        assert m.cloud.xyz == sent.cloud.xyz
        # a late joiner fetches a cloud by id from the queryable
        replies = list(z.get(key(cell.name, "perception", "cloud", sent.cloud_id), timeout=5.0))
        assert replies and replies[0].ok is not None
        fetched = perception_pb2.ObjectCloud.FromString(replies[0].ok.payload.to_bytes())
        assert fetched.cloud.xyz == sent.cloud.xyz
        sub.undeclare()


def test_no_publish_flag(served_fake: Served) -> None:
    pub = served_fake.bundle.on_stop  # the publisher's close is registered
    engine_pub = served_fake.ctx._on_stop  # noqa: F841 - keep the context alive
    from services.perception.publish import ZenohCloudPublisher

    zp = next(f.__self__ for f in pub if isinstance(getattr(f, "__self__", None),
                                                    ZenohCloudPublisher))
    n = zp.published
    served_fake.stub.Capture(perception_pb2.CaptureRequest(no_publish=True), timeout=20)
    assert zp.published == n
    served_fake.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
    assert zp.published > n


def test_fuzz_every_rpc_gives_clean_status() -> None:
    from eyegrasp.testing import fuzz_service

    s = Served(cell_config({"fake_objects": 1}, zenoh=False))
    try:
        seen = fuzz_service(s.channel, perception_pb2.DESCRIPTOR.services_by_name[
            "PerceptionService"], max_examples=12, timeout=20.0)
        assert set(seen) == {"Capture", "GetCloud"}
    finally:
        s.close()


def test_skipped_detection_is_reported() -> None:
    """A chop box that holds only part of the scene: the object outside is skipped
    with its reason, the capture still returns the others."""
    # fake scenes put objects at x in [0.40, 0.60]; cut at x = 0.5
    s = Served(cell_config({"fake_objects": 2, "fake_seed": 0, "chop_from_scene": False,
                            "chop_min": [0.2, -0.4, 0.005], "chop_max": [0.5, 0.4, 0.6]},
                           zenoh=False))
    try:
        for _ in range(10):  # find a scene with one object on each side
            try:
                resp = s.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
            except grpc.RpcError as e:  # both objects outside: no cloud at all
                assert e.code() == grpc.StatusCode.FAILED_PRECONDITION
                assert "outside the chop box" in e.details()
                continue
            if resp.skipped:
                break
        else:
            pytest.fail("no scene with a skipped object in 10 tries")
        assert resp.objects and "outside the chop box" in resp.skipped[0].reason
        xyz = np.frombuffer(resp.objects[0].cloud.xyz, "<f4").reshape(-1, 3)
        assert xyz[:, 0].max() <= 0.5 + 1e-6
    finally:
        s.close()


def test_object_name_filter() -> None:
    s = Served(cell_config({"fake_objects": 3}, zenoh=False))
    try:
        resp = s.stub.Capture(perception_pb2.CaptureRequest(object_name="obj2"), timeout=20)
        assert [o.detection.object_name for o in resp.objects] == ["obj2"]
        with pytest.raises(grpc.RpcError) as e:
            s.stub.Capture(perception_pb2.CaptureRequest(object_name="target"), timeout=20)
        assert e.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "no detection of object 'target'" in e.value.details()
    finally:
        s.close()
