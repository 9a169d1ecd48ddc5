"""Two Zenoh peers on loopback, no router, no scouting, exchange a point cloud."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
import zenoh

from eyegrasp.config import ConfigError, ZenohConfig
from eyegrasp.convert import cloud_from_proto, cloud_to_proto
from eyegrasp.v1 import common_pb2
from eyegrasp.zenoh_session import config_json, key, key_pattern, open_session, wait_for_matching


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_key_expressions() -> None:
    assert key("sim", "perception", "cloud", "c1") == "eyegrasp/sim/perception/cloud/c1"
    assert key_pattern("sim", "perception", "cloud", "*") == "eyegrasp/sim/perception/cloud/*"
    for bad in ["", "a/b", "*", "x$"]:
        with pytest.raises(ConfigError):
            key("sim", bad)


def test_config_is_loopback_peer_mesh_without_scouting() -> None:
    z = ZenohConfig(endpoints={"a": "tcp/127.0.0.1:1", "b": "tcp/127.0.0.1:2", "c": "tcp/127.0.0.1:3"})
    cfg = config_json(z, "b")
    assert cfg["mode"] == "peer"
    assert cfg["listen"]["endpoints"] == ["tcp/127.0.0.1:2"]
    assert cfg["connect"]["endpoints"] == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:3"]
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["scouting"]["gossip"]["enabled"] is False
    with pytest.raises(ConfigError, match="needs a router"):
        config_json(ZenohConfig(mode="client"), None)


def test_two_peers_exchange_a_point_cloud() -> None:
    z = ZenohConfig(endpoints={"pub": f"tcp/127.0.0.1:{free_port()}", "sub": f"tcp/127.0.0.1:{free_port()}"})
    cloud = np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32)
    got: list[bytes] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        got.append(sample.payload.to_bytes())
        arrived.set()

    with open_session(z, "pub") as a, open_session(z, "sub") as b:
        k = key("test", "perception", "cloud", "c1")
        sub = b.declare_subscriber(key_pattern("test", "perception", "cloud", "*"), on_sample)
        pub = a.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for_matching(pub, timeout=10)
        pub.put(cloud_to_proto(cloud, "base", 1.5).SerializeToString())
        assert arrived.wait(10)
        sub.undeclare()
    msg = common_pb2.PointCloud.FromString(got[0])
    assert msg.header.frame_id == "base" and msg.header.stamp == 1.5
    np.testing.assert_array_equal(cloud_from_proto(msg), cloud)
