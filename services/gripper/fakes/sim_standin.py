"""A small scripted SimService (gripper RPCs only) for the sim backend's tests and benchmark.

Independent of the gripper code under test: its own kinematics (closure moves to the
target, stops at the object's contact closure, holding when stopped short with force
up), a settable fault, and start/stop on a fixed port to model the sim going away.
"""

from __future__ import annotations

import threading
from concurrent import futures
from typing import Any

import grpc

from eyegrasp.v1 import common_pb2, gripper_pb2, sim_pb2, sim_pb2_grpc

A = sim_pb2.SimGripperCommand


class ScriptedSim(sim_pb2_grpc.SimServiceServicer):
    def __init__(self, kind: Any = common_pb2.GRIPPER_KIND_FIVE_FINGER) -> None:
        self.kind = kind
        self.position = 0.0
        self.contact: float | None = None
        self.holding = False
        self.fault = ""
        self.time = 0.0
        self.commands: list[sim_pb2.SimGripperCommand] = []
        # Steps of simulated time the hand keeps moving after a command returns.
        self.settle_steps = 0
        self._unsettled = 0
        self.steps = 0
        self.lock = threading.Lock()

    def _state(self) -> gripper_pb2.GripperState:
        two = self.kind == common_pb2.GRIPPER_KIND_TWO_FINGER
        # The sim's own two-finger geometry: pads 42 mm apart closed, 32 mm stroke.
        aperture = 0.042 + 0.032 * (1.0 - self.position) if two else 0.0
        s = gripper_pb2.GripperState(kind=self.kind, model="sim-hand", position=self.position,
                                     aperture=aperture, moving=self._unsettled > 0,
                                     holding=self.holding, fault=self.fault,
                                     current=0.4 if self.holding else 0.0, backend="mujoco")
        s.header.stamp = self.time
        return s

    def GripperCommand(self, request: sim_pb2.SimGripperCommand,
                       context: grpc.ServicerContext) -> gripper_pb2.GripperState:
        with self.lock:
            self.commands.append(request)
            if request.action == A.ACTION_OPEN:
                target = 0.0
            elif request.action == A.ACTION_CLOSE:
                target = 1.0
            elif request.action == A.ACTION_MOVE_TO:
                target = request.position
            else:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, "action unspecified")
            if not (0 < request.force <= 1 and 0 < request.speed <= 1):
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, "force/speed out of (0, 1]")
            end, holding = target, False
            if self.contact is not None and self.position <= self.contact < target:
                end, holding = self.contact, True
            self.time += abs(end - self.position) / request.speed
            self.position, self.holding = end, holding
            self._unsettled = self.settle_steps
            return self._state()

    def Step(self, request: sim_pb2.SimStepRequest,
             context: grpc.ServicerContext) -> sim_pb2.SimStepResponse:
        with self.lock:
            self.steps += 1
            self.time += request.duration
            self._unsettled = max(0, self._unsettled - 1)
            return sim_pb2.SimStepResponse(sim_time=self.time)

    def GetGripperState(self, request: gripper_pb2.GetGripperStateRequest,
                        context: grpc.ServicerContext) -> gripper_pb2.GripperState:
        with self.lock:
            return self._state()


class SimProcessStandIn:
    """Runs a ScriptedSim on a fixed loopback port; stop()/start() model the sim dying."""

    def __init__(self, kind: Any = common_pb2.GRIPPER_KIND_FIVE_FINGER) -> None:
        self.sim = ScriptedSim(kind)
        self.server: grpc.Server | None = None
        self.port = 0
        self.start()

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self) -> None:
        server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
        sim_pb2_grpc.add_SimServiceServicer_to_server(self.sim, server)
        port = server.add_insecure_port(f"127.0.0.1:{self.port}")
        assert port, "could not bind the scripted sim"
        self.port = port
        server.start()
        self.server = server

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop(grace=None).wait()
            self.server = None
