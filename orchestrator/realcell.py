"""A cell without a simulator: trial begin, the real-cell judge, the operator's guards.

A real cell (or the rehearsal cell, configs/rehearsal_cell.toml) has no sim: nothing
resets the scene and no physics judge says whether the pick worked. Here:

- **Begin**: a trial begins when the operator has placed an object on the table
  (``begin = "prompt"``: Enter on the terminal) or at once (``begin = "auto"``, the
  rehearsal and unattended runs).
- **Judge** (:func:`judge_real`), distinct from the sim's physics judge (services/sim,
  ``Judge``): *grasp success* = the gripper's holding signal after the lift (the
  machine's VERIFY_HOLD reading: qbSoftHand motor current, XEG-32 gripping bit,
  Robotiq gOBJ contact, or an inside grasp's jaws stalled short of fully open);
  *place success* = grasp success, the sequence completed (transport, release,
  retreat) **and** the object absent from the pick area in a fresh capture taken from
  the observe pose after the place: no detection, of any class, whose centroid lies
  within ``pick_area_radius`` (xy, base frame) of the picked object's centroid. It
  cannot see a drop on the way to the place area that lands outside the pick area;
  the sim's judge can (docs/arm.md, "How a real pick is judged").
- **Guards** (:class:`GuardedCell`): every motion target is checked against the
  configured workspace fence (the TCP for MoveL targets, the TCP sampled along the
  joint-space path for MoveJ) before it is sent; ``--confirm`` asks the operator before
  each motion, showing the target joints and TCP pose.
- **Checks** before anything moves (``eyegrasp up --check``): orchestrator/cell_check.py.
- **Safety state** (:func:`arm_safety`): after every trial the arm's safety mode is
  read; a protective stop or an emergency stop pauses the series (never retried into).

Options: the ``[orchestrator.real_cell]`` table (:class:`RealCellOptions`).
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import grpc
import numpy as np

from eyegrasp import convert
from eyegrasp import kinematics as kin
from eyegrasp.config import CellConfig, parse_options
from eyegrasp.convert import CLASS_FROM_PROTO
from eyegrasp.transforms import T_to_ur_pose
from eyegrasp.v1 import arm_pb2, perception_pb2
from orchestrator.calls import NOTHING_DETECTED, Call, CallError, DoneCall, wait_result
from orchestrator.cell import CellPoses, CloudReading, Motion, TrialSpec
from orchestrator.grpc_cell import map_error
from orchestrator.machine import CallRecord, MachineOutcome

log = logging.getLogger("orchestrator.realcell")

#: UR safety modes (arm.proto ArmState.safety_mode).
SAFETY_NAMES = {1: "normal", 2: "reduced", 3: "protective stop", 4: "recovery",
                5: "safeguard stop", 6: "system emergency stop", 7: "robot emergency stop",
                8: "violation", 9: "fault"}
STOPPED_MODES = (3, 5, 6, 7, 8, 9)


@dataclass(frozen=True)
class RealCellOptions:
    """``[orchestrator.real_cell]``: what a cell without a simulator needs."""

    # Workspace fence: every TCP target (and the TCP along a MoveJ) stays in this box,
    # base frame, m. The arm service's own safety gate checks again.
    fence_min: list[float] = field(default_factory=lambda: [-0.9, -0.9, 0.0])
    fence_max: list[float] = field(default_factory=lambda: [0.9, 0.9, 1.0])
    # Speed slider set through the arm service before the first motion, (0, 1].
    speed_scaling: float = 0.25
    # Radius of the pick area around the picked object's centroid (xy), m.
    pick_area_radius: float = 0.08
    # Date of the hand-eye calibration (ISO, "YYYY-MM-DD") and how old it may be.
    calibrated: str = ""
    calibration_max_age_days: float = 90.0
    # Grasp source: a predictor model kind ("default", "cnn", "min_pnet", "obb") or
    # "centroid" (the baseline). The oracle needs a simulator.
    model: str = "default"
    # How a trial begins: "prompt" (the operator presses Enter after placing an
    # object) or "auto".
    begin: str = "prompt"
    # Seconds each motion state's timeout is extended by when --confirm asks.
    confirm_budget_s: float = 600.0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.fence_min, float), np.asarray(self.fence_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo))
                                                        and np.all(np.isfinite(hi))):
            raise ValueError("fence_min and fence_max need 3 finite values (x, y, z in m)")
        if np.any(lo >= hi):
            raise ValueError(f"fence_min must be below fence_max on every axis, got "
                             f"{lo.tolist()} .. {hi.tolist()}")
        if not (math.isfinite(self.speed_scaling) and 0 < self.speed_scaling <= 1):
            raise ValueError(f"speed_scaling must be in (0, 1], got {self.speed_scaling}")
        if not (math.isfinite(self.pick_area_radius) and self.pick_area_radius > 0):
            raise ValueError(f"pick_area_radius must be > 0 m, got {self.pick_area_radius}")
        if self.calibrated:
            self.calibration_date()
        if not self.calibration_max_age_days > 0:
            raise ValueError("calibration_max_age_days must be > 0")
        if self.model not in ("default", "cnn", "min_pnet", "obb", "centroid"):
            raise ValueError(f"model must be default, cnn, min_pnet, obb or centroid (the "
                             f"oracle needs a simulator), got {self.model!r}")
        if self.begin not in ("prompt", "auto"):
            raise ValueError(f"begin must be 'prompt' or 'auto', got {self.begin!r}")
        if not self.confirm_budget_s > 0:
            raise ValueError("confirm_budget_s must be > 0")

    def calibration_date(self) -> dt.date:
        try:
            return dt.date.fromisoformat(str(self.calibrated))
        except ValueError as exc:
            raise ValueError(f"calibrated must be an ISO date YYYY-MM-DD, got "
                             f"{self.calibrated!r}") from exc

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.fence_min, float)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.fence_max, float)


def real_cell_options(cfg: CellConfig) -> RealCellOptions:
    table = cfg.orchestrator.get("real_cell", {})
    if not isinstance(table, dict):
        raise ValueError("[orchestrator] real_cell must be a table")
    return parse_options(RealCellOptions, table,
                         where=f"{cfg.path or 'config'}: [orchestrator.real_cell]")


def is_sim_cell(cfg: CellConfig) -> bool:
    """A cell whose arm, gripper or perception is the simulator."""
    s = cfg.services.get("sim")
    return s is not None and s.enabled and any(
        cfg.services[n].backend == "sim" for n in ("arm", "gripper", "perception")
        if n in cfg.services and cfg.services[n].enabled)


def mounted_hand(cfg: CellConfig) -> str:
    """The hand the gripper service drives (its options' ``hand``)."""
    g = cfg.services.get("gripper")
    return str((g.options if g is not None else {}).get("hand", "five_finger"))


def fence_violation(p: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-9) -> str:
    """"" when ``p`` (3,) is inside the box, else which axes are out."""
    bad = [f"{ax}={v:.3f} not in [{a:.3f}, {b:.3f}]" for ax, v, a, b in
           zip("xyz", p, lo, hi, strict=True) if not (a - tol <= v <= b + tol)]
    return ", ".join(bad)


def joint_path_violation(q0: np.ndarray | None, q1: np.ndarray, T_flange_tcp: np.ndarray,
                         lo: np.ndarray, hi: np.ndarray, samples: int = 24) -> str:
    """The TCP along the straight joint-space path q0 -> q1 (what MoveJ executes: all
    joints reach the target together) at ``samples`` points; "" when all inside."""
    qs = [q1] if q0 is None or not np.all(np.isfinite(q0)) else \
        [q0 + (q1 - q0) * s for s in np.linspace(0.0, 1.0, samples + 1)[1:]]
    for q in qs:
        p = kin.fk(np.asarray(q, float), T_flange_tcp)[:3, 3]
        why = fence_violation(p, lo, hi)
        if why:
            return f"TCP {np.round(p, 3).tolist()} ({why})"
    return ""


def describe_pose(T: np.ndarray) -> str:
    p = T_to_ur_pose(T)
    return (f"TCP x={p[0]:+.3f} y={p[1]:+.3f} z={p[2]:+.3f} m, "
            f"rot=({p[3]:+.3f}, {p[4]:+.3f}, {p[5]:+.3f}) rad")


def terminal_confirm(text: str) -> bool:
    """Ask on the terminal; only 'y'/'yes' proceeds."""
    try:
        answer = input(f"\n{text}\n  move? [y/N] ")
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")


class ObservedCall:
    """A call whose result is handed to ``on_result`` once (recordings, the guard's
    idea of where the arm is)."""

    def __init__(self, call: Call[Any], on_result: Callable[[Any], None]) -> None:
        self._call, self._on = call, on_result
        self.name = call.name
        self.started = getattr(call, "started", time.monotonic())
        self._seen = False

    @property
    def finished(self) -> float | None:
        return getattr(self._call, "finished", None)

    def wait(self, timeout: float) -> bool:
        return self._call.wait(timeout)

    def result(self) -> Any:
        value = self._call.result()
        if not self._seen:
            self._seen = True
            try:
                self._on(value)
            except Exception:  # an observer never breaks the trial
                log.exception("observer of %s failed", self.name)
        return value

    def cancel(self) -> None:
        self._call.cancel()


class GuardedCell:
    """A ``Cell`` whose motions are checked against the fence and, with ``confirm``,
    approved by the operator before they are sent; everything else passes through."""

    def __init__(self, inner: Any, options: RealCellOptions, T_flange_tcp: np.ndarray, *,
                 confirm: Callable[[str], bool] | None = None) -> None:
        self.inner = inner
        self.options = options
        self.T_flange_tcp = np.asarray(T_flange_tcp, float)
        self.confirm = confirm
        self.q: np.ndarray | None = None  # last known joints
        self.refused: list[str] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def sync(self, timeout: float = 5.0) -> bool:
        """Read the arm's joints (``ArmService.GetState``) so that the first MoveJ's path
        is checked from where the arm really is; False when they cannot be read."""
        stub = getattr(self.inner, "arm", None)
        if stub is None:
            return False
        try:
            st = stub.GetState(arm_pb2.GetArmStateRequest(), timeout=timeout)
            self.q = convert.joints_from_proto(st.joints)
        except (grpc.RpcError, ValueError, Exception):
            return False
        return True

    def _track(self, m: Motion) -> None:
        if np.all(np.isfinite(m.q)):
            self.q = m.q.copy()

    def _gate(self, name: str, why: str, text: str, timeout: float
              ) -> tuple[DoneCall[Any] | None, float]:
        if why:
            msg = f"target outside the workspace fence: {why}; not sent"
            self.refused.append(msg)
            log.error("%s: %s", name, msg)
            return DoneCall(name, error=CallError(name, "INVALID_ARGUMENT", msg)), timeout
        if self.confirm is not None:
            t0 = time.monotonic()
            if not self.confirm(text):
                self.refused.append(f"{name}: declined by the operator")
                return DoneCall(name, error=CallError(name, "CANCELLED",
                                                      "declined by the operator")), timeout
            timeout = max(0.001, timeout - (time.monotonic() - t0))
        return None, timeout

    def move_j(self, q: np.ndarray, *, timeout: float) -> Call[Motion]:
        q = np.asarray(q, float)
        why = joint_path_violation(self.q, q, self.T_flange_tcp, self.options.lo,
                                   self.options.hi)
        T = kin.fk(q, self.T_flange_tcp)
        text = (f"MoveJ to q = [{', '.join(f'{v:+.4f}' for v in q)}] rad\n  "
                f"{describe_pose(T)}")
        refused, timeout = self._gate("arm.MoveJ", why, text, timeout)
        if refused is not None:
            return refused
        return ObservedCall(self.inner.move_j(q, timeout=timeout), self._track)

    def move_l(self, T_base_tcp: np.ndarray, *, timeout: float) -> Call[Motion]:
        p = np.asarray(T_base_tcp, float)[:3, 3]
        # a straight TCP line between two points of a box stays in the box
        why = fence_violation(p, self.options.lo, self.options.hi)
        if not why and self.q is not None:
            why = fence_violation(kin.fk(self.q, self.T_flange_tcp)[:3, 3], self.options.lo,
                                  self.options.hi)
            why = f"start {why}" if why else ""
        text = f"MoveL to {describe_pose(np.asarray(T_base_tcp, float))}"
        refused, timeout = self._gate("arm.MoveL", why, text, timeout)
        if refused is not None:
            return refused
        return ObservedCall(self.inner.move_l(T_base_tcp, timeout=timeout), self._track)


# --- safety state -------------------------------------------------------------------

@dataclass(frozen=True)
class ArmSafety:
    safety_mode: int
    robot_mode: int
    reachable: bool = True
    error: str = ""

    @property
    def stopped(self) -> bool:
        return not self.reachable or self.safety_mode in STOPPED_MODES

    @property
    def emergency(self) -> bool:
        return self.safety_mode in (6, 7)

    def describe(self) -> str:
        if not self.reachable:
            return f"arm service unreachable ({self.error})"
        return f"safety mode {self.safety_mode} ({SAFETY_NAMES.get(self.safety_mode, '?')})"


def arm_safety(cell: Any, timeout: float = 5.0) -> ArmSafety | None:
    """The arm's safety mode through ``ArmService.GetState`` (None: no arm stub)."""
    stub = getattr(getattr(cell, "inner", cell), "arm", None)
    if stub is None:
        return None
    try:
        st = stub.GetState(arm_pb2.GetArmStateRequest(), timeout=timeout)
    except grpc.RpcError as exc:
        return ArmSafety(0, 0, reachable=False, error=f"{exc.code().name}: {exc.details()}")
    return ArmSafety(int(st.safety_mode), int(st.robot_mode))


def set_speed_scaling(cell: Any, scaling: float, timeout: float = 5.0) -> str:
    """Set the speed slider; "" or why not."""
    stub = getattr(getattr(cell, "inner", cell), "arm", None)
    if stub is None:
        return "no arm service"
    try:
        st = stub.SetSpeedScaling(arm_pb2.SetSpeedScalingRequest(scaling=scaling),
                                  timeout=timeout)
    except grpc.RpcError as exc:
        return f"{exc.code().name}: {exc.details()}"
    if abs(st.speed_scaling - scaling) > 1e-6:
        return f"the arm reports speed scaling {st.speed_scaling:g}, not {scaling:g}"
    return ""


# --- the judge ----------------------------------------------------------------------

@dataclass(frozen=True)
class RealJudgement:
    grasp_success: bool  # holding after the lift
    place_success: bool  # + completed + object absent from the pick area
    absent: bool | None  # None: the fresh capture was not taken
    reason: str
    detections: list[tuple[str, np.ndarray, float]] = field(default_factory=list)


def detections_now(cell: Any, timeout: float) -> list[tuple[str, np.ndarray, float]]:
    """Every detection of a fresh capture (class, centroid, score): all classes."""
    inner = cell
    while "inner" in vars(inner):  # the innermost cell (wrappers forward attributes)
        inner = inner.inner
    stub = getattr(inner, "perception", None)
    if stub is not None and hasattr(stub, "Capture"):
        try:
            r = stub.Capture(perception_pb2.CaptureRequest(no_publish=True), timeout=timeout)
        except grpc.RpcError as exc:
            err = map_error("perception.Capture", exc)
            if err.code in NOTHING_DETECTED:
                return []
            raise err from exc
        return [(CLASS_FROM_PROTO.get(o.detection.object_class, "other"),
                 convert.vector_from_proto(o.centroid), float(o.detection.score))
                for o in r.objects]
    try:  # a scripted cell: its best detection of any class
        c: CloudReading = wait_result(cell.capture(None, timeout=timeout), timeout)
    except CallError as err:
        if err.code in NOTHING_DETECTED:
            return []
        raise
    return [(c.object_class, np.asarray(c.centroid, float), c.score)]


def judge_real(cell: Any, out: MachineOutcome, picked: CloudReading | None, poses: CellPoses,
               options: RealCellOptions, *, timeout: float = 30.0,
               calls: list[CallRecord] | None = None) -> RealJudgement:
    """The real-cell judge (module doc): holding after the lift, and after a completed
    place the object gone from the pick area in a fresh capture from the observe pose."""
    held = bool(out.holding)
    if not held:
        return RealJudgement(False, False, None, out.reason or "not holding after the lift")
    if not out.completed:
        return RealJudgement(True, False, None, f"held, but the place did not complete: "
                                                f"{out.reason}")
    if picked is None:
        return RealJudgement(True, False, None, "no picked cloud to judge the pick area by")
    t0 = time.monotonic()
    try:
        call = cell.move_j(poses.observe, timeout=timeout)
        m: Motion = wait_result(call, timeout)
        if calls is not None:
            calls.append(CallRecord(call.name, "judge", time.monotonic() - t0, "OK"))
        if not m.reached:
            return RealJudgement(True, False, None, f"observe pose for the judge not reached: "
                                                    f"{m.reason}")
        dets = detections_now(cell, timeout)
    except CallError as err:
        return RealJudgement(True, False, None, f"judge capture failed: {err}")
    centre = np.asarray(picked.centroid, float)[:2]
    near = [(c, p, s) for c, p, s in dets
            if float(np.linalg.norm(p[:2] - centre)) <= options.pick_area_radius]
    if near:
        c, p, _s = near[0]
        return RealJudgement(True, False, False, f"a {c} is still in the pick area "
                             f"({float(np.linalg.norm(p[:2] - centre)) * 1e3:.0f} mm from the "
                             f"picked centroid) after the place", dets)
    return RealJudgement(True, True, True, "", dets)


def real_spec(index: int, pick_class: str | None, hand: str, model: str) -> TrialSpec:
    """A TrialSpec for a real trial: ``object`` is only a placeholder (no scene is set
    up); the CSV of a real series names the detected class instead."""
    obj = pick_class if pick_class in ("bottle", "bowl", "ball") else "ball"
    return TrialSpec(index=index, seed=0, object=obj, hand=hand, model=model,
                     pick=pick_class or "any")


def calibration_age_days(options: RealCellOptions, today: dt.date | None = None) -> float | None:
    if not options.calibrated:
        return None
    return float(((today or dt.date.today()) - options.calibration_date()).days)
