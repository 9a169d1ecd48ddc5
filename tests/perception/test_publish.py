"""ROS 2 sensor_msgs/PointCloud2 CDR encoding and the optional ROS 2 Zenoh key."""

from __future__ import annotations

import threading

import numpy as np

from eyegrasp.v1 import perception_pb2
from services.perception.publish import pointcloud2_cdr, pointcloud2_from_cdr
from tests.perception.conftest import Served, cell_config


def test_pointcloud2_round_trip_and_layout() -> None:
    xyz = np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32)
    data = pointcloud2_cdr(xyz, "base", 12.25)
    back, frame_id, stamp = pointcloud2_from_cdr(data)
    np.testing.assert_array_equal(back, xyz)
    assert frame_id == "base" and stamp == 12.25
    # CDR little-endian encapsulation header, then the raw float32 block is inside
    assert data[:2] == b"\x00\x01"
    assert xyz.tobytes() in data


def test_ros2_key_receives_pointcloud2() -> None:
    from eyegrasp.zenoh_session import open_session, wait_for_matching

    s = Served(cell_config({"ros2_key": "eyegrasp/object_cloud"}))
    got: list[bytes] = []
    done = threading.Event()
    try:
        with open_session(s.cell.zenoh, "orchestrator") as z:
            def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
                got.append(sample.payload.to_bytes())
                done.set()

            sub = z.declare_subscriber("eyegrasp/object_cloud", on_sample)
            probe = s.ctx.zenoh().declare_publisher("eyegrasp/object_cloud")
            assert wait_for_matching(probe, 10.0)
            probe.undeclare()
            resp = s.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
            assert done.wait(10.0)
            xyz, frame_id, _ = pointcloud2_from_cdr(got[0])
            sent = np.frombuffer(resp.objects[0].cloud.xyz, "<f4").reshape(-1, 3)
            np.testing.assert_array_equal(xyz, sent)
            assert frame_id == "base"
            sub.undeclare()
    finally:
        s.close()


def test_frame_cloud_stream() -> None:
    from eyegrasp import convert
    from eyegrasp.zenoh_session import key, open_session, wait_for_matching

    s = Served(cell_config({"publish_frame_cloud": True, "frame_cloud_stride": 4}))
    got: list[bytes] = []
    done = threading.Event()
    try:
        k = key(s.cell.name, "perception", "frame_cloud", "latest")
        with open_session(s.cell.zenoh, "orchestrator") as z:
            def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
                got.append(sample.payload.to_bytes())
                done.set()

            sub = z.declare_subscriber(k, on_sample)
            probe = s.ctx.zenoh().declare_publisher(k)
            assert wait_for_matching(probe, 10.0)
            probe.undeclare()
            s.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
            assert done.wait(10.0)
            from eyegrasp.v1 import common_pb2

            msg = common_pb2.PointCloud.FromString(got[0])
            xyz = convert.cloud_from_proto(msg, expected_frame="base")
            assert len(xyz) == (640 // 4) * (480 // 4)   # the fake table fills the view
            assert len(msg.rgb) == 3 * len(xyz)
            # most of the view is the table top at z = 0 (exact analytic depth)
            assert np.mean(np.abs(xyz[:, 2]) < 1e-5) > 0.8
            sub.undeclare()
    finally:
        s.close()


def test_shm_provider_publishing_path() -> None:
    """The optional ShmProvider path delivers the same bytes."""
    from eyegrasp.v1 import perception_pb2 as pb
    from eyegrasp.zenoh_session import key, open_session, wait_for_matching
    from services.perception.core import ObjectCloudResult
    from services.perception.detectors.base import Detection
    from services.perception.publish import ZenohCloudPublisher

    cell = cell_config()
    got: list[bytes] = []
    done = threading.Event()
    with open_session(cell.zenoh, "perception") as a, open_session(cell.zenoh, "orchestrator") as b:
        pub = ZenohCloudPublisher(a, cell.name, shared_memory=True)
        assert pub._shm is not None  # the provider path, not the bytes fallback

        def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
            got.append(sample.payload.to_bytes())
            done.set()

        sub = b.declare_subscriber(key(cell.name, "perception", "cloud", "latest"), on_sample)
        assert wait_for_matching(pub.latest, 10.0)
        xyz = np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32)
        obj = ObjectCloudResult("t-0-0", Detection((0, 0, 1, 1), "ball", 1.0, "ball", "x"), xyz,
                                xyz.mean(0), 3000, None, 0.0, 0)
        pub([obj])
        assert done.wait(10.0)
        msg = pb.ObjectCloud.FromString(got[0])
        assert msg.cloud_id == "t-0-0" and msg.cloud.xyz == xyz.tobytes()
        sub.undeclare()
        pub.close()
