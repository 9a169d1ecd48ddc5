"""A scripted ``Cell`` for state-machine tests: every call finishes (or hangs, or fails)
as the test scripts it, on a fake clock, so timeouts are tested without waiting."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orchestrator.calls import CallError
from orchestrator.cell import CellPoses, CloudReading, GraspProposal, GripperReading, JudgeReading, Motion
from orchestrator.grasping import tcp_of

# A top-down grasp in front of the robot (TCP ~0.1 m above the table at z = 0).
GRASP_Q = np.array([0.0, -1.2, 1.6, -1.97, -1.5708, 0.0])
T_FLANGE_TCP = np.eye(4)
T_FLANGE_TCP[2, 3] = 0.15


def poses() -> CellPoses:
    return CellPoses(home=np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]),
                     observe=np.array([0.0, -1.9, 1.9, -1.2, -1.5708, 0.0]),
                     place=np.array([1.2, -1.3, 1.6, -1.87, -1.5708, 0.0]),
                     T_flange_tcp=T_FLANGE_TCP, table_height=0.0, hand="two_finger")


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


class ScriptedCall:
    def __init__(self, name: str, clock: FakeClock, value: Any, error: CallError | None,
                 duration: float, hang: bool, interrupt: bool) -> None:
        self.name = name
        self.started = clock()
        self.finished: float | None = None
        self._clock = clock
        self._value, self._error = value, error
        self._duration, self._hang, self._interrupt = duration, hang, interrupt
        self.cancelled = False

    def wait(self, timeout: float) -> bool:
        if self._interrupt:
            raise KeyboardInterrupt
        if self._hang or self._duration > timeout:
            self._clock.advance(timeout)
            return False
        self._clock.advance(self._duration)
        self.finished = self._clock()
        return True

    def result(self) -> Any:
        if self._error is not None:
            raise self._error
        return self._value

    def cancel(self) -> None:
        self.cancelled = True


@dataclass
class Rule:
    value: Any = None
    error: CallError | None = None
    duration: float = 0.05
    hang: bool = False
    interrupt: bool = False
    make: Callable[..., Any] | None = None


@dataclass
class Issued:
    method: str
    state: Any
    timeout: float
    args: tuple[Any, ...]
    call: ScriptedCall


class ScriptedCell:
    """Default behaviour: a successful pick. ``on(state, method, ...)`` overrides a call
    made while the machine is in ``state`` (``state_of`` tells the cell the state)."""

    def __init__(self, clock: FakeClock | None = None) -> None:
        self.clock = clock or FakeClock()
        self.rules: dict[tuple[Any, str], Rule] = {}
        self.issued: list[Issued] = []
        self.state_of: Callable[[], Any] = lambda: None
        self.grasp_q = GRASP_Q.copy()
        self.q = poses().home.copy()
        self.grasp_ok = True
        self.detected_class = "ball"  # what the fake detector reports for a pick of "any"
        self.capture_names: list[str] = []  # the object_name of every capture
        self.grip_by_opening = False  # the grip mode the fake predictor returns
        self.avoided: list[tuple[np.ndarray, ...]] = []  # the avoid of every predict

    def on(self, state: Any, method: str, **kw: Any) -> None:
        self.rules[(state, method)] = Rule(**kw)

    def _issue(self, method: str, timeout: float, default: Callable[[], Any],
               *args: Any) -> ScriptedCall:
        state = self.state_of()
        rule = self.rules.get((state, method)) or self.rules.get((None, method)) or Rule()
        value = rule.value if rule.value is not None else (
            rule.make(*args) if rule.make else default())
        call = ScriptedCall(f"fake.{method}", self.clock, value, rule.error, rule.duration,
                            rule.hang, rule.interrupt)
        self.issued.append(Issued(method, state, timeout, args, call))
        return call

    def methods(self) -> list[str]:
        return [i.method for i in self.issued]

    # --- Cell ---
    def reset(self, spec, *, timeout):
        return self._issue("reset", timeout, poses, spec)

    def move_j(self, q, *, timeout):
        def done() -> Motion:
            self.q = np.asarray(q, dtype=float).copy()
            return Motion(True, "", 1.0, self.q.copy())
        return self._issue("move_j", timeout, done, q)

    def move_l(self, T, *, timeout):
        return self._issue("move_l", timeout, lambda: Motion(True, "", 0.5, self.q.copy()), T)

    def stop_arm(self, *, timeout):
        return self._issue("stop_arm", timeout, lambda: self.q.copy())

    def gripper_open(self, *, timeout):
        return self._issue("gripper_open", timeout, lambda: GripperReading(False, 0.0))

    def gripper_close(self, force, *, timeout):
        return self._issue("gripper_close", timeout, lambda: GripperReading(True, 0.6), force)

    def gripper_state(self, *, timeout):
        return self._issue("gripper_state", timeout, lambda: GripperReading(True, 0.6))

    def capture(self, object_class, *, timeout, object_name=""):
        def cloud() -> CloudReading:
            # the object's cloud around the scripted grasp's TCP (the grasp is on it)
            centre = tcp_of(self.grasp_q, T_FLANGE_TCP)[:3, 3] \
                if np.all(np.isfinite(self.grasp_q)) else np.zeros(3)
            xyz = (np.random.default_rng(0).normal(0, 0.02, (3000, 3)) + centre).astype(np.float32)
            return CloudReading("c1", xyz, object_class or self.detected_class, xyz.mean(0), 5000,
                                detector="scripted")
        self.capture_names.append(object_name)
        return self._issue("capture", timeout, cloud, object_class)

    def _proposal(self) -> GraspProposal:
        return GraspProposal(grasp=self.grasp_q.copy(), source="fake", ok=self.grasp_ok,
                             reasons=() if self.grasp_ok else ("fk_tcp_error 0.2 m",),
                             tcp=tcp_of(self.grasp_q, T_FLANGE_TCP)
                             if np.all(np.isfinite(self.grasp_q)) else None,
                             grip_by_opening=self.grip_by_opening)

    def predict(self, cloud, object_class, hand, model, current, *, timeout, avoid=()):
        self.avoided.append(tuple(np.asarray(T).copy() for T in avoid))
        return self._issue("predict", timeout, self._proposal, cloud, object_class, hand, model)

    def plan_grasp(self, *, timeout):
        return self._issue("plan_grasp", timeout, self._proposal)

    def judge(self, *, timeout):
        return self._issue("judge", timeout, lambda: JudgeReading(True, True, 0.15))

    def overview(self, *, timeout):
        return self._issue("overview", timeout, lambda: np.zeros((4, 4, 3), np.uint8))


@dataclass
class Harness:
    cell: ScriptedCell
    machine: Any = None
    extra: dict[str, Any] = field(default_factory=dict)
