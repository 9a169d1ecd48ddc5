"""The ``sim`` source over the sim service's real gRPC contract (a fake sim server),
health transitions, and UNAVAILABLE when the sim is down."""

from __future__ import annotations

import threading

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from eyegrasp import convert
from eyegrasp.v1 import perception_pb2
from tests.perception.conftest import Served, cell_config
from tests.perception.fake_sim import serve_fake_sim


def wait_health(served: Served, want: int, timeout: float = 10.0) -> bool:
    """Follow our own health Watch stream until it reports ``want``."""
    stub = health_pb2_grpc.HealthStub(served.channel)
    try:
        for r in stub.Watch(health_pb2.HealthCheckRequest(service=""), timeout=timeout):
            if r.status == want:
                return True
    except grpc.RpcError:
        return False
    return False


def test_sim_source_clouds_match_the_shapes() -> None:
    sim, sim_server, port, _ = serve_fake_sim(seed=4, n_objects=2)
    served = Served(cell_config(backend="sim", zenoh=False,
                                sim_address=f"127.0.0.1:{port}"))
    try:
        assert wait_health(served, health_pb2.HealthCheckResponse.SERVING)
        resp = served.stub.Capture(perception_pb2.CaptureRequest(seed=0), timeout=20)
        assert len(resp.objects) == 2 and sim.captures == 1
        for obj in resp.objects:
            xyz = convert.cloud_from_proto(obj.cloud)
            assert obj.detection.label in ("ball", "bottle", "bowl")  # from GetScene
            assert obj.detection.object_name.startswith("obj")
            # every point lies on one of the analytic shapes: nearest-shape distance
            d = np.min([_dist(s, xyz) for s in sim.shapes], axis=0)
            assert d.max() < 1e-5
        # the chop box came from the scene: z >= table + 5 mm clearance
        assert min(convert.cloud_from_proto(o.cloud)[:, 2].min() for o in resp.objects) >= 0.005
    finally:
        served.close()
        sim_server.stop(None)


def _dist(shape, P):  # type: ignore[no-untyped-def]
    from services.perception.synthetic import Bowl, Sphere

    if isinstance(shape, Sphere | Bowl):
        return np.abs(np.linalg.norm(P - np.array(shape.centre), axis=1) - shape.radius)
    r = np.linalg.norm(P[:, :2] - np.array(shape.centre_xy), axis=1)
    side = np.abs(r - shape.radius) + np.maximum(0, P[:, 2] - shape.z1)
    cap = np.abs(P[:, 2] - shape.z1) + np.maximum(0, r - shape.radius)
    return np.minimum(side, cap)


def test_unknown_camera_is_invalid_argument() -> None:
    _sim, sim_server, port, _ = serve_fake_sim()
    served = Served(cell_config({"camera": "ceiling"}, backend="sim", zenoh=False,
                                sim_address=f"127.0.0.1:{port}"))
    try:
        with pytest.raises(grpc.RpcError) as e:
            served.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "unknown camera 'ceiling'" in e.value.details()
    finally:
        served.close()
        sim_server.stop(None)


def test_sim_down_gives_unavailable_and_not_serving() -> None:
    _sim, sim_server, port, _ = serve_fake_sim()
    served = Served(cell_config({"timeout_s": 2.0}, backend="sim", zenoh=False,
                                sim_address=f"127.0.0.1:{port}"))
    try:
        assert wait_health(served, health_pb2.HealthCheckResponse.SERVING)
        served.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
        down = threading.Event()

        def watch() -> None:
            if wait_health(served, health_pb2.HealthCheckResponse.NOT_SERVING):
                down.set()

        t = threading.Thread(target=watch)
        t.start()
        sim_server.stop(None).wait()
        with pytest.raises(grpc.RpcError) as e:
            served.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE
        assert down.wait(10.0)
        t.join()
        # the sim comes back on the same port: health returns to SERVING by itself
        sim2, server2, _, _ = serve_fake_sim(port=port)
        try:
            assert wait_health(served, health_pb2.HealthCheckResponse.SERVING, timeout=20)
            served.stub.Capture(perception_pb2.CaptureRequest(), timeout=20)
            assert sim2.captures == 1
        finally:
            server2.stop(None)
    finally:
        served.close()
        sim_server.stop(None)
