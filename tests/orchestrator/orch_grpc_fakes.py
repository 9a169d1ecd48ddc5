"""Scripted servicers of the gRPC contracts (sim, arm, gripper, perception, predictor),
served in-process through the real chassis (eyegrasp.service.create_server)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import grpc
import numpy as np
from orch_scripted import GRASP_Q, T_FLANGE_TCP, poses

from eyegrasp import channels, convert
from eyegrasp.errors import FailedPrecondition
from eyegrasp.service import Bundle, create_server, service_name
from eyegrasp.v1 import (
    arm_pb2,
    arm_pb2_grpc,
    common_pb2,
    gripper_pb2,
    gripper_pb2_grpc,
    perception_pb2,
    perception_pb2_grpc,
    predictor_pb2,
    predictor_pb2_grpc,
    sim_pb2,
    sim_pb2_grpc,
)
from orchestrator.grasping import tcp_of


@dataclass
class Script:
    hang: set[str] = field(default_factory=set)  # method names that block until cancelled
    fail: dict[str, Exception] = field(default_factory=dict)
    calls: list[str] = field(default_factory=list)
    cancelled: list[str] = field(default_factory=list)
    holding: bool = True
    lock: threading.Lock = field(default_factory=threading.Lock)

    def enter(self, name: str, context: grpc.ServicerContext) -> None:
        with self.lock:
            self.calls.append(name)
        if name in self.fail:
            raise self.fail[name]
        if name in self.hang:
            done = threading.Event()
            context.add_callback(done.set)  # fires when the RPC ends (cancel/deadline)
            done.wait(30)
            with self.lock:
                self.cancelled.append(name)
            raise FailedPrecondition(f"{name} was cancelled")


class Arm(arm_pb2_grpc.ArmServiceServicer):
    def __init__(self, s: Script) -> None:
        self.s, self.q = s, poses().home.copy()

    def _state(self) -> arm_pb2.ArmState:
        return arm_pb2.ArmState(joints=convert.joints_to_proto(self.q), backend="scripted",
                                tcp=convert.pose_to_proto(tcp_of(self.q, T_FLANGE_TCP)))

    def MoveJ(self, request, context):
        self.s.enter("MoveJ", context)
        self.q = convert.joints_from_values(request.q)
        return arm_pb2.MotionResult(state=self._state(), reached=True, duration=1.0)

    def MoveL(self, request, context):
        self.s.enter("MoveL", context)
        return arm_pb2.MotionResult(state=self._state(), reached=True, duration=0.5)

    def Stop(self, request, context):
        self.s.enter("Stop", context)
        return self._state()


class Gripper(gripper_pb2_grpc.GripperServiceServicer):
    def __init__(self, s: Script) -> None:
        self.s, self.closed = s, False

    def _state(self) -> gripper_pb2.GripperState:
        held = self.closed and self.s.holding
        return gripper_pb2.GripperState(kind=common_pb2.GRIPPER_KIND_TWO_FINGER, holding=held,
                                        position=0.6 if held else (1.0 if self.closed else 0.0))

    def Open(self, request, context):
        self.s.enter("Open", context)
        self.closed = False
        return self._state()

    def Close(self, request, context):
        self.s.enter("Close", context)
        self.closed = True
        return self._state()

    def GetState(self, request, context):
        self.s.enter("GetState", context)
        return self._state()


class Perception(perception_pb2_grpc.PerceptionServiceServicer):
    def __init__(self, s: Script) -> None:
        self.s = s
        self.requests: list[Any] = []

    def Capture(self, request, context):
        self.s.enter("Capture", context)
        xyz = np.random.default_rng(1).normal([-0.6, -0.1, 0.05], 0.02, (3000, 3))
        obj = perception_pb2.ObjectCloud(
            cloud_id="cloud-1", cloud=convert.cloud_to_proto(xyz, "base"),
            detection=perception_pb2.Detection(object_class=request.object_class, score=0.9),
            centroid=convert.vector_to_proto(xyz.mean(0)), raw_points=8000)
        self.requests.append(request)
        resp = perception_pb2.CaptureResponse(objects=[obj])
        if request.include_neighbours:  # a neighbour 15 cm away
            nb = xyz[:500] + np.array([0.15, 0.0, 0.0])
            resp.neighbours.append(perception_pb2.ObjectCloud(
                cloud_id="cloud-1-n0", cloud=convert.cloud_to_proto(nb, "base"),
                detection=perception_pb2.Detection(object_class=4, score=0.8),
                centroid=convert.vector_to_proto(nb.mean(0)), raw_points=2000))
        return resp


class Predictor(predictor_pb2_grpc.PredictorServiceServicer):
    def __init__(self, s: Script) -> None:
        self.s = s
        self.requests: list[Any] = []

    def Predict(self, request, context):
        self.s.enter("Predict", context)
        self.requests.append(request)
        convert.cloud_from_proto(request.cloud, expected_frame="base")
        return predictor_pb2.Prediction(
            joints=convert.joints_to_proto(GRASP_Q), model_id="cnn/bottle/two_finger@test",
            tcp=convert.pose_to_proto(tcp_of(GRASP_Q, T_FLANGE_TCP)),
            model=request.model or predictor_pb2.MODEL_KIND_CNN,
            validation=predictor_pb2.Validation(ok=True))


class Sim(sim_pb2_grpc.SimServiceServicer):
    def __init__(self, s: Script, gripper: Gripper) -> None:
        self.s, self.gripper = s, gripper

    def Reset(self, request, context):
        self.s.enter("Reset", context)
        p = poses()
        target = np.eye(4)
        target[:3, 3] = [-0.6, -0.1, 0.05]
        return sim_pb2.SceneInfo(
            seed=request.seed, hand=request.hand,
            objects=[sim_pb2.SceneObject(name="target", catalogue=request.object,
                                         pose=convert.pose_to_proto(target))],
            home_joints=convert.joints_to_proto(p.home),
            observe_joints=convert.joints_to_proto(p.observe),
            place_joints=convert.joints_to_proto(p.place),
            T_flange_tcp=convert.pose_to_proto(T_FLANGE_TCP), table_height=0.0,
            workspace_min=convert.vector_to_proto([-1.0, -1.0, -0.1]),
            workspace_max=convert.vector_to_proto([1.0, 1.0, 1.0]))

    def PlanGrasp(self, request, context):
        self.s.enter("PlanGrasp", context)
        return sim_pb2.GraspPlan(grasp=convert.joints_to_proto(GRASP_Q), strategy="top-down",
                                 grasp_tcp=convert.pose_to_proto(tcp_of(GRASP_Q, T_FLANGE_TCP)))

    def Judge(self, request, context):
        self.s.enter("Judge", context)
        calls = self.s.calls
        closed_at = max((i for i, c in enumerate(calls) if c == "Close"), default=None)
        lifted = closed_at is not None and "MoveL" in calls[closed_at:] \
            and "MoveL" not in self.s.cancelled
        ok = self.s.holding and lifted
        return sim_pb2.JudgeResult(grasp_success=ok, place_success=ok, max_lift=0.15 if ok else 0,
                                   reason="" if ok else "object not lifted")

    def Step(self, request, context):
        self.s.enter("Step", context)
        return sim_pb2.SimStepResponse(sim_time=request.duration)

    def Capture(self, request, context):
        self.s.enter("SimCapture", context)
        return common_pb2.RGBDFrame(rgb=convert.image_to_proto(np.zeros((6, 8, 3), np.uint8), "rgb8"))


class FakeServers:
    """All five scripted services on port 0; ``channels`` for ``GrpcCell``."""

    def __init__(self) -> None:
        self.script = Script()
        g = Gripper(self.script)
        self.predictor = Predictor(self.script)
        self.perception = Perception(self.script)
        specs = {
            "arm": (arm_pb2_grpc.add_ArmServiceServicer_to_server, Arm(self.script),
                    service_name(arm_pb2, "ArmService")),
            "gripper": (gripper_pb2_grpc.add_GripperServiceServicer_to_server, g,
                        service_name(gripper_pb2, "GripperService")),
            "perception": (perception_pb2_grpc.add_PerceptionServiceServicer_to_server,
                           self.perception,
                           service_name(perception_pb2, "PerceptionService")),
            "predictor": (predictor_pb2_grpc.add_PredictorServiceServicer_to_server,
                          self.predictor, service_name(predictor_pb2, "PredictorService")),
            "sim": (sim_pb2_grpc.add_SimServiceServicer_to_server, Sim(self.script, g),
                    service_name(sim_pb2, "SimService")),
        }
        self.servers: dict[str, grpc.Server] = {}
        self.addresses: dict[str, str] = {}
        for name, (add, servicer, full) in specs.items():
            server, port, health = create_server("127.0.0.1:0", Bundle([(add, servicer)], [full]))
            health.set_serving(True)
            self.servers[name] = server
            self.addresses[name] = f"127.0.0.1:{port}"

    def channels(self) -> dict[str, grpc.Channel]:
        return {n: channels.channel(a) for n, a in self.addresses.items()}

    def stop(self) -> None:
        for s in self.servers.values():
            s.stop(0).wait()
