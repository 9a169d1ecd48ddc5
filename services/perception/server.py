"""gRPC servicer of the perception service: proto <-> numpy, no logic.

``build(ctx)`` wires source, detector, pipeline and the Zenoh publisher from the
``[services.perception.options]`` table (:class:`PerceptionOptions`). Health is
NOT_SERVING until the source is ready; with the ``sim`` source a watcher follows
the sim service's own health stream (no polling) and a capture that finds the sim
down turns health to NOT_SERVING and answers UNAVAILABLE.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from eyegrasp import convert
from eyegrasp.errors import Unavailable
from eyegrasp.service import Bundle, Health, ServiceContext, service_name
from eyegrasp.v1 import perception_pb2, perception_pb2_grpc
from services.perception.core import Perception
from services.perception.factory import make_detector, make_source
from services.perception.frame_proto import (
    class_from_proto,
    detection_to_proto,
    frame_to_proto,
    object_cloud_to_proto,
)
from services.perception.options import PerceptionOptions

log = logging.getLogger(__name__)


class PerceptionServicer(perception_pb2_grpc.PerceptionServiceServicer):
    def __init__(self, engine: Perception, health: Health) -> None:
        self.engine = engine
        self.health = health

    def Capture(self, request: perception_pb2.CaptureRequest,
                context: grpc.ServicerContext) -> perception_pb2.CaptureResponse:
        cls = class_from_proto(request.object_class)
        seed = request.seed if request.HasField("seed") else None
        try:
            res = self.engine.capture(cls, request.num_points or None, seed,
                                      publish=not request.no_publish,
                                      object_name=request.object_name,
                                      max_objects=request.max_objects,
                                      include_neighbours=request.include_neighbours)
        except Unavailable:
            self.health.set_serving(False)
            raise
        self.health.set_serving(True)
        resp = perception_pb2.CaptureResponse(
            header=convert.header("base", res.frame.stamp, res.frame.seq),
            capture_time=res.capture_time, process_time=res.process_time)
        resp.objects.extend(object_cloud_to_proto(o) for o in res.objects)
        resp.neighbours.extend(object_cloud_to_proto(o) for o in res.neighbours)
        resp.skipped.extend(perception_pb2.SkippedDetection(detection=detection_to_proto(d),
                                                            reason=r) for d, r in res.skipped)
        if request.include_frame:
            resp.frame.CopyFrom(frame_to_proto(res.frame))
        return resp

    def GetCloud(self, request: perception_pb2.GetCloudRequest,
                 context: grpc.ServicerContext) -> perception_pb2.ObjectCloud:
        return object_cloud_to_proto(self.engine.get(request.cloud_id))


class SimHealthWatcher:
    """Follows the sim service's health Watch stream: our health mirrors it."""

    def __init__(self, channel: grpc.Channel, health: Health) -> None:
        self.stub = health_pb2_grpc.HealthStub(channel)
        self.health = health
        self._stop = threading.Event()
        self._call: Any = None
        self._thread = threading.Thread(target=self._run, name="sim-health", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._call = self.stub.Watch(health_pb2.HealthCheckRequest(service=""),
                                             wait_for_ready=True)
                for resp in self._call:
                    self.health.set_serving(resp.status == health_pb2.HealthCheckResponse.SERVING)
            except grpc.RpcError as e:
                if self._stop.is_set():
                    return
                self.health.set_serving(False)
                log.info("sim health stream ended (%s); waiting for the sim", e.code())
                self._stop.wait(0.2)  # back-off before reconnecting, not synchronisation

    def close(self) -> None:
        self._stop.set()
        if self._call is not None:
            self._call.cancel()
        self._thread.join(timeout=2.0)


def build(ctx: ServiceContext) -> Bundle:
    opts = ctx.options(PerceptionOptions)
    kind = opts.source or ctx.config.backend
    on_stop = []
    sim_channel = None
    if kind == "sim":
        sim_channel = ctx.channel_to("sim")
    arm_joints = None
    if kind == "realsense":
        from services.perception.cli import arm_joints_fn

        arm_joints = arm_joints_fn(ctx.channel_to("arm"), opts.timeout_s)
    source = make_source(kind, opts, sim_channel=sim_channel,
                         sim_address=ctx.address_of("sim") if kind == "sim" else "",
                         arm_joints=arm_joints)
    engine = Perception(source, make_detector(opts), opts.cloud_params(), opts.cache_size,
                        opts.chop_from_scene)
    if opts.publish and ctx.cell.zenoh.enabled:
        from services.perception.publish import ZenohCloudPublisher

        pub = ZenohCloudPublisher(ctx.zenoh(), ctx.cell.name, opts.ros2_key, engine.get)
        engine.publishers.append(pub)
        on_stop.append(pub.close)
        if opts.publish_frame_cloud:
            from services.perception.publish import ZenohFramePublisher

            fpub = ZenohFramePublisher(ctx.zenoh(), ctx.cell.name, opts.frame_cloud_stride)
            engine.frame_publishers.append(fpub)
            on_stop.append(fpub.close)
    if sim_channel is not None:
        watcher = SimHealthWatcher(sim_channel, ctx.health)
        on_stop.insert(0, watcher.close)
    else:
        ctx.health.set_serving(True)  # in-process / file / device opened in make_source
    on_stop.append(engine.close)
    servicer = PerceptionServicer(engine, ctx.health)
    return Bundle(
        servicers=[(perception_pb2_grpc.add_PerceptionServiceServicer_to_server, servicer)],
        service_names=[service_name(perception_pb2, "PerceptionService")],
        on_stop=on_stop)
