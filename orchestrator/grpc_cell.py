"""The ``Cell`` over the services' gRPC contracts (protos/eyegrasp/v1).

Every method starts a ``stub.Method.future(request, timeout=...)`` call (so every call
carries a deadline) and returns a ``FutureCall`` that converts the reply to the plain
types of ``orchestrator.cell`` and maps ``grpc.RpcError`` to ``CallError`` by
``RpcError.code()``. The same class drives the in-process fakes (servers on port 0 in
tests) and the simulated cell across processes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import grpc
import numpy as np

from eyegrasp import convert
from eyegrasp.convert import CLASS_FROM_PROTO, CLASS_TO_PROTO, MODEL_KIND_TO_PROTO
from eyegrasp.errors import EyegraspError
from eyegrasp.hands import HAND_NAMES, HAND_TO_PROTO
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
from eyegrasp.vocabulary import DEFAULT_MODEL, TWO_FINGER
from orchestrator.calls import CallError, DoneCall, FutureCall
from orchestrator.cell import (
    CellPoses,
    CloudReading,
    GraspProposal,
    GripperReading,
    JudgeReading,
    Motion,
    TrialSpec,
)

HAND_FROM_PROTO = HAND_NAMES
MODEL_TO_PROTO = {DEFAULT_MODEL: predictor_pb2.MODEL_KIND_UNSPECIFIED, **MODEL_KIND_TO_PROTO}

SERVICES = ("sim", "arm", "gripper", "perception", "predictor")


def map_error(name: str, exc: BaseException) -> CallError:
    if isinstance(exc, CallError):
        return exc
    if isinstance(exc, grpc.FutureCancelledError):
        return CallError(name, "CANCELLED", "cancelled by the orchestrator")
    if isinstance(exc, grpc.RpcError):
        code = exc.code() if hasattr(exc, "code") else None
        details = exc.details() if hasattr(exc, "details") else str(exc)
        return CallError(name, code.name if code is not None else "UNKNOWN", details or "")
    if isinstance(exc, EyegraspError | ValueError):  # a reply that does not convert
        return CallError(name, "INTERNAL", f"bad reply: {exc}")
    return CallError(name, "INTERNAL", repr(exc))


def _checked(name: str, fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """Reply converters raise CallError(INTERNAL) on malformed replies."""
    def convert_reply(reply: Any) -> Any:
        try:
            return fn(reply)
        except CallError:
            raise
        except (EyegraspError, ValueError, KeyError, IndexError) as exc:
            raise CallError(name, "INTERNAL", f"malformed reply: {exc}") from exc
    return convert_reply


def _motion(r: arm_pb2.MotionResult) -> Motion:
    q = convert.joints_from_proto(r.state.joints) if r.state.joints.position else np.full(6, np.nan)
    return Motion(reached=bool(r.reached), reason=r.reason, duration=float(r.duration), q=q)


def _gripper(s: gripper_pb2.GripperState) -> GripperReading:
    return GripperReading(holding=bool(s.holding), position=float(s.position), fault=s.fault)


def poses_from_scene(scene: sim_pb2.SceneInfo) -> CellPoses:
    return CellPoses(
        home=convert.joints_from_proto(scene.home_joints),
        observe=convert.joints_from_proto(scene.observe_joints),
        place=convert.joints_from_proto(scene.place_joints),
        T_flange_tcp=convert.pose_from_proto(scene.T_flange_tcp),
        table_height=float(scene.table_height),
        hand=HAND_FROM_PROTO.get(scene.hand, TWO_FINGER),
        workspace_min=convert.vector_from_proto(scene.workspace_min),
        workspace_max=convert.vector_from_proto(scene.workspace_max),
        T_base_target=next((convert.pose_from_proto(o.pose) for o in scene.objects
                            if o.name == "target"), None),
        T_base_place=convert.pose_from_proto(scene.place_pose)
        if scene.HasField("place_pose") else None,
        seed=int(scene.seed),
    )


def _cloud(name: str, object_class: str | None
           ) -> Callable[[perception_pb2.CaptureResponse], CloudReading]:
    """The best detection of ``object_class`` (None = any): highest score first."""
    def conv(r: perception_pb2.CaptureResponse) -> CloudReading:
        objs = list(r.objects)
        if object_class is not None:
            objs = [o for o in objs if o.detection.object_class == CLASS_TO_PROTO[object_class]]
        if not objs:
            raise CallError(name, "FAILED_PRECONDITION", f"no {object_class or 'object'} detected")
        best = max(objs, key=lambda o: o.detection.score)
        xyz = convert.cloud_from_proto(best.cloud, expected_frame="base")
        # every other detection is a neighbour to keep clear of (the response's
        # neighbours and the other objects of the class)
        others = [o for o in list(r.objects) + list(r.neighbours) if o.cloud_id != best.cloud_id]
        neighbours = tuple(convert.cloud_from_proto(o.cloud, expected_frame="base") for o in others)
        return CloudReading(cloud_id=best.cloud_id, xyz=xyz,
                            object_class=CLASS_FROM_PROTO.get(best.detection.object_class, "other"),
                            centroid=convert.vector_from_proto(best.centroid),
                            raw_points=int(best.raw_points), score=float(best.detection.score),
                            detector=best.detection.detector, neighbours=neighbours)
    return conv


def _prediction(p: predictor_pb2.Prediction) -> GraspProposal:
    tcp = convert.pose_from_proto(p.tcp) if p.HasField("tcp") else None
    # the grip mode the network predicted with the joints (UNSPECIFIED: no head -> close)
    return GraspProposal(grasp=convert.joints_from_proto(p.joints), source=p.model_id or "predictor",
                         ok=bool(p.validation.ok), reasons=tuple(p.validation.reasons), tcp=tcp,
                         inference_time=float(p.inference_time),
                         grip_by_opening=p.grip_mode == predictor_pb2.GRIP_MODE_OPEN)


def _plan(g: sim_pb2.GraspPlan) -> GraspProposal:
    def opt(js: common_pb2.JointState) -> np.ndarray | None:
        return convert.joints_from_proto(js) if js.position else None

    return GraspProposal(grasp=convert.joints_from_proto(g.grasp),
                         source=f"oracle:{g.strategy or 'plan'}", ok=True,
                         tcp=convert.pose_from_proto(g.grasp_tcp), pregrasp=opt(g.pregrasp),
                         close_force=float(g.close_force), place_above=opt(g.place_above),
                         place=opt(g.place), grip_by_opening=bool(g.grip_by_opening))


def _judge(j: sim_pb2.JudgeResult) -> JudgeReading:
    return JudgeReading(grasp_success=bool(j.grasp_success), place_success=bool(j.place_success),
                        max_lift=float(j.max_lift), reason=j.reason)


class GrpcCell:
    """``Cell`` over gRPC channels, one per service (``channels`` maps service name to a
    ``grpc.Channel``; ``sim`` may be missing on hardware: reset/plan/judge/overview then
    answer UNIMPLEMENTED)."""

    def __init__(self, channels: dict[str, grpc.Channel], *,
                 send_cloud: bool = True, direct_sim: bool = False,
                 settle_s: float = 0.0) -> None:
        needed = ("sim", "perception") if direct_sim else ("arm", "gripper", "perception")
        missing = [n for n in needed if n not in channels]
        if missing:
            raise ValueError(f"GrpcCell needs channels for {missing}")
        self.channels = channels
        self._factory: Callable[[str], grpc.Channel] | None = None
        self._addresses: dict[str, str] = {}
        self.send_cloud = send_cloud
        # direct_sim: arm and gripper commands go straight to the SimService (same
        # semantics, one hop less), e.g. for data collection with an in-process sim.
        self.direct_sim = direct_sim
        # Sim cells: after each arm motion, advance the sim by settle_s (SimService.Step)
        # so the servoed arm comes to rest before the next command (the sim returns a
        # motion once |qd| < 0.02 rad/s and holds time still between calls, while the
        # arm service refuses a new motion above 0.01 rad/s). 0 = off.
        self.settle_s = settle_s
        self._stubs(channels)

    def _stubs(self, channels: dict[str, grpc.Channel]) -> None:
        self.channels = channels
        self.arm = arm_pb2_grpc.ArmServiceStub(channels["arm"]) if "arm" in channels else None
        self.gripper = (gripper_pb2_grpc.GripperServiceStub(channels["gripper"])
                        if "gripper" in channels else None)
        self.perception = perception_pb2_grpc.PerceptionServiceStub(channels["perception"])
        self.predictor = (predictor_pb2_grpc.PredictorServiceStub(channels["predictor"])
                          if "predictor" in channels else None)
        self.sim = sim_pb2_grpc.SimServiceStub(channels["sim"]) if "sim" in channels else None

    @classmethod
    def from_config(cls, cell: Any, **kw: Any) -> GrpcCell:
        """Channels to the services of an ``eyegrasp.config.CellConfig`` (TLS as configured)."""
        from eyegrasp.service import channel

        addresses = {n: cell.address_of(n) for n in SERVICES
                     if n in cell.services and cell.services[n].enabled}

        def factory(address: str) -> grpc.Channel:
            return channel(address, cell)

        obj = cls({n: factory(a) for n, a in addresses.items()}, **kw)
        obj._factory, obj._addresses = factory, addresses
        return obj

    def reconnect(self) -> None:
        """Fresh channels (after a service restart a channel may sit in its reconnect
        backoff for seconds, failing calls fast with UNAVAILABLE)."""
        if self._factory is None:
            return
        old = self.channels
        self._stubs({n: self._factory(a) for n, a in self._addresses.items()})
        for ch in old.values():
            ch.close()

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()

    def _start(self, name: str, method: Any, request: Any, timeout: float,
               conv: Callable[[Any], Any]) -> FutureCall[Any]:
        fut = method.future(request, timeout=max(0.001, timeout))
        return FutureCall(name, fut, _checked(name, conv), map_error)

    def _sim_only(self, name: str) -> DoneCall[Any] | None:
        if self.sim is None:
            return DoneCall(name, error=CallError(name, "UNIMPLEMENTED",
                                                  "this cell has no simulator"))
        return None

    # --- Cell ---------------------------------------------------------------------------
    def reset(self, spec: TrialSpec, *, timeout: float):
        if (no := self._sim_only("sim.Reset")) is not None:
            return no
        req = sim_pb2.ResetRequest(seed=spec.seed, hand=HAND_TO_PROTO[spec.hand],
                                   depth_noise=spec.depth_noise, distractors=spec.distractors)
        if spec.user is None:
            req.object = spec.sim_object
        else:  # a user's mesh (objects file): decomposed ahead, in the parent (objects_file)
            u = spec.user
            req.spec.objects.add(name="mesh", mesh_path=u.mesh, scale=u.scale, mass=u.mass,
                                 object_class=CLASS_TO_PROTO[u.object_class], up_axis=u.up)
        # captures of this trial sample their cloud from the trial's seed, not from the
        # perception service's capture count: a trial is then a function of its spec,
        # whichever worker runs it after whichever others (engines, orchestrator/engines.py)
        self._trial_seed, self._captures = int(spec.seed), 0
        return self._start("sim.Reset", self.sim.Reset, req, timeout, poses_from_scene)

    def _settled(self, name: str, method: Any, request: Any, timeout: float) -> FutureCall[Any]:
        """The motion, then (sim cells with settle_s > 0) a SimService.Step; the call
        finishes with the motion's result once both are done."""
        fut = method.future(request, timeout=max(0.001, timeout))
        if self.sim is None or self.settle_s <= 0:
            return FutureCall(name, fut, _checked(name, _motion), map_error)
        import concurrent.futures

        t_end = time.monotonic() + timeout
        done: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def after_motion(f: Any) -> None:
            if f.cancelled():
                done.set_exception(grpc.FutureCancelledError())
                return
            if f.exception() is not None:
                done.set_exception(f.exception())
                return
            step = self.sim.Step.future(sim_pb2.SimStepRequest(duration=self.settle_s),
                                        timeout=max(0.001, t_end - time.monotonic()))
            step.add_done_callback(lambda _s: done.set_result(f.result()))

        fut.add_done_callback(after_motion)
        call = FutureCall(name, done, _checked(name, _motion), map_error)
        call.cancel = fut.cancel  # type: ignore[method-assign]  # cancelling stops the arm
        return call

    def move_j(self, q: np.ndarray, *, timeout: float):
        req = arm_pb2.MoveJRequest(q=[float(v) for v in q])
        if self.direct_sim:
            return self._start("sim.ArmMoveJ", self.sim.ArmMoveJ, req, timeout, _motion)
        return self._settled("arm.MoveJ", self.arm.MoveJ, req, timeout)

    def move_l(self, T_base_tcp: np.ndarray, *, timeout: float):
        req = arm_pb2.MoveLRequest(pose=convert.pose_to_proto(T_base_tcp))
        if self.direct_sim:
            return self._start("sim.ArmMoveL", self.sim.ArmMoveL, req, timeout, _motion)
        return self._settled("arm.MoveL", self.arm.MoveL, req, timeout)

    def stop_arm(self, *, timeout: float):
        conv = (lambda s: convert.joints_from_proto(s.joints))  # noqa: E731
        if self.direct_sim:
            return self._start("sim.ArmStop", self.sim.ArmStop, arm_pb2.StopRequest(), timeout,
                               conv)
        return self._start("arm.Stop", self.arm.Stop, arm_pb2.StopRequest(), timeout, conv)

    def _sim_gripper(self, name: str, action: int, timeout: float, force: float = 0.0):
        req = sim_pb2.SimGripperCommand(action=action, force=float(force))
        return self._start(name, self.sim.GripperCommand, req, timeout, _gripper)

    def gripper_open(self, *, timeout: float):
        if self.direct_sim:
            return self._sim_gripper("sim.GripperOpen", sim_pb2.SimGripperCommand.ACTION_OPEN,
                                     timeout)
        return self._start("gripper.Open", self.gripper.Open, gripper_pb2.OpenRequest(),
                           timeout, _gripper)

    def gripper_close(self, force: float, *, timeout: float):
        if self.direct_sim:
            return self._sim_gripper("sim.GripperClose", sim_pb2.SimGripperCommand.ACTION_CLOSE,
                                     timeout, force)
        return self._start("gripper.Close", self.gripper.Close,
                           gripper_pb2.CloseRequest(force=float(force)), timeout, _gripper)

    def gripper_state(self, *, timeout: float):
        if self.direct_sim:
            return self._start("sim.GetGripperState", self.sim.GetGripperState,
                               gripper_pb2.GetGripperStateRequest(), timeout, _gripper)
        return self._start("gripper.GetState", self.gripper.GetState,
                           gripper_pb2.GetGripperStateRequest(), timeout, _gripper)

    def capture(self, object_class: str | None, *, timeout: float, object_name: str = ""):
        """``object_name`` only on the oracle paths (the sim's scene object; the
        perception service honours it with the ground-truth detector only)."""
        req = perception_pb2.CaptureRequest(
            object_class=CLASS_TO_PROTO[object_class] if object_class is not None
            else common_pb2.OBJECT_CLASS_UNSPECIFIED)
        if object_name:
            req.object_name = object_name
        else:  # a network's or baseline's pick: the neighbours too (obstacles of the grasp)
            req.include_neighbours = True
        if getattr(self, "_trial_seed", None) is not None:  # set by reset
            req.seed = self._trial_seed * 1000 + self._captures
            self._captures += 1
        return self._start("perception.Capture", self.perception.Capture, req, timeout,
                           _cloud("perception.Capture", object_class))

    def predict(self, cloud: CloudReading, object_class: str, hand: str, model: str,
                current: np.ndarray | None, *, timeout: float, avoid: Sequence[np.ndarray] = ()):
        if self.predictor is None:
            return DoneCall("predictor.Predict", error=CallError(
                "predictor.Predict", "UNAVAILABLE", "no predictor configured"))
        req = predictor_pb2.PredictRequest(object_class=CLASS_TO_PROTO[object_class],
                                           hand=HAND_TO_PROTO[hand], model=MODEL_TO_PROTO[model])
        if self.send_cloud or not cloud.cloud_id:
            req.cloud.CopyFrom(convert.cloud_to_proto(cloud.xyz, "base"))
        else:
            req.cloud_id = cloud.cloud_id
        if current is not None and np.all(np.isfinite(current)):
            req.current.CopyFrom(convert.joints_to_proto(current))
        for nb in cloud.neighbours:
            req.obstacles.append(convert.cloud_to_proto(nb, "base"))
        for T in avoid:  # grasps blocked earlier in this pick
            req.avoid.append(convert.pose_to_proto(T))
        return self._start("predictor.Predict", self.predictor.Predict, req, timeout, _prediction)

    def plan_grasp(self, *, timeout: float):
        if (no := self._sim_only("sim.PlanGrasp")) is not None:
            return no
        return self._start("sim.PlanGrasp", self.sim.PlanGrasp, sim_pb2.PlanGraspRequest(),
                           timeout, _plan)

    def judge(self, *, timeout: float, object: str = ""):
        """The judge's verdict on ``object`` (default the target)."""
        if (no := self._sim_only("sim.Judge")) is not None:
            return no
        return self._start("sim.Judge", self.sim.Judge, sim_pb2.JudgeRequest(object=object),
                           timeout, _judge)

    def seed_captures(self, seed: int) -> None:
        """The following captures sample their clouds from ``seed`` (a Reset does this
        with the trial's seed; table clearing's attempts share one Reset)."""
        self._trial_seed, self._captures = int(seed), 0

    def reset_scene(self, objects: Sequence[tuple[str, np.ndarray | None]], *, seed: int,
                    hand: str, depth_noise: bool, timeout: float):
        """A Reset with an explicit scene: (catalogue name or instance, pose T_base_object
        or None = laid out at random by the sim). Table clearing (orchestrator/clear.py)
        sets the remaining objects down again where they lie. The first object is the
        scene's "target", the others "distractor_<i>", in order."""
        if (no := self._sim_only("sim.Reset")) is not None:
            return no
        req = sim_pb2.ResetRequest(seed=seed, hand=HAND_TO_PROTO[hand], depth_noise=depth_noise)
        for name, T in objects:
            o = req.spec.objects.add(name=name)
            if T is not None:
                o.pose.CopyFrom(convert.pose_to_proto(T))
                o.has_pose = True
        self._trial_seed, self._captures = int(seed), 0
        return self._start("sim.Reset", self.sim.Reset, req, timeout, poses_from_scene)

    def overview(self, *, timeout: float):
        if (no := self._sim_only("sim.Capture")) is not None:
            return no
        req = sim_pb2.SimCaptureRequest(camera="overview")
        return self._start("sim.Capture", self.sim.Capture, req, timeout,
                           lambda f: convert.image_from_proto(f.rgb))

    def scene_objects(self, *, timeout: float):
        """Ground-truth poses of the scene's objects (sim only): {name: T_base_object}."""
        if (no := self._sim_only("sim.GetObjectPoses")) is not None:
            return no
        return self._start("sim.GetObjectPoses", self.sim.GetObjectPoses,
                           sim_pb2.GetObjectPosesRequest(), timeout,
                           lambda r: {o.name: convert.pose_from_proto(o.pose) for o in r.objects})
