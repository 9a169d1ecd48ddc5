"""A stand-in for the sim service that speaks its real gRPC contract (SimService
GetScene / Capture) with exact analytic frames, so the perception ``sim`` source is
tested over the wire without MuJoCo."""

from __future__ import annotations

from eyegrasp import convert
from eyegrasp.errors import InvalidArgument
from eyegrasp.service import Bundle, create_server, service_name
from eyegrasp.v1 import sim_pb2, sim_pb2_grpc
from services.perception.frame_proto import CLASS_TO_PROTO, frame_to_proto
from services.perception.synthetic import tabletop_scene


class FakeSim(sim_pb2_grpc.SimServiceServicer):
    def __init__(self, seed: int = 0, n_objects: int = 2) -> None:
        self.frame, self.shapes = tabletop_scene(seed, n_objects)
        self.captures = 0

    def GetScene(self, request, context):  # type: ignore[no-untyped-def]
        info = sim_pb2.SceneInfo(seed=0, table_height=0.0,
                                 workspace_min=convert.vector_to_proto([0.2, -0.4, -0.1]),
                                 workspace_max=convert.vector_to_proto([0.9, 0.4, 0.6]))
        for sid, lab in self.frame.seg_labels.items():
            info.objects.add(name=lab.name, catalogue=lab.catalogue,
                             object_class=CLASS_TO_PROTO[lab.object_class], segmentation_id=sid)
        return info

    def Capture(self, request, context):  # type: ignore[no-untyped-def]
        if request.camera not in ("", "wrist"):
            raise InvalidArgument(f"unknown camera {request.camera!r}; cameras: wrist, overview")
        self.captures += 1
        msg = frame_to_proto(self.frame)
        msg.source = "sim"
        if not request.segmentation:
            msg.ClearField("segmentation")
        return msg


def serve_fake_sim(seed: int = 0, n_objects: int = 2, port: int = 0):  # type: ignore[no-untyped-def]
    sim = FakeSim(seed, n_objects)
    bundle = Bundle(servicers=[(sim_pb2_grpc.add_SimServiceServicer_to_server, sim)],
                    service_names=[service_name(sim_pb2, "SimService")])
    server, port, health = create_server(f"127.0.0.1:{port}", bundle)
    health.set_serving(True)
    return sim, server, port, health

