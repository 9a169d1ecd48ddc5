"""The pick-and-place state machine (DESIGN.md, "Data flow of one pick").

States and the ONE transition table are below. Every active state has a timeout; its
handler only starts calls on the ``Cell`` (each with a deadline no later than the
state's), yields them to the machine, which polls them until the state deadline and
cancels them when it passes. Outcomes of a state are triggers:

- ``ok``       go on to the next state of the sequence;
- ``fail``     the task failed for a task reason (nothing detected, grasp rejected by
               validation, object not held, ...) -> FAILED, the cell is fine;
- ``error``    a call failed (service down, bad reply) or a motion was not completed
               -> FAULT;
- ``timeout``  the state's deadline passed -> FAULT;
- ``retry``    a retry is left after a failure the next attempt may not repeat ->
               REGRASP, then OBSERVE again (re-observe, predict, validate, grasp
               once more). From VERIFY_HOLD (the hold check failed): lower the
               object back, release it, back off. From GRASP (the hand stopped short
               of the grasp pose: it met the object or a neighbour) and APPROACH (it
               stopped short of the pre-grasp): back out the way it came; the next
               prediction is asked to avoid the blocked grasp (``avoid``). From
               VALIDATE (the grasp refused for its cloud: by the source's own
               validation, or as not on the object): nothing to undo; the capture
               looks from the look-again poses first.

What the pipeline is given: the camera pose (the observe pose and the hand-eye
calibration inside perception) and the class to pick (or "any"). On the network and
baseline paths the capture names no scene object; the detection's class chooses the
model. Only the oracle source (the upper bound) asks perception for the sim's
"target" object by name and plans on ground truth.

Entering FAULT stops the arm (``ArmService.Stop``). FAILED, FAULT and DONE are
terminal; firing any trigger there (or an unknown pair anywhere) raises
``InvalidTransition``. The observe pose puts the camera at about 45 deg to the table
(paper, section 5.3, Figure 24); grasp joints come from a pluggable grasp source
(predictor network, paper sections 3.1-3.5, or the sim oracle) and are executed with
MoveJ as in the paper (section 5.2: "the arm is moved using the MoveJ command").
"""

from __future__ import annotations

import enum
import inspect
import logging
import re
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from eyegrasp.errors import InvalidArgument
from eyegrasp.vocabulary import OBJECT_CLASSES
from orchestrator.calls import NOTHING_DETECTED, Call, CallError, Clock
from orchestrator.cell import Cell, CellPoses, CloudReading, GraspProposal, GripperReading, Motion
from orchestrator.grasping import (
    CentroidSource,
    GraspTargets,
    OracleSource,
    PredictorSource,
    grasp_point_check,
    is_side_approach,
    plan_targets,
    tcp_of,
)
from orchestrator.views import look_again_poses

log = logging.getLogger(__name__)


class State(enum.Enum):
    HOME = "home"
    OBSERVE = "observe"
    CAPTURE = "capture"
    PREDICT = "predict"
    VALIDATE = "validate"
    APPROACH = "approach"
    GRASP = "grasp"
    CLOSE = "close"
    LIFT = "lift"
    VERIFY_HOLD = "verify_hold"
    TRANSPORT = "transport"
    RELEASE = "release"
    RETREAT = "retreat"
    REGRASP = "regrasp"
    DONE = "done"
    FAILED = "failed"
    FAULT = "fault"


class Trigger(enum.Enum):
    OK = "ok"
    FAIL = "fail"
    ERROR = "error"
    TIMEOUT = "timeout"
    RETRY = "retry"


S, T = State, Trigger
_ACTIVE = (S.HOME, S.OBSERVE, S.CAPTURE, S.PREDICT, S.VALIDATE, S.APPROACH, S.GRASP,
           S.CLOSE, S.LIFT, S.VERIFY_HOLD, S.TRANSPORT, S.RELEASE, S.RETREAT, S.REGRASP)
TERMINAL = frozenset({S.DONE, S.FAILED, S.FAULT})

# The transition table: (state, trigger) -> next state. Every active state goes on
# with ok, to FAILED with fail, and to FAULT with error or timeout; nothing leaves a
# terminal state.
TRANSITIONS: Mapping[tuple[State, Trigger], State] = MappingProxyType({
    (S.HOME, T.OK): S.OBSERVE,
    (S.OBSERVE, T.OK): S.CAPTURE,
    (S.CAPTURE, T.OK): S.PREDICT,
    (S.PREDICT, T.OK): S.VALIDATE,
    (S.VALIDATE, T.OK): S.APPROACH,
    (S.APPROACH, T.OK): S.GRASP,
    (S.GRASP, T.OK): S.CLOSE,
    (S.CLOSE, T.OK): S.LIFT,
    (S.LIFT, T.OK): S.VERIFY_HOLD,
    (S.VERIFY_HOLD, T.OK): S.TRANSPORT,
    (S.TRANSPORT, T.OK): S.RELEASE,
    (S.RELEASE, T.OK): S.RETREAT,
    (S.RETREAT, T.OK): S.DONE,
    (S.VERIFY_HOLD, T.RETRY): S.REGRASP,
    (S.GRASP, T.RETRY): S.REGRASP,
    (S.APPROACH, T.RETRY): S.REGRASP,
    (S.VALIDATE, T.RETRY): S.REGRASP,
    (S.REGRASP, T.OK): S.OBSERVE,
    **{(s, T.FAIL): S.FAILED for s in _ACTIVE},
    **{(s, T.ERROR): S.FAULT for s in _ACTIVE},
    **{(s, T.TIMEOUT): S.FAULT for s in _ACTIVE},
})

#: The predictor's answer for a (class, hand) without a model of the asked kind
#: ("no model for class ..." / "no obb for class ...", services/predictor/core.py select).
_NO_MODEL = re.compile(r"\bno \w+ for class\b")

# Default per-state timeouts, s (wall clock). Motions in the sim run faster than real
# time; on hardware at full speed the longest move (observe -> place) takes ~6 s.
DEFAULT_TIMEOUTS: Mapping[State, float] = MappingProxyType({
    S.HOME: 30.0, S.OBSERVE: 20.0, S.CAPTURE: 15.0, S.PREDICT: 10.0, S.VALIDATE: 5.0,
    S.APPROACH: 20.0, S.GRASP: 15.0, S.CLOSE: 10.0, S.LIFT: 15.0, S.VERIFY_HOLD: 5.0,
    S.TRANSPORT: 20.0, S.RELEASE: 10.0, S.RETREAT: 30.0, S.REGRASP: 30.0,
})


class InvalidTransition(RuntimeError):
    """A trigger that the transition table does not allow in the current state."""


class Fail(Exception):
    """Raised by a handler: the task failed (-> FAILED)."""


class Fault(Exception):
    """Raised by a handler: the equipment misbehaved (-> FAULT)."""


class Retry(Exception):
    """Raised by VERIFY_HOLD (not held), GRASP or APPROACH (blocked short of the
    target) or VALIDATE (the grasp refused for its cloud): a retry is left (-> REGRASP)."""


@dataclass(frozen=True)
class MachineOptions:
    timeouts: Mapping[State, float] = field(default_factory=lambda: DEFAULT_TIMEOUTS)
    backoff: float = 0.10  # pre-grasp distance along the approach axis, m
    side_rise: float = 0.10  # side approaches: pre-grasp also this much higher, m
    lift: float = 0.15  # lift height, m (success needs >= 0.10 m)
    retreat: float = 0.10  # rise above the place pose after release, m
    min_clearance: float = 0.005  # TCP above the table at the grasp, m
    close_force: float = 0.0  # fraction of max grip force; 0 = the grasp source's / default
    stop_timeout: float = 3.0  # deadline of the Stop issued on FAULT, s
    # A grasp motion the hand's contact with the object stops short of its target is
    # still a grasp when every joint is within this of the target, rad.
    grasp_tolerance: float = 0.05
    # The descent to the release pose stopped by the object touching down is a
    # release when every joint is within this of the target, rad (~5 cm at the TCP).
    release_tolerance: float = 0.12
    # The HOME move stopped this close to home, rad, by contact (an object that settled
    # against the hand at the start) is home: the next move, to observe, rises off it.
    home_tolerance: float = 0.02
    # A lift that ends with the TCP within this of its target, m, raised the object:
    # the arm, loaded with it, stops a few mrad short in some postures (a neighbour's
    # friction, the load's sag: "blocked 0.006 rad short", the object 14.8 of 15 cm
    # up); the hold check that follows and the judge decide the pick.
    lift_tolerance: float = 0.02
    # The move above the place area, loaded, that ends every joint within this of its
    # target got there (the same shortfall: "above the place area not reached: blocked
    # 0.006 rad short" with the bottle 14 cm up), rad.
    carry_tolerance: float = 0.03
    # Inside (grip-by-opening) grasp: held when the jaws stall at least this closed.
    inside_hold_position: float = 0.05
    # When the hold check fails: release, re-observe and try again this many times.
    hold_retries: int = 1
    # When the hand is stopped short of the grasp pose or the pre-grasp (it met the
    # object or a neighbour: "blocked ... short of the target (contact?)"): back out the
    # way it came, re-observe and try again this many times, asking the grasp source to
    # avoid the blocked grasp (a network's grasp is turned away from it:
    # services/predictor/clearance.py). 0: the pick fails there (the grasp) or faults
    # (the pre-grasp), as before.
    blocked_retries: int = 1
    # A grasp refused before the arm moves, by the grasp source's own validation (e.g. the
    # cloud of two touching objects outside the model's training envelope) or as not on
    # the object (its grasp point outside the cloud's bounds + grasp_margin): capture
    # again, from the look-again poses first, and predict again this many times (needs
    # look_again; 0 = the pick fails there, as before).
    refused_retries: int = 1
    # Refuse a grasp whose grasp centre (the TCP) lies further outside the object's
    # cloud bounds than this, m (None: the hand's margin, grasping.grasp_margin)
    grasp_margin: float | None = None
    # Picking "any": the classes to look for first, in this order (the best detection
    # of the first one detected is picked); () = the detector's best detection of any
    # class. E.g. ("bottle",): tall objects first, before the picks of their neighbours
    # can knock them over (docs/results.md "Table clearing").
    pick_order: tuple[str, ...] = ()
    # Nothing of the asked class (or nothing at all) detected from the observe pose: look
    # again from the observe camera turned by each of these angles about the point it
    # looks at, deg, in order, until something is (orchestrator/views.py); () = off.
    look_again: tuple[float, ...] = (25.0, -25.0)

    def __post_init__(self) -> None:
        missing = [s.name for s in _ACTIVE if s not in self.timeouts]
        if missing:
            raise ValueError(f"timeouts missing for states: {', '.join(missing)}")
        bad = {s.name: v for s, v in self.timeouts.items() if not (v > 0 and np.isfinite(v))}
        if bad:
            raise ValueError(f"timeouts must be finite and > 0 s, got {bad}")
        for name in ("backoff", "lift", "retreat", "stop_timeout", "grasp_tolerance",
                     "release_tolerance", "home_tolerance", "lift_tolerance", "carry_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.close_force <= 1.0:
            raise ValueError(f"close_force must be in [0, 1], got {self.close_force}")
        for name in ("hold_retries", "blocked_retries", "refused_retries"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 5):
                raise ValueError(f"{name} must be an integer in 0..5, got {v}")
        bad_cls = [c for c in self.pick_order if c not in OBJECT_CLASSES]
        if bad_cls or len(set(self.pick_order)) != len(self.pick_order):
            raise ValueError(f"pick_order must name distinct classes of {list(OBJECT_CLASSES)}, "
                             f"got {list(self.pick_order)}")
        if len(self.look_again) > 4 or not all(np.isfinite(a) and 0 < abs(a) <= 60
                                               for a in self.look_again):
            raise ValueError(f"look_again must be at most 4 angles, each 0 < |deg| <= 60, "
                             f"got {list(self.look_again)}")


@dataclass(frozen=True)
class StepRecord:
    state: str
    started: float  # s since the trial started
    duration: float
    trigger: str
    reason: str


@dataclass(frozen=True)
class CallRecord:
    name: str
    state: str
    duration: float  # wall time from start to completion (or to the cancel), s
    status: str  # "OK", a gRPC code name, "TIMEOUT"


@dataclass
class MachineOutcome:
    final: State
    failed_state: State | None
    reason: str
    steps: list[StepRecord] = field(default_factory=list)
    calls: list[CallRecord] = field(default_factory=list)
    proposal: GraspProposal | None = None
    holding: bool | None = None
    arm_stopped: bool | None = None  # set when the machine entered FAULT
    wall: float = 0.0
    cloud: CloudReading | None = None
    snapshot: np.ndarray | None = None  # overview image taken after ``snapshot_after``
    attempts: int = 0  # grasp attempts (1 + retries: failed hold check, blocked or refused grasp)
    first_hold: bool | None = None  # the first attempt's hold check (None: not reached)

    @property
    def completed(self) -> bool:
        return self.final is State.DONE

    @property
    def call_time(self) -> float:
        return sum(c.duration for c in self.calls)


Handler = Callable[[], "Generator[Call[Any], Any, None] | None"]


class Machine:
    """One pick-and-place trial on ``cell``. Single use: ``run()`` once."""

    def __init__(self, cell: Cell, poses: CellPoses, object_class: str | None, hand: str,
                 source: PredictorSource | OracleSource | CentroidSource, options: MachineOptions | None = None,
                 clock: Clock = time.monotonic, snapshot_after: State | None = None) -> None:
        self.cell = cell
        self.snapshot_after = snapshot_after
        self.snapshot: np.ndarray | None = None
        self.poses = poses
        self.object_class = object_class
        self.hand = hand
        self.source = source
        self.options = options or MachineOptions()
        self.clock = clock
        self.state = State.HOME
        self.q: np.ndarray | None = None
        self.cloud: CloudReading | None = None
        self.proposal: GraspProposal | None = None
        self.targets: GraspTargets | None = None
        self.holding: bool | None = None
        self.attempts = 0
        self._hold_failures = 0  # failed hold checks so far
        self._blocked = 0  # grasps / pre-grasps blocked short of their target so far
        self._refused = 0  # grasps refused before the arm moved, retried so far
        self._look_first = False  # the next capture starts from the look-again poses
        self._retry_from: State | None = None  # the state whose Retry led to REGRASP
        #: TCP poses (4x4, base) of the grasps blocked so far: the next prediction avoids them
        self.avoid: list[np.ndarray] = []
        self._absent: list[str] = []
        self._views: list[np.ndarray] | None = None  # the look-again poses, computed once
        self._inflight: Call[Any] | None = None  # the call a state waits on
        self.first_hold: bool | None = None
        self._deadline = 0.0
        self._t0 = 0.0
        self._calls: list[CallRecord] = []
        self._handlers: dict[State, Handler] = {
            S.HOME: self._home, S.OBSERVE: self._observe, S.CAPTURE: self._capture,
            S.PREDICT: self._predict, S.VALIDATE: self._validate, S.APPROACH: self._approach,
            S.GRASP: self._grasp, S.CLOSE: self._close, S.LIFT: self._lift,
            S.VERIFY_HOLD: self._verify_hold, S.TRANSPORT: self._transport,
            S.RELEASE: self._release, S.RETREAT: self._retreat, S.REGRASP: self._regrasp,
        }

    # --- the table ----------------------------------------------------------------
    def fire(self, trigger: Trigger) -> State:
        """Applies ``trigger``; raises ``InvalidTransition`` when the table has no entry."""
        nxt = TRANSITIONS.get((self.state, trigger))
        if nxt is None:
            raise InvalidTransition(f"trigger {trigger.value!r} is not allowed in state "
                                    f"{self.state.name}")
        self.state = nxt
        return nxt

    # --- the runner ---------------------------------------------------------------
    def remaining(self) -> float:
        """Seconds left before the current state's deadline (the calls' deadlines)."""
        return max(0.0, self._deadline - self.clock())

    def run(self) -> MachineOutcome:
        if self.state is not State.HOME or self._t0:
            raise InvalidTransition("a Machine runs one trial; create a new one")
        self._t0 = self.clock()
        steps: list[StepRecord] = []
        failed_state: State | None = None
        reason = ""
        while self.state not in TERMINAL:
            state = self.state
            started = self.clock()
            self._deadline = started + self.options.timeouts[state]
            try:
                trigger, why = self._run_state(state)
            except BaseException:  # KeyboardInterrupt/SystemExit: stop the arm, re-raise
                # cancel the call in flight first: a motion the arm has not started yet is
                # then refused (the Stop sent next may overtake it on its way to the arm,
                # find nothing moving, and the motion would start after it), one that has
                # started is stopped by its cancellation and by the Stop. Best effort: a
                # call a handler has started but not yet handed back is not known here.
                try:
                    if self._inflight is not None:
                        self._inflight.cancel()
                except Exception:
                    log.exception("could not cancel the call in flight")
                finally:  # a second Ctrl-C during the cancel still stops the arm
                    self._stop_arm()
                raise
            steps.append(StepRecord(state.value, started - self._t0, self.clock() - started,
                                    trigger.value, why))
            if trigger is not Trigger.OK:
                failed_state, reason = state, why
            elif state is self.snapshot_after:
                self.snapshot = self._take_snapshot()
            self.fire(trigger)
        outcome = MachineOutcome(final=self.state, failed_state=failed_state, reason=reason,
                                 steps=steps, calls=self._calls, proposal=self.proposal,
                                 holding=self.holding, cloud=self.cloud,
                                 snapshot=self.snapshot, attempts=self.attempts,
                                 first_hold=self.first_hold)
        if self.state is State.FAULT:
            outcome.arm_stopped = self._stop_arm()
        outcome.wall = self.clock() - self._t0
        return outcome

    def _run_state(self, state: State) -> tuple[Trigger, str]:
        self._inflight = None
        try:
            gen = self._handlers[state]()
            if not inspect.isgenerator(gen):
                return Trigger.OK, ""
            call = self._inflight = next(gen)
            while True:
                if not call.wait(self.remaining()):
                    call.cancel()
                    self._record(call, state, "TIMEOUT")
                    gen.close()
                    timeout = self.options.timeouts[state]
                    return Trigger.TIMEOUT, (f"{call.name} not finished within the "
                                             f"{timeout:g} s timeout of {state.name}")
                try:
                    value = call.result()
                except CallError as err:
                    if err.code == "DEADLINE_EXCEEDED" and self.remaining() < 0.05:
                        # the call's deadline is the state's: the same timeout, whichever
                        # clock noticed it first (the transport's or ours)
                        self._record(call, state, "TIMEOUT")
                        gen.close()
                        timeout = self.options.timeouts[state]
                        return Trigger.TIMEOUT, (f"{call.name} not finished within the "
                                                 f"{timeout:g} s timeout of {state.name}")
                    self._record(call, state, err.code)
                    self._inflight = None
                    call = self._inflight = gen.throw(err)
                else:
                    self._record(call, state, "OK")
                    self._inflight = None
                    call = self._inflight = gen.send(value)
        except StopIteration:
            self._inflight = None
            return Trigger.OK, ""
        except Retry as exc:
            self._retry_from = state
            return Trigger.RETRY, str(exc)
        except Fail as exc:
            return Trigger.FAIL, str(exc)
        except Fault as exc:
            return Trigger.ERROR, str(exc)
        except CallError as exc:
            return Trigger.ERROR, str(exc)
        except Exception as exc:  # a bug or a bad value from a cell: fault, keep the series
            log.exception("unexpected error in state %s", state.name)
            return Trigger.ERROR, f"internal error in {state.name}: {exc!r}"

    def _record(self, call: Call[Any], state: State, status: str) -> None:
        end = call.finished if call.finished is not None else self.clock()
        self._calls.append(CallRecord(call.name, state.value, max(0.0, end - call.started),
                                      status))

    def _take_snapshot(self) -> np.ndarray | None:
        """Overview picture (sim) between two states; a failure only loses the picture."""
        timeout = self.options.stop_timeout * 3
        call = self.cell.overview(timeout=timeout)
        if not call.wait(timeout):
            call.cancel()
            self._record(call, self.state, "TIMEOUT")
            return None
        try:
            img = call.result()
        except CallError as err:
            self._record(call, self.state, err.code)
            return None
        self._record(call, self.state, "OK")
        return img

    def _stop_arm(self) -> bool:
        """Best-effort Stop with its own deadline; True when the arm confirmed it."""
        timeout = self.options.stop_timeout
        try:
            call = self.cell.stop_arm(timeout=timeout)
        except Exception:
            log.exception("could not start the arm stop")
            return False
        try:
            if not call.wait(timeout):
                call.cancel()
                self._record(call, State.FAULT, "TIMEOUT")
                return False
            call.result()
        except CallError as err:
            self._record(call, State.FAULT, err.code)
            return False
        self._record(call, State.FAULT, "OK")
        return True

    # --- handlers: start calls, look at results, raise Fail/Fault -------------------
    def _motion(self, motion: Motion, what: str, *, task: bool = False) -> None:
        self.q = motion.q
        if not motion.reached:
            msg = f"{what} not reached: {motion.reason or 'no reason given'}"
            raise Fail(msg) if task else Fault(msg)

    def _home(self) -> Generator[Call[Any], Any, None]:
        g: GripperReading = yield self.cell.gripper_open(timeout=self.remaining())
        if g.fault:
            raise Fault(f"gripper fault: {g.fault}")
        m: Motion = yield self.cell.move_j(self.poses.home, timeout=self.remaining())
        if self._stopped_by_contact(m, self.poses.home, self.options.home_tolerance):
            return
        self._motion(m, "home pose")

    def _observe(self) -> Generator[Call[Any], Any, None]:
        m: Motion = yield self.cell.move_j(self.poses.observe, timeout=self.remaining())
        self._motion(m, "observe pose")

    @property
    def privileged(self) -> bool:
        """The oracle source: it may name the sim's target object and plan on ground truth."""
        return isinstance(self.source, OracleSource)

    def _capture(self) -> Generator[Call[Any], Any, None]:
        """Capture from the observe pose; where nothing usable is detected, look again
        from each ``look_again`` pose (the camera turned about the point it looks at)."""
        self.attempts += 1
        views = self._look_again_poses()
        # (joints to move to first, what they are): from where the arm is (the observe
        # pose), then each look-again pose; after a grasp refused for its cloud, the
        # look-again poses first and the observe pose last
        looks = [(q, f"look-again pose {k + 1} ({self.options.look_again[k]:+g} deg)")
                 for k, q in enumerate(views)]
        stops: list[tuple[np.ndarray | None, str]] = [(None, ""), *looks]
        if self._look_first and views:
            stops = [*looks, (self.poses.observe, "observe pose")]
        self._look_first = False
        err: CallError | None = None
        for q, what in stops:
            if q is not None:
                m: Motion = yield self.cell.move_j(q, timeout=self.remaining())
                self._motion(m, what)
            err = yield from self._capture_once()
            if err is None:
                return
        assert err is not None
        looked = f" (looked from {len(views) + 1} poses)" if views else ""
        raise Fail(f"no usable {self.object_class or 'object'} cloud: {err.message}{looked}") from err

    def _look_again_poses(self) -> list[np.ndarray]:
        if self._views is None:
            self._views = []
            if self.options.look_again:
                try:
                    self._views = look_again_poses(self.poses.observe, self.options.look_again,
                                                   table_height=self.poses.table_height)
                except InvalidArgument as err:  # an observe pose that does not look down
                    log.warning("no look-again poses: %s", err)
        return self._views

    def _capture_once(self) -> Generator[Call[Any], Any, CallError | None]:
        """One capture from where the camera is: sets ``cloud``, or returns the error of
        a capture that detected nothing usable."""
        # network / baseline paths: the class to pick (or any), never a scene object name
        name = "target" if self.privileged else ""
        self._absent = []  # classes this capture found absent (not looked for again)
        if self.object_class is None and not self.privileged:  # "any": pick_order first
            cloud = yield from self._capture_first_of(self.options.pick_order, self._absent)
            if cloud is not None:
                self.cloud = cloud
                return None
        try:
            self.cloud = yield self.cell.capture(self.object_class, timeout=self.remaining(),
                                                 object_name=name)
        except CallError as err:
            if err.code in NOTHING_DETECTED:
                return err
            raise
        return None

    def _predict(self) -> Generator[Call[Any], Any, None]:
        assert self.cloud is not None
        tried: list[str] = list(self._absent)  # the pick_order classes found absent
        while True:
            # the detection's class selects the model (the oracle plans its own target)
            cls = (self.object_class or self.cloud.object_class) if self.privileged \
                else self.cloud.object_class
            try:
                self.proposal = yield self.source.propose(self.cell, self.cloud, cls, self.hand,
                                                          self.q, timeout=self.remaining(),
                                                          avoid=tuple(self.avoid))
                return
            except CallError as err:
                # a class without a model (e.g. "other"): an outcome of the pick, not a fault
                if not (err.code == "FAILED_PRECONDITION" and _NO_MODEL.search(err.message)):
                    raise
                tried.append(cls)
                if self.object_class is not None or self.privileged:
                    raise Fail(f"no model: {err.message}") from err
                # picking "any": the best detection of a class that has a model instead
                # (not the classes tried: those without a model and the pick_order
                # classes this attempt's capture found absent)
                cloud = yield from self._capture_other_class(tried)
                if cloud is None:
                    raise Fail(f"no model: no detection of a class with a model (tried "
                               f"{', '.join(tried)}); {err.message}") from err
                self.cloud = cloud

    def _capture_other_class(self, tried: list[str]) -> Generator[Call[Any], Any, CloudReading | None]:
        """A pick of "any" whose best detection has no model: the best detection of the
        next class not yet tried (``pick_order`` first, then OBJECT_CLASSES order), or
        None when there is none."""
        order = list(self.options.pick_order) + [c for c in OBJECT_CLASSES
                                                 if c not in self.options.pick_order]
        return (yield from self._capture_first_of(order, tried))

    def _capture_first_of(self, classes: Sequence[str], tried: list[str]
                          ) -> Generator[Call[Any], Any, CloudReading | None]:
        """The capture of the first of ``classes`` not in ``tried`` that is detected, or
        None; the classes found absent are appended to ``tried``."""
        for c in classes:
            if c in tried:
                continue
            try:
                cloud: CloudReading = yield self.cell.capture(c, timeout=self.remaining())
            except CallError as err:
                if err.code in NOTHING_DETECTED:  # none of that class
                    tried.append(c)
                    continue
                raise
            return cloud
        return None

    def _validate(self) -> None:
        p = self.proposal
        assert p is not None
        if not p.ok:
            self._retry_refused(f"{p.source} rejected its grasp: {'; '.join(p.reasons) or 'invalid'}")
        given = (p.place_above, p.place) if p.place_above is not None and p.place is not None \
            else None
        targets, why = plan_targets(
            p.grasp, self.poses.T_flange_tcp, table_height=self.poses.table_height,
            backoff=self.options.backoff, lift=self.options.lift,
            min_clearance=self.options.min_clearance, pregrasp_q=p.pregrasp,
            workspace_min=self.poses.workspace_min, workspace_max=self.poses.workspace_max,
            place=given, object_xy=None if self.cloud is None else self.cloud.centroid[:2],
            T_base_place=self.poses.T_base_place, side_rise=self.options.side_rise)
        if targets is None:
            raise Fail(f"grasp from {p.source} is not executable: {why}")
        if self.cloud is not None:  # the grasp must be on the object (also checked by the predictor)
            why = grasp_point_check(targets.T_grasp, self.cloud.xyz, self.hand,
                                    self.options.grasp_margin)
            if why:
                self._retry_refused(f"grasp from {p.source} is not on the object: {why}")
        self.targets = targets

    def _retry_refused(self, msg: str) -> None:
        """A grasp refused before the arm moved: with a ``refused_retries`` left (and
        look-again poses to look from), retry with a capture from those poses first
        (-> REGRASP -> OBSERVE); else the pick fails."""
        if self._refused < self.options.refused_retries and self._look_again_poses():
            self._refused += 1
            self._look_first = True
            raise Retry(f"{msg}; looking from the other camera poses (attempt {self.attempts + 1})")
        raise Fail(msg)

    def _approach(self) -> Generator[Call[Any], Any, None]:
        assert self.targets is not None
        if self.proposal is not None and self.proposal.grip_by_opening:
            # inside grasp: enter with the jaws closed, grip by opening them
            g: GripperReading = yield self.cell.gripper_close(0.0, timeout=self.remaining())
            if g.fault:
                raise Fault(f"gripper fault: {g.fault}")
        try:
            m: Motion = yield self.cell.move_j(self.targets.pregrasp, timeout=self.remaining())
        except CallError as err:
            if err.code == "INVALID_ARGUMENT":  # the arm's safety gate refused it: bad grasp
                raise Fail(f"arm refused the pre-grasp: {err.message}") from err
            raise
        self._retry_blocked(m, "pre-grasp")
        self._motion(m, "pre-grasp")

    def _grasp(self) -> Generator[Call[Any], Any, None]:
        assert self.targets is not None
        try:
            m: Motion = yield self.cell.move_j(self.targets.grasp, timeout=self.remaining())
        except CallError as err:
            if err.code == "INVALID_ARGUMENT":
                raise Fail(f"arm refused the grasp pose: {err.message}") from err
            raise
        if self._stopped_by_contact(m, self.targets.grasp):  # close anyway
            return
        self._retry_blocked(m, "grasp pose")
        self._motion(m, "grasp pose", task=True)

    def _retry_blocked(self, m: Motion, what: str) -> None:
        """A motion to ``what`` (the grasp pose or the pre-grasp) that stopped short (not
        reached, where it is known): with a ``blocked_retries`` left, remember the grasp
        to avoid and retry (-> REGRASP); else nothing (the caller fails or faults)."""
        if m.reached or not np.all(np.isfinite(m.q)) or self._blocked >= self.options.blocked_retries:
            return
        assert self.targets is not None
        self.q = m.q
        self._blocked += 1
        self.avoid.append(self.targets.T_grasp.copy())
        raise Retry(f"{what} not reached: {m.reason or 'no reason given'}; backing out and "
                    f"trying another grasp (attempt {self.attempts + 1})")

    def _close(self) -> Generator[Call[Any], Any, None]:
        force = self.options.close_force or (self.proposal.close_force if self.proposal else 0)
        if self._by_opening():
            g: GripperReading = yield self.cell.gripper_open(timeout=self.remaining())
        else:
            g = yield self.cell.gripper_close(force, timeout=self.remaining())
        if g.fault:
            raise Fault(f"gripper fault: {g.fault}")

    def _lift(self) -> Generator[Call[Any], Any, None]:
        assert self.targets is not None
        m: Motion = yield self.cell.move_l(self.targets.T_lift, timeout=self.remaining())
        if not m.reached and np.all(np.isfinite(m.q)):
            short = float(np.linalg.norm(tcp_of(m.q, self.poses.T_flange_tcp)[:3, 3]
                                         - self.targets.T_lift[:3, 3]))
            if short <= self.options.lift_tolerance:
                self.q = m.q  # up, a little short of the target (see lift_tolerance)
                return
        self._motion(m, "lift", task=True)

    def _verify_hold(self) -> Generator[Call[Any], Any, None]:
        g: GripperReading = yield self.cell.gripper_state(timeout=self.remaining())
        # an inside grasp holds when the opening jaws are stopped short of fully open
        # (grippers report "holding" only for closing on an object)
        self.holding = g.holding or (self._by_opening()
                                     and g.position >= self.options.inside_hold_position)
        if self.first_hold is None:
            self.first_hold = self.holding
        if not self.holding:
            why = f"object not held after the lift (gripper at {g.position:.2f})"
            self._hold_failures += 1
            if self._hold_failures <= self.options.hold_retries:
                raise Retry(f"{why}; releasing and trying again (attempt {self.attempts + 1})")
            raise Fail(why + (f" (after {self.attempts} attempts)" if self.attempts > 1 else ""))

    def _stopped_by_contact(self, m: Motion, target: np.ndarray,
                            tolerance: float | None = None) -> bool:
        """A motion towards contact (grasp, release on the table) that stopped within
        ``tolerance`` (default ``grasp_tolerance``) of its target did its job."""
        if m.reached or not np.all(np.isfinite(m.q)):
            if m.reached and np.all(np.isfinite(m.q)):
                self.q = m.q  # where it is (the retreat rises from the release pose)
            return m.reached
        tol = self.options.grasp_tolerance if tolerance is None else tolerance
        if float(np.abs(m.q - target).max()) <= tol:
            self.q = m.q
            return True
        return False

    def _by_opening(self) -> bool:
        return self.proposal is not None and self.proposal.grip_by_opening

    def _transport(self) -> Generator[Call[Any], Any, None]:
        t = self.targets
        if t is not None and t.place_above is not None and t.place is not None:
            m: Motion = yield self.cell.move_j(t.place_above, timeout=self.remaining())
            if not self._stopped_by_contact(m, t.place_above, self.options.carry_tolerance):
                self._motion(m, "above the place area")
            m = yield self.cell.move_j(t.place, timeout=self.remaining())
            # the object touched down early (a bowl hanging from its rim reaches the
            # table before the hand does): release there
            if not self._stopped_by_contact(m, t.place, self.options.release_tolerance):
                self._motion(m, "release pose")
            return
        m = yield self.cell.move_j(self.poses.place, timeout=self.remaining())
        self._motion(m, "place pose")

    def _release(self) -> Generator[Call[Any], Any, None]:
        if self._by_opening():
            g: GripperReading = yield self.cell.gripper_close(0.0, timeout=self.remaining())
        else:
            g = yield self.cell.gripper_open(timeout=self.remaining())
        if g.fault:
            raise Fault(f"gripper fault: {g.fault}")

    def _regrasp(self) -> Generator[Call[Any], Any, None]:
        """After a failed hold check: lower back to the grasp pose (whatever is still in
        the hand goes back onto the table, not dropped from the lift height), release,
        back off along the approach. After a grasp blocked short of the grasp pose: back
        to the pre-grasp, the way it came (MoveJ, the reverse of the move in); after a
        blocked pre-grasp nothing here (the move to the observe pose that follows is the
        reverse of the one out), nor after a grasp refused before the arm moved. The
        machine then observes again."""
        if self._retry_from is State.VERIFY_HOLD:
            yield from self._set_down_and_back_off()
        elif self._retry_from in (State.GRASP, State.APPROACH):
            assert self.targets is not None
            if self._retry_from is State.GRASP:
                m: Motion = yield self.cell.move_j(self.targets.pregrasp, timeout=self.remaining())
                self._motion(m, "back-out to the pre-grasp")
            if self._by_opening():  # an inside grasp went in with its jaws closed
                g: GripperReading = yield self.cell.gripper_open(timeout=self.remaining())
                if g.fault:
                    raise Fault(f"gripper fault: {g.fault}")
        self.proposal, self.targets, self.holding, self.cloud = None, None, None, None

    def _set_down_and_back_off(self) -> Generator[Call[Any], Any, None]:
        """REGRASP after a failed hold check: set down at the grasp pose, release, back off."""
        assert self.targets is not None
        m: Motion = yield self.cell.move_l(self.targets.T_grasp, timeout=self.remaining())
        if not self._stopped_by_contact(m, self.targets.grasp):
            self.q = m.q  # set down short of the grasp pose: release there
        yield from self._release()
        T_back = self.targets.T_grasp.copy()
        T_back[:3, 3] -= self.options.backoff * T_back[:3, 2]
        m = yield self.cell.move_l(T_back, timeout=self.remaining())
        if not m.reached and np.all(np.isfinite(m.q)):
            # the open hand caught on the object (or a neighbour) backing out: rise
            # straight up from where it stopped instead
            T_up = tcp_of(m.q, self.poses.T_flange_tcp)
            T_up[2, 3] += self.options.retreat
            m = yield self.cell.move_l(T_up, timeout=self.remaining())
            self._motion(m, "rise after a blocked back-off")
        self._motion(m, "back-off after the release")

    def _retreat(self) -> Generator[Call[Any], Any, None]:
        q = self.q if self.q is not None else self.poses.place
        T_up = tcp_of(q, self.poses.T_flange_tcp)
        if is_side_approach(T_up):
            # a side grasp backs out along its approach first: rising straight up drags
            # the open hand along a tall object (and catches an overhang) and tips it
            T_back = T_up.copy()
            T_back[:3, 3] -= self.options.backoff * T_up[:3, 2]
            try:
                m: Motion = yield self.cell.move_l(T_back, timeout=self.remaining())
            except CallError as err:
                if err.code != "INVALID_ARGUMENT":  # unreachable back-out: rise from here
                    raise
            else:
                self._motion(m, "back-out after the release")
                T_up = T_back.copy()
        z_up = T_up[2, 3] + self.options.retreat
        t = self.targets
        if t is not None and t.place_above is not None:
            # at least ``retreat`` above the pose above the place area: the move home
            # then clears the placed object (a tall one reaches above the release pose)
            z_up = max(z_up, float(tcp_of(t.place_above, self.poses.T_flange_tcp)[2, 3])
                       + self.options.retreat)
        T_up[2, 3] = z_up
        m = yield self.cell.move_l(T_up, timeout=self.remaining())
        self._motion(m, "retreat")
        m = yield self.cell.move_j(self.poses.home, timeout=self.remaining())
        self._motion(m, "home pose")
