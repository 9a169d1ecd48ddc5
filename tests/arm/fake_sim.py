"""A scripted SimService for the arm's ``sim`` backend tests when MuJoCo's world is not
wanted: the same gRPC contract (ArmMoveJ / ArmMoveL / ArmStop / GetArmState /
GetScene), a kinematic arm (services/arm/model.py) behind it, cancellation stops it."""

from __future__ import annotations

import threading

import numpy as np

from eyegrasp import convert, hands
from eyegrasp import kinematics as kin
from eyegrasp.errors import InvalidArgument
from eyegrasp.v1 import arm_pb2, sim_pb2, sim_pb2_grpc
from services.arm import model as m
from services.arm.core import DEFAULT_JOINT_ACCELERATION, DEFAULT_JOINT_SPEED
from services.arm.motion import JointPath, linear_joint_path, trapezoid, trapezoid_for_duration
from services.arm.options import HOME_Q


class ScriptedSim(sim_pb2_grpc.SimServiceServicer):
    def __init__(self, time_scale: float = 10.0, hand: str = "two_finger") -> None:
        self.model = m.ArmModel(np.array(HOME_Q), time_scale=time_scale)
        self.hand = hand
        self.T_ft = hands.T_FLANGE_TCP[hand]
        self.calls: list[str] = []
        #: set once a motion call has started moving the arm
        self.moving = threading.Event()

    def _state(self) -> arm_pb2.ArmState:
        s = self.model.sample()
        return arm_pb2.ArmState(
            header=convert.header("base", s.c),
            joints=convert.joints_to_proto(s.q, s.qd, stamp=s.c),
            tcp=convert.pose_to_proto(kin.fk(s.q, self.T_ft)),
            robot_mode=7, safety_mode=3 if s.protective_stop else 1, program_running=s.moving,
            speed_scaling=1.0, runtime_state=2 if s.moving else 1, backend="sim",
        )

    def _run(self, path: JointPath, v: float, a: float, t: float, context) -> arm_pb2.MotionResult:
        prof = trapezoid_for_duration(path.length, t) if t > 0 else trapezoid(path.length, v, a)
        mid = self.model.start(path, prof)
        context.add_callback(lambda: self.model.stop(8.0))
        self.moving.set()
        while (res := self.model.wait(mid, 0.25)) is None:
            pass
        reason, duration = res
        st = self._state()
        ok = reason == m.REACHED
        return arm_pb2.MotionResult(state=st, reached=ok, duration=duration, reason="" if ok else reason)

    def ArmMoveJ(self, request, context):
        self.calls.append("ArmMoveJ")
        self.moving.clear()
        q = convert.joints_from_values(request.q, "MoveJ target")
        q0 = self.model.sample().q
        return self._run(JointPath.joint_line(q0, q), request.speed or DEFAULT_JOINT_SPEED,
                         request.acceleration or DEFAULT_JOINT_ACCELERATION, request.time, context)

    def ArmMoveL(self, request, context):
        self.calls.append("ArmMoveL")
        self.moving.clear()
        T = convert.pose_from_proto(request.pose)
        path = linear_joint_path(self.model.sample().q, T, self.T_ft)
        return self._run(path, request.speed or 0.25, request.acceleration or 1.2, request.time,
                         context)

    def ArmStop(self, request, context):
        self.calls.append("ArmStop")
        if request.deceleration < 0:
            raise InvalidArgument("deceleration must be >= 0")
        self.model.stop(request.deceleration or 2.0)
        return self._state()

    def GetArmState(self, request, context):
        self.calls.append("GetArmState")
        return self._state()

    def GetScene(self, request, context):
        self.calls.append("GetScene")
        return sim_pb2.SceneInfo(hand=hands.hand_kind(self.hand),
                                 T_flange_tcp=convert.pose_to_proto(self.T_ft), table_height=0.0)
