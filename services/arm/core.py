"""Arm core: the backend interface and the safety gate in front of it. No grpc.

:class:`Arm` is what the servicer calls. It resolves URScript defaults, checks every
target with :mod:`eyegrasp.safety` *before* the backend is touched (a rejected
target raises :class:`InvalidArgument` and nothing moves), refuses motion during a
protective or emergency stop (:class:`FailedPrecondition`), allows one motion at a
time, and lets a caller that disappears stop the arm (:meth:`Arm.abort`).

Backends (:class:`ArmBackend`) execute already-validated commands: ``fake``
(kinematic, in-process), ``sim`` (the MuJoCo world of services/sim) and ``ur`` (a CB3
controller over URScript + RTDE + dashboard).
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from eyegrasp import kinematics as kin
from eyegrasp import safety
from eyegrasp.errors import Aborted, DeadlineExceeded, FailedPrecondition, InvalidArgument
from services.arm.motion import JointPath, linear_joint_path, trapezoid, trapezoid_for_duration
from services.arm.options import ArmOptions

__all__ = [
    "DEFAULT_JOINT_ACCELERATION",
    "DEFAULT_JOINT_SPEED",
    "DEFAULT_STOP_DECELERATION",
    "DEFAULT_TOOL_ACCELERATION",
    "DEFAULT_TOOL_SPEED",
    "Arm",
    "ArmBackend",
    "ArmStatus",
    "MotionOutcome",
    "MoveJCommand",
    "MoveLCommand",
    "RobotMode",
    "RuntimeState",
    "SafetyMode",
]

# URScript defaults (movej a=1.4 v=1.05; movel a=1.2 v=0.25), shared/notes/hardware.md.
DEFAULT_JOINT_SPEED = 1.05
DEFAULT_JOINT_ACCELERATION = 1.4
DEFAULT_TOOL_SPEED = 0.25
DEFAULT_TOOL_ACCELERATION = 1.2
DEFAULT_STOP_DECELERATION = 2.0
#: Joint speed (rad/s) below which an arm with no program running counts as standing
#: still and accepts the next motion (a servoed arm settles with a little residue).
STILL_SPEED = 0.01


class RobotMode:
    NO_CONTROLLER = -1
    DISCONNECTED = 0
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    RUNNING = 7


class SafetyMode:
    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    FAULT = 9


class RuntimeState:
    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


@dataclass(frozen=True)
class ArmStatus:
    """One state sample of the arm (what ArmState carries)."""

    q: np.ndarray
    qd: np.ndarray
    T_base_tcp: np.ndarray
    robot_mode: int = RobotMode.RUNNING
    safety_mode: int = SafetyMode.NORMAL
    program_running: bool = False
    speed_scaling: float = 1.0
    runtime_state: int = RuntimeState.STOPPED
    stamp: float = 0.0
    seq: int = 0
    backend: str = ""
    effort: np.ndarray | None = None

    @property
    def moving(self) -> bool:
        return bool(np.abs(self.qd).max() > STILL_SPEED) or self.program_running


@dataclass(frozen=True)
class MotionOutcome:
    state: ArmStatus
    reached: bool
    duration: float
    reason: str = ""


@dataclass(frozen=True)
class MoveJCommand:
    """A validated movej: target ``q``; ``time > 0`` overrides speed/acceleration."""

    q: np.ndarray
    speed: float
    acceleration: float
    time: float
    path: JointPath


@dataclass(frozen=True)
class MoveLCommand:
    """A validated movel of the TCP to ``T_base_tcp`` (``path``: the joint path that
    realises it from the state the command was validated against)."""

    T_base_tcp: np.ndarray
    T_flange_tcp: np.ndarray
    speed: float
    acceleration: float
    time: float
    path: JointPath
    q: np.ndarray = field(default_factory=lambda: np.zeros(6))


class ArmBackend(ABC):
    """What a controller offers. Calls raise :class:`eyegrasp.errors.Unavailable`
    while the controller cannot be reached. Motions block until done; ``stop`` may be
    called from another thread and ends the motion in progress."""

    name: str = "?"
    #: State period of the controller, s (125 Hz on a CB3).
    period: float = 1.0 / 125.0
    #: Controller seconds per wall second (1 for hardware; the fakes may run faster).
    time_scale: float = 1.0

    def __init__(self) -> None:
        self._closed = threading.Event()
        self._t0 = time.monotonic()

    def connect(self) -> None:  # noqa: B027 - optional hook
        """(Re)connect to the controller; raises Unavailable when it cannot."""

    def tool(self) -> tuple[str | None, np.ndarray] | None:
        """(hand name, T_flange_tcp) when the controller knows its tool (the sim
        scene does); None: use the configured tool."""
        return None

    @abstractmethod
    def state(self) -> ArmStatus: ...

    @abstractmethod
    def move_j(self, cmd: MoveJCommand) -> MotionOutcome: ...

    @abstractmethod
    def move_l(self, cmd: MoveLCommand) -> MotionOutcome: ...

    @abstractmethod
    def stop(self, deceleration: float) -> ArmStatus: ...

    @abstractmethod
    def set_speed_scaling(self, scaling: float) -> ArmStatus: ...

    @abstractmethod
    def clear_protective_stop(self) -> ArmStatus: ...

    def wait_state(self, after_seq: int, timeout: float) -> ArmStatus:
        """The next state after sequence number ``after_seq``, paced at ``period``.

        The default paces on the monotonic clock (tick k at t0 + k * period) and
        samples :meth:`state`; controllers that push state (RTDE) override it."""
        now = time.monotonic()
        tick = max(int((now - self._t0) / self.period) + 1, after_seq + 1)
        wait = self._t0 + tick * self.period - now
        if wait > timeout:
            self._closed.wait(timeout)
            return self.state()
        if wait > 0:
            self._closed.wait(wait)
        return replace(self.state(), seq=tick)

    def close(self) -> None:
        self._closed.set()


def _finite(x: float, name: str) -> float:
    if not isinstance(x, (int, float)) or not math.isfinite(x):
        raise InvalidArgument(f"{name} must be a finite number, got {x!r}")
    return float(x)


class Arm:
    """The safety gate: validates, then hands commands to the backend."""

    def __init__(self, backend: ArmBackend, options: ArmOptions | None = None) -> None:
        self.backend = backend
        self.options = options or ArmOptions()
        self.T_flange_tcp = self.options.T_flange_tcp
        self._motion = threading.Lock()

    # --- helpers --------------------------------------------------------------------
    def _ready_state(self, what: str) -> ArmStatus:
        st = self.backend.state()
        if st.safety_mode == SafetyMode.PROTECTIVE_STOP:
            raise FailedPrecondition(
                f"{what} refused: the arm is in a protective stop; call ClearProtectiveStop "
                "once the cause is removed"
            )
        if st.safety_mode in (SafetyMode.SYSTEM_EMERGENCY_STOP, SafetyMode.ROBOT_EMERGENCY_STOP):
            raise FailedPrecondition(
                f"{what} refused: emergency stop is active; release it on the pendant"
            )
        if st.safety_mode not in (SafetyMode.NORMAL, SafetyMode.REDUCED):
            raise FailedPrecondition(f"{what} refused: safety mode {st.safety_mode} is not normal")
        if st.moving:
            raise FailedPrecondition(f"{what} refused: the arm is still moving; wait or Stop")
        if st.robot_mode != RobotMode.RUNNING:
            raise FailedPrecondition(
                f"{what} refused: robot mode {st.robot_mode} is not RUNNING (7); power on and "
                "release the brakes"
            )
        return st

    def _tool(self) -> tuple[str | None, np.ndarray]:
        try:
            t = self.backend.tool()
        except FailedPrecondition:
            t = None
        return (self.options.hand, self.T_flange_tcp) if t is None else t

    def _reject(self, what: str, reasons: list[str]) -> None:
        if reasons:
            raise InvalidArgument(f"{what} rejected, nothing moved: " + "; ".join(reasons))

    def _check_duration(self, what: str, path: JointPath, speed: float, acceleration: float,
                        duration: float, st: ArmStatus, deadline: float | None) -> float:
        """Wall time of the motion (the profile the backends run: the trapezoid of
        :func:`services.arm.motion.trapezoid`, or the thirds of
        :func:`~services.arm.motion.trapezoid_for_duration` when ``duration > 0``,
        slowed by the controller's speed scaling); refuses, before anything moves, a
        motion longer than ``options.max_motion_s`` (InvalidArgument: a crawl) or than
        the ``deadline`` (s left to the call; DeadlineExceeded at once, the code the
        caller would get at its deadline, but with the arm where it was instead of
        stopped mid-way)."""
        profile = (trapezoid_for_duration(path.length, duration) if duration > 0
                   else trapezoid(path.length, speed, acceleration))
        scale = st.speed_scaling * self.backend.time_scale
        wall = profile.duration / scale if scale > 0 else math.inf
        if not wall <= self.options.max_motion_s:  # also NaN/inf
            raise InvalidArgument(
                f"{what} rejected, nothing moved: the motion would take {wall:.4g} s at "
                f"{speed_scaling_text(st)}; the limit is max_motion_s = "
                f"{self.options.max_motion_s:g} s: move faster")
        if deadline is not None and wall > deadline:
            raise DeadlineExceeded(
                f"{what} rejected, nothing moved: the motion would take {wall:.4g} s at "
                f"{speed_scaling_text(st)}, longer than the {max(deadline, 0.0):.4g} s left "
                "to the call's deadline (the arm would be stopped mid-way): give the call a "
                "longer deadline or move faster")
        return wall

    def _run(self, fn: Callable[[Any], MotionOutcome], cmd: Any,
             start: Callable[[], bool] | None = None) -> MotionOutcome:
        """Run ``cmd`` on the backend; ``start`` (if given) is asked last, once the command
        is validated: False (its caller went away meanwhile) refuses it, nothing moved."""
        if not self._motion.acquire(blocking=False):
            raise FailedPrecondition("another motion is in progress: wait for it or call Stop")
        try:
            if start is not None and not start():
                raise Aborted("the motion's call was cancelled before the motion started; "
                              "nothing moved")
            return fn(cmd)
        finally:
            self._motion.release()

    # --- commands ---------------------------------------------------------------------
    def validate_move_j(
        self, q: object, speed: float = 0.0, acceleration: float = 0.0, duration: float = 0.0,
        *, deadline: float | None = None,
    ) -> MoveJCommand:
        lim = self.options.limits
        reasons = safety.check_joints(q, lim)
        self._reject("MoveJ target", reasons)
        target = np.array(q, dtype=float)
        speed = _finite(speed, "speed") or DEFAULT_JOINT_SPEED
        acceleration = _finite(acceleration, "acceleration") or DEFAULT_JOINT_ACCELERATION
        duration = _finite(duration, "time")
        st = self._ready_state("MoveJ")
        hand, T_flange_tool = self._tool()
        distance = float(np.abs(target - st.q).max())
        reasons = safety.check_motion(
            speed, acceleration, 0.0 if duration == 0 else duration, distance=distance, limits=lim
        )
        if duration > 0:  # speed/acceleration are overridden: only the implied ones count
            reasons = [r for r in reasons if r.startswith("time")]
        reasons += safety.check_joint_path(st.q, target, T_flange_tool=T_flange_tool, limits=lim, hand=hand)
        self._reject("MoveJ target", reasons)
        path = JointPath.joint_line(st.q, target)
        self._check_duration("MoveJ target", path, speed, acceleration, duration, st, deadline)
        return MoveJCommand(target, speed, acceleration, duration, path)

    def move_j(
        self, q: object, speed: float = 0.0, acceleration: float = 0.0, duration: float = 0.0,
        *, deadline: float | None = None, start: Callable[[], bool] | None = None,
    ) -> MotionOutcome:
        """Validate and run a movej. ``deadline``: seconds left to the caller (None: no
        deadline); a motion that cannot finish within it is refused before it starts.
        ``start``: asked just before the motion starts; False refuses it (Aborted)."""
        cmd = self.validate_move_j(q, speed, acceleration, duration, deadline=deadline)
        return self._run(self.backend.move_j, cmd, start)

    def validate_move_l(
        self, T_base_tcp: object, speed: float = 0.0, acceleration: float = 0.0,
        duration: float = 0.0, *, deadline: float | None = None,
    ) -> MoveLCommand:
        lim = self.options.limits
        T = np.array(T_base_tcp, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidArgument("MoveL pose must be a finite 4x4 transform")
        speed = _finite(speed, "speed") or DEFAULT_TOOL_SPEED
        acceleration = _finite(acceleration, "acceleration") or DEFAULT_TOOL_ACCELERATION
        duration = _finite(duration, "time")
        self._reject("MoveL target", safety.check_tcp_pose(T, lim))
        st = self._ready_state("MoveL")
        hand, T_flange_tool = self._tool()
        try:
            path = linear_joint_path(st.q, T, T_flange_tool)
        except InvalidArgument as e:  # Unreachable is one
            raise InvalidArgument(f"MoveL target rejected, nothing moved: {e}") from e
        reasons = safety.check_motion(
            speed, acceleration, duration, kind="tool", distance=path.length, limits=lim
        )
        if duration > 0:
            reasons = [r for r in reasons if r.startswith("time")]
        # joint speeds along the line must stay within the joint limit
        v_tool = 1.5 * path.length / duration if duration > 0 else speed
        if path.lead_gain * v_tool > lim.max_joint_speed:
            reasons.append(
                f"at {v_tool:.3g} m/s a joint would turn at {path.lead_gain * v_tool:.3g} rad/s "
                f"on this line (limit {lim.max_joint_speed:.3g} rad/s): move slower"
            )
        reasons += safety.check_path(
            path.q, path.s / max(path.length, 1e-12), T_flange_tool=T_flange_tool, limits=lim, hand=hand
        )
        self._reject("MoveL target", reasons)
        self._check_duration("MoveL target", path, speed, acceleration, duration, st, deadline)
        return MoveLCommand(T, np.array(T_flange_tool), speed, acceleration, duration, path, path.end)

    def move_l(
        self, T_base_tcp: object, speed: float = 0.0, acceleration: float = 0.0,
        duration: float = 0.0, *, deadline: float | None = None,
        start: Callable[[], bool] | None = None,
    ) -> MotionOutcome:
        """Validate and run a movel; ``deadline`` and ``start`` as in :meth:`move_j`."""
        cmd = self.validate_move_l(T_base_tcp, speed, acceleration, duration, deadline=deadline)
        return self._run(self.backend.move_l, cmd, start)

    def stop(self, deceleration: float = 0.0) -> ArmStatus:
        dec = _finite(deceleration, "deceleration") or DEFAULT_STOP_DECELERATION
        if dec < 0 or dec > 40.0:
            raise InvalidArgument(f"deceleration must be in (0, 40] rad/s^2, got {dec}")
        return self.backend.stop(dec)

    def abort(self) -> None:
        """The caller of the motion in progress went away: stop quickly."""
        self.backend.stop(self.options.cancel_deceleration)

    def set_speed_scaling(self, scaling: float) -> ArmStatus:
        s = _finite(scaling, "scaling")
        if not 0 < s <= 1:
            raise InvalidArgument(f"speed scaling must be in (0, 1], got {s}")
        return self.backend.set_speed_scaling(s)

    def clear_protective_stop(self) -> ArmStatus:
        return self.backend.clear_protective_stop()

    def state(self) -> ArmStatus:
        return self.backend.state()


def speed_scaling_text(st: ArmStatus) -> str:
    return f"speed scaling {st.speed_scaling:.3g}"


def tcp_of(q: np.ndarray, T_flange_tcp: np.ndarray) -> np.ndarray:
    return kin.fk(q, T_flange_tcp)
