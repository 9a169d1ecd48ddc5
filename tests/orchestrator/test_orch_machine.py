"""State machine with scripted fakes: every transition, every timeout, every fault."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from orch_scripted import GRASP_Q, T_FLANGE_TCP, FakeClock, ScriptedCell, poses

from orchestrator.calls import CallError
from orchestrator.cell import GripperReading, Motion
from orchestrator.grasping import OracleSource, PredictorSource, plan_targets, tcp_of
from orchestrator.machine import (
    DEFAULT_TIMEOUTS,
    TERMINAL,
    TRANSITIONS,
    InvalidTransition,
    Machine,
    MachineOptions,
    State,
    Trigger,
)

ACTIVE = [s for s in State if s not in TERMINAL]
# the states of a pick that goes right first time (REGRASP only follows a retry)
HAPPY = [s for s in ACTIVE if s is not State.REGRASP]
SEQUENCE = [*HAPPY, State.DONE]

# The calls each active state makes on a successful pick (oracle source).
CALLS_BY_STATE = {
    State.HOME: ["gripper_open", "move_j"],
    State.OBSERVE: ["move_j"],
    State.CAPTURE: ["capture"],
    State.PREDICT: ["plan_grasp"],
    State.VALIDATE: [],
    State.APPROACH: ["move_j"],
    State.GRASP: ["move_j"],
    State.CLOSE: ["gripper_close"],
    State.LIFT: ["move_l"],
    State.VERIFY_HOLD: ["gripper_state"],
    State.TRANSPORT: ["move_j"],
    State.RELEASE: ["gripper_open"],
    State.RETREAT: ["move_l", "move_j"],
    State.REGRASP: ["move_l", "gripper_open", "move_l"],
}
CALLING_STATES = [s for s in HAPPY if CALLS_BY_STATE[s]]


def make(source=None, options=None, cell=None):
    cell = cell or ScriptedCell()
    m = Machine(cell, poses(), "bottle", "two_finger", source or OracleSource(),
                options or MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    return cell, m


# --- the table ----------------------------------------------------------------------

def test_table_is_the_documented_sequence() -> None:
    for a, b in itertools.pairwise(SEQUENCE):
        assert TRANSITIONS[(a, Trigger.OK)] is b
    for s in ACTIVE:
        assert TRANSITIONS[(s, Trigger.FAIL)] is State.FAILED
        assert TRANSITIONS[(s, Trigger.ERROR)] is State.FAULT
        assert TRANSITIONS[(s, Trigger.TIMEOUT)] is State.FAULT
    assert TRANSITIONS[(State.VERIFY_HOLD, Trigger.RETRY)] is State.REGRASP
    assert TRANSITIONS[(State.GRASP, Trigger.RETRY)] is State.REGRASP
    assert TRANSITIONS[(State.APPROACH, Trigger.RETRY)] is State.REGRASP
    assert TRANSITIONS[(State.VALIDATE, Trigger.RETRY)] is State.REGRASP
    assert TRANSITIONS[(State.REGRASP, Trigger.OK)] is State.OBSERVE
    assert len(TRANSITIONS) == 4 * len(ACTIVE) + 4
    assert set(DEFAULT_TIMEOUTS) == set(ACTIVE)


@pytest.mark.parametrize("terminal", sorted(TERMINAL, key=lambda s: s.value))
@pytest.mark.parametrize("trigger", list(Trigger))
def test_invalid_trigger_raises_and_keeps_state(terminal: State, trigger: Trigger) -> None:
    _, m = make()
    m.state = terminal
    with pytest.raises(InvalidTransition, match=terminal.name):
        m.fire(trigger)
    assert m.state is terminal


def test_fire_follows_the_table() -> None:
    _, m = make()
    for expected in SEQUENCE[1:]:
        assert m.fire(Trigger.OK) is expected
    assert m.state is State.DONE


# --- a full pick ----------------------------------------------------------------------

def test_successful_pick_visits_every_state_in_order() -> None:
    cell, m = make()
    out = m.run()
    assert out.final is State.DONE and out.completed
    assert out.failed_state is None and out.reason == ""
    assert [s.state for s in out.steps] == [s.value for s in HAPPY]
    assert all(s.trigger == "ok" for s in out.steps)
    expected = [c for s in HAPPY for c in CALLS_BY_STATE[s]]
    assert cell.methods() == expected
    assert [i.state for i in cell.issued] == [s for s in HAPPY for _ in CALLS_BY_STATE[s]]
    assert out.arm_stopped is None and out.holding is True
    # per-call timing: each scripted call takes 0.05 s on the fake clock
    assert len(out.calls) == len(expected)
    assert out.call_time == pytest.approx(0.05 * len(expected))
    assert out.wall == pytest.approx(out.call_time)


def test_motion_targets() -> None:
    cell, m = make()
    m.run()
    moves = [i for i in cell.issued if i.method in ("move_j", "move_l")]
    p = poses()
    np.testing.assert_allclose(moves[0].args[0], p.home)
    np.testing.assert_allclose(moves[1].args[0], p.observe)
    targets, _ = plan_targets(GRASP_Q, T_FLANGE_TCP, table_height=0.0, backoff=0.10,
                              lift=0.15, min_clearance=0.005)
    np.testing.assert_allclose(moves[2].args[0], targets.pregrasp)
    np.testing.assert_allclose(moves[3].args[0], GRASP_Q)
    T_lift = moves[4].args[0]
    T_grasp = tcp_of(GRASP_Q, T_FLANGE_TCP)
    np.testing.assert_allclose(T_lift[:3, :3], T_grasp[:3, :3], atol=1e-12)
    np.testing.assert_allclose(T_lift[:3, 3] - T_grasp[:3, 3], [0, 0, 0.15], atol=1e-12)
    np.testing.assert_allclose(moves[5].args[0], p.place)
    np.testing.assert_allclose(moves[7].args[0], p.home)


def test_every_call_deadline_is_within_its_state_timeout() -> None:
    cell, m = make()
    m.run()
    for issued in cell.issued:
        assert 0 < issued.timeout <= DEFAULT_TIMEOUTS[issued.state]
    # the second call of a state gets what the first left over
    home = [i for i in cell.issued if i.state is State.HOME]
    assert home[1].timeout == pytest.approx(DEFAULT_TIMEOUTS[State.HOME] - 0.05)


def test_predictor_source_calls_predict_with_the_model_kind() -> None:
    cell, m = make(source=PredictorSource("min_pnet"))
    out = m.run()
    assert out.completed
    pred = [i for i in cell.issued if i.method == "predict"]
    assert len(pred) == 1 and "plan_grasp" not in cell.methods()
    _cloud, cls, hand, model = pred[0].args
    assert (cls, hand, model) == ("bottle", "two_finger", "min_pnet")


def test_run_is_single_use() -> None:
    _, m = make()
    m.run()
    with pytest.raises(InvalidTransition):
        m.run()


# --- timeouts -------------------------------------------------------------------------

@pytest.mark.parametrize("state", CALLING_STATES, ids=lambda s: s.name)
def test_timeout_in_every_state_faults_and_stops_the_arm(state: State) -> None:
    cell, m = make()
    method = CALLS_BY_STATE[state][-1]
    cell.on(state, method, hang=True)
    out = m.run()
    assert out.final is State.FAULT
    assert out.failed_state is state
    assert out.steps[-1].trigger == "timeout"
    assert f"timeout of {state.name}" in out.reason
    hung = [i for i in cell.issued if i.state is state and i.method == method][-1]
    assert hung.call.cancelled
    assert out.steps[-1].duration == pytest.approx(DEFAULT_TIMEOUTS[state])
    assert cell.methods()[-1] == "stop_arm" and out.arm_stopped is True
    assert any(c.status == "TIMEOUT" for c in out.calls)


def test_slow_but_finished_call_is_not_a_timeout() -> None:
    cell, m = make()
    cell.on(State.TRANSPORT, "move_j", duration=DEFAULT_TIMEOUTS[State.TRANSPORT] - 0.01)
    assert m.run().completed


def test_two_calls_share_the_state_timeout() -> None:
    cell, m = make()
    half = DEFAULT_TIMEOUTS[State.RETREAT] * 0.6
    cell.on(State.RETREAT, "move_l", duration=half)
    cell.on(State.RETREAT, "move_j", duration=half)  # 1.2 x the timeout in total
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is State.RETREAT


def test_custom_timeouts_are_used() -> None:
    timeouts = {**DEFAULT_TIMEOUTS, State.CAPTURE: 0.5}
    cell, m = make(options=MachineOptions(timeouts=timeouts))
    cell.on(State.CAPTURE, "capture", duration=0.6)
    out = m.run()
    assert out.failed_state is State.CAPTURE and "0.5 s timeout" in out.reason


# --- errors and faults ----------------------------------------------------------------

@pytest.mark.parametrize("state", CALLING_STATES, ids=lambda s: s.name)
def test_unavailable_service_in_every_state_faults(state: State) -> None:
    cell, m = make()
    method = CALLS_BY_STATE[state][0]
    cell.on(state, method, error=CallError(f"x.{method}", "UNAVAILABLE", "connection refused"))
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is state
    assert "UNAVAILABLE" in out.reason and "connection refused" in out.reason
    assert out.steps[-1].trigger == "error"
    assert cell.methods()[-1] == "stop_arm" and out.arm_stopped is True


@pytest.mark.parametrize("state,method", [
    (State.HOME, "move_j"), (State.OBSERVE, "move_j"), (State.APPROACH, "move_j"),
    (State.TRANSPORT, "move_j"), (State.RETREAT, "move_l")])
def test_motion_not_reached_is_a_fault(state: State, method: str) -> None:
    """(A pre-grasp not reached is retried once first, and faults the second time.)"""
    cell, m = make()
    cell.on(state, method, value=Motion(False, "protective stop", 0.3, np.zeros(6)))
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is state
    assert "protective stop" in out.reason
    if state is State.APPROACH:
        assert out.attempts == 2 and [s.state for s in out.steps].count("regrasp") == 1


@pytest.mark.parametrize("state,method", [
    (State.HOME, "gripper_open"), (State.CLOSE, "gripper_close"),
    (State.RELEASE, "gripper_open")])
def test_gripper_fault_is_a_fault(state: State, method: str) -> None:
    cell, m = make()
    cell.on(state, method, value=GripperReading(False, 0.0, fault="overcurrent"))
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is state
    assert "overcurrent" in out.reason


def test_stop_that_fails_is_reported() -> None:
    cell, m = make()
    cell.on(State.OBSERVE, "move_j", error=CallError("arm.MoveJ", "UNAVAILABLE", "down"))
    cell.on(None, "stop_arm", error=CallError("arm.Stop", "UNAVAILABLE", "down"))
    out = m.run()
    assert out.final is State.FAULT and out.arm_stopped is False


def test_stop_that_hangs_is_bounded() -> None:
    cell, m = make()
    cell.on(State.LIFT, "move_l", error=CallError("arm.MoveL", "INTERNAL", "boom"))
    cell.on(None, "stop_arm", hang=True)
    t0 = cell.clock()
    out = m.run()
    assert out.arm_stopped is False
    assert cell.issued[-1].call.cancelled
    assert out.wall == pytest.approx(cell.clock() - t0)


def test_interrupt_stops_the_arm_and_propagates() -> None:
    cell, m = make()
    cell.on(State.TRANSPORT, "move_j", interrupt=True)
    with pytest.raises(KeyboardInterrupt):
        m.run()
    assert cell.methods()[-1] == "stop_arm"


def test_unexpected_exception_in_a_cell_is_a_fault() -> None:
    cell, m = make()

    def boom(*_a, **_k):
        raise ValueError("bad cloud")
    cell.capture = boom  # type: ignore[method-assign]
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is State.CAPTURE
    assert "bad cloud" in out.reason


# --- task failures --------------------------------------------------------------------

def test_nothing_detected_fails_the_trial_without_fault() -> None:
    cell, m = make()
    cell.on(State.CAPTURE, "capture",
            error=CallError("perception.Capture", "FAILED_PRECONDITION", "no bottle detected"))
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.CAPTURE
    assert "no bottle detected" in out.reason and out.steps[-1].trigger == "fail"
    assert "stop_arm" not in cell.methods() and out.arm_stopped is None


@pytest.mark.parametrize("options,attempts", [
    (MachineOptions(), 2),  # one retry, from the look-again poses first
    (MachineOptions(refused_retries=0), 1),
    (MachineOptions(look_again=()), 1),  # nowhere else to look from: no retry
])
def test_rejected_prediction_fails_in_validate(options: MachineOptions, attempts: int) -> None:
    cell, m = make(source=PredictorSource("cnn"), options=options)
    cell.grasp_ok = False
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.VALIDATE
    assert "fk_tcp_error" in out.reason and "looking from" not in out.reason
    assert out.attempts == attempts and cell.methods().count("predict") == attempts
    assert cell.methods()[-1] == "predict"  # nothing moved after the last prediction
    assert not any(i.state is State.APPROACH for i in cell.issued)


def test_a_refused_grasp_is_retried_with_a_capture_from_the_look_again_poses_first() -> None:
    opts = MachineOptions()
    first, _second = _look_poses(opts)
    cell, m = make(source=PredictorSource("cnn"), options=opts)
    oks = iter([False, True])

    def proposal():
        cell.grasp_ok = next(oks)
        return cell._proposal()
    cell.on(None, "predict", make=lambda *a: proposal())
    out = m.run()
    assert out.completed and out.attempts == 2, out.reason
    states = [s.state for s in out.steps]
    i = states.index("regrasp")
    assert states[i - 1] == "validate" and out.steps[i - 1].trigger == "retry"
    assert "looking from the other camera poses" in out.steps[i - 1].reason
    assert not [c for c in cell.issued if c.state is State.REGRASP]  # nothing to undo
    # the second capture: the first look-again pose, and it saw the object from there
    second = [c for c in cell.issued if c.state is State.CAPTURE][1:]
    assert [c.method for c in second] == ["move_j", "capture"]
    np.testing.assert_allclose(second[0].args[0], first)


@pytest.mark.parametrize("q,match", [
    (GRASP_Q + np.array([0, 0.4, 0, 0, 0, 0]), "above the table"),
    (np.array([0, -1.2, 1.6, -1.97, -1.57, 7.0]), "outside"),
    (np.array([0, -1.2, np.nan, -1.97, -1.57, 0]), "finite"),
])
def test_unexecutable_grasp_fails_in_validate(q: np.ndarray, match: str) -> None:
    cell, m = make()
    cell.grasp_q = q
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.VALIDATE
    assert match in out.reason


def test_grasp_outside_workspace_fails() -> None:
    cell = ScriptedCell()
    p = dataclasses.replace(poses(), workspace_min=np.array([0.0, -1, -1]),
                            workspace_max=np.array([1.0, 1, 1]))
    m = Machine(cell, p, "bottle", "two_finger", OracleSource(), clock=cell.clock)
    out = m.run()
    assert out.failed_state is State.VALIDATE and "workspace" in out.reason


@pytest.mark.parametrize("retries", [0, 1, 2])
def test_grasp_pose_not_reached_is_a_task_failure(retries: int) -> None:
    """... after ``blocked_retries`` retries, each from a new observation."""
    cell, m = make(options=MachineOptions(blocked_retries=retries))
    far = GRASP_Q + np.array([0, 0, 0.2, 0, 0, 0])
    cell.on(State.GRASP, "move_j", value=Motion(False, "blocked (contact?)", 0.4, far))
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.GRASP
    assert "blocked" in out.reason and "trying another" not in out.reason
    assert out.attempts == retries + 1 and cell.methods().count("capture") == retries + 1


def _blocked_once(state: State, first: Motion):
    """A move_j rule for ``state``: ``first`` the first time, then the move done."""
    calls = iter([first])

    def make_motion(q):
        try:
            return next(calls)
        except StopIteration:
            return Motion(True, "", 1.0, np.asarray(q, dtype=float).copy())
    return make_motion


def test_a_blocked_grasp_backs_out_reobserves_and_asks_to_avoid_it() -> None:
    cell, m = make(source=PredictorSource("cnn"))
    short = GRASP_Q + np.array([0, 0, 0.2, 0, 0, 0])
    cell.on(State.GRASP, "move_j",
            make=_blocked_once(State.GRASP, Motion(False, "blocked 0.2 rad short (contact?)", 0.4, short)))
    out = m.run()
    assert out.completed and out.attempts == 2 and out.first_hold is True
    states = [s.state for s in out.steps]
    i = states.index("regrasp")
    assert states[i - 1] == "grasp" and out.steps[i - 1].trigger == "retry"
    assert "trying another grasp" in out.steps[i - 1].reason
    assert states[i + 1:i + 4] == ["observe", "capture", "predict"]
    regrasp = [c for c in cell.issued if c.state is State.REGRASP]
    assert [c.method for c in regrasp] == ["move_j"]  # back to the pre-grasp, the way it came
    approach = [c for c in cell.issued if c.state is State.APPROACH and c.method == "move_j"]
    np.testing.assert_array_equal(regrasp[0].args[0], approach[0].args[0])
    # the first prediction avoids nothing, the second the blocked grasp's TCP pose
    assert len(cell.avoided) == 2 and cell.avoided[0] == ()
    (T_avoid,) = cell.avoided[1]
    np.testing.assert_allclose(T_avoid[:3, 3], tcp_of(GRASP_Q, T_FLANGE_TCP)[:3, 3], atol=1e-9)


def test_a_blocked_pre_grasp_is_retried_from_the_observe_pose() -> None:
    cell, m = make(source=PredictorSource("cnn"))
    cell.grip_by_opening = True  # an inside grasp: it went in with its jaws closed
    cell.on(State.APPROACH, "move_j",
            make=_blocked_once(State.APPROACH, Motion(False, "blocked (contact?)", 0.4, np.zeros(6))))
    out = m.run()
    assert out.completed and out.attempts == 2
    # nothing to back out of: open the jaws for the next grasp, then the observe move
    assert [c.method for c in cell.issued if c.state is State.REGRASP] == ["gripper_open"]
    assert len(cell.avoided[1]) == 1


def test_a_blocked_retry_and_a_hold_retry_are_counted_apart() -> None:
    cell, m = make()
    short = GRASP_Q + np.array([0, 0, 0.2, 0, 0, 0])
    cell.on(State.GRASP, "move_j",
            make=_blocked_once(State.GRASP, Motion(False, "blocked (contact?)", 0.4, short)))
    reads = iter([GripperReading(False, 0.97), GripperReading(True, 0.6)])
    cell.on(State.VERIFY_HOLD, "gripper_state", make=lambda: next(reads))
    out = m.run()
    assert out.completed and out.attempts == 3 and out.first_hold is False
    assert [s.state for s in out.steps].count("regrasp") == 2


@pytest.mark.parametrize("name", ["blocked_retries", "refused_retries"])
@pytest.mark.parametrize("bad", [-1, 6, 1.5, True])
def test_retry_counts_must_be_small_integers(name: str, bad) -> None:
    with pytest.raises(ValueError, match=name):
        MachineOptions(**{name: bad})


def test_grasp_stopped_by_contact_close_to_the_target_goes_on() -> None:
    cell, m = make()
    near = GRASP_Q + np.array([0, 0, 0.02, 0, 0, 0])
    cell.on(State.GRASP, "move_j", value=Motion(False, "blocked (contact?)", 0.4, near))
    out = m.run()
    assert out.completed and "gripper_close" in cell.methods()


@pytest.mark.parametrize("short,done", [(0.01, True), (0.05, False)])
def test_a_lift_stopped_a_little_short_of_its_target_raised_the_object(short: float, done: bool) -> None:
    """A lift whose TCP ends within lift_tolerance (2 cm) of its target goes on to the
    hold check; one further short failed."""
    from eyegrasp import kinematics

    cell, m = make()

    def blocked(T):
        T_short = np.array(T, dtype=float)
        T_short[2, 3] -= short
        q = kinematics.ik_closest(T_short, cell.q, T_FLANGE_TCP)
        return Motion(False, "blocked 0.006 rad short of the target (contact?)", 0.5, q)

    cell.on(State.LIFT, "move_l", make=blocked)
    out = m.run()
    if done:
        assert out.completed, out.reason
        assert "gripper_state" in cell.methods()  # the hold check ran after the lift
    else:
        assert out.final is State.FAILED and out.failed_state is State.LIFT
        assert "lift not reached" in out.reason


@pytest.mark.parametrize("short,done", [(0.02, True), (0.05, False)])
def test_the_move_above_the_place_area_stopped_a_little_short_got_there(short: float, done: bool) -> None:
    """Loaded, the move above the place area that ends within carry_tolerance (0.03 rad
    every joint) goes on to the release; further short it is a fault, as before."""
    cell, m = make()
    p = poses()
    above, at = p.place + 0.01, p.place + 0.02
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), place_above=above, place=at)  # type: ignore[method-assign]
    calls = iter([Motion(False, "blocked 0.006 rad short of the target (contact?)", 0.5,
                         above + np.array([0, short, 0, 0, 0, 0])),
                  Motion(True, "", 1.0, at)])
    cell.on(State.TRANSPORT, "move_j", make=lambda _q: next(calls))
    out = m.run()
    if done:
        assert out.completed, out.reason
    else:
        assert out.final is State.FAULT and "above the place area not reached" in out.reason


@pytest.mark.parametrize("state", [State.APPROACH, State.GRASP])
def test_arm_refusing_the_grasp_is_a_task_failure(state: State) -> None:
    cell, m = make()
    cell.on(state, "move_j", error=CallError("arm.MoveJ", "INVALID_ARGUMENT", "collision"))
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is state
    assert "refused" in out.reason and "collision" in out.reason


def test_object_not_held_fails_in_verify_hold() -> None:
    cell, m = make()
    cell.on(State.VERIFY_HOLD, "gripper_state", value=GripperReading(False, 1.0))
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.VERIFY_HOLD
    assert out.holding is False and "not held" in out.reason
    assert "move_j" not in cell.methods()[-2:]  # no transport


@pytest.mark.parametrize("position,held", [(0.23, True), (0.0, False)])
def test_inside_grasp_grips_by_opening(position: float, held: bool) -> None:
    cell, m = make()
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), grip_by_opening=True)  # type: ignore[method-assign]
    cell.on(State.VERIFY_HOLD, "gripper_state", value=GripperReading(False, position))
    out = m.run()
    by_state = [(i.state, i.method) for i in cell.issued if i.method.startswith("gripper")]
    assert (State.APPROACH, "gripper_close") in by_state  # enter with closed jaws
    assert (State.CLOSE, "gripper_open") in by_state  # grip by opening
    assert out.completed is held and out.holding is held
    if held:
        assert (State.RELEASE, "gripper_close") in by_state


def test_place_from_the_source_or_computed() -> None:
    cell, m = make()
    p = poses()
    above, at = p.place + 0.01, p.place + 0.02
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), place_above=above, place=at)  # type: ignore[method-assign]
    m.run()
    moves = [i.args[0] for i in cell.issued if i.state is State.TRANSPORT]
    np.testing.assert_allclose(moves[0], above)
    np.testing.assert_allclose(moves[1], at)


def test_computed_place_keeps_the_grasp_and_lands_on_the_place_centre() -> None:
    from orchestrator.grasping import place_targets
    T_g = tcp_of(GRASP_Q, T_FLANGE_TCP)
    obj_xy = T_g[:2, 3] + np.array([0.0, 0.0])
    T_place = np.eye(4)
    T_place[:3, 3] = [-0.3, -0.45, 0.0]
    q_above, q_at = place_targets(GRASP_Q, T_g, T_FLANGE_TCP, obj_xy, T_place, 0.0)
    T_at = tcp_of(q_at, T_FLANGE_TCP)
    T_above = tcp_of(q_above, T_FLANGE_TCP)
    # the TCP sits over the place centre (the grasp was centred on the object), at the
    # grasp height + 2 cm drop, pointing the same way (top-down grasp stays top-down)
    np.testing.assert_allclose(T_at[:2, 3], [-0.3, -0.45], atol=1e-6)
    assert T_at[2, 3] == pytest.approx(T_g[2, 3] + 0.02, abs=1e-6)
    # rotated about the base z axis only: the tilt of the approach axis is kept
    assert T_at[2, 2] == pytest.approx(T_g[2, 2], abs=1e-9)
    assert np.linalg.norm(T_at[:2, 2]) == pytest.approx(np.linalg.norm(T_g[:2, 2]), abs=1e-9)
    assert T_above[2, 3] - T_at[2, 3] == pytest.approx(0.13, abs=1e-6)


def test_close_force_from_options_or_source() -> None:
    cell, m = make(options=MachineOptions(close_force=0.7))
    m.run()
    assert [i.args for i in cell.issued if i.method == "gripper_close"] == [(0.7,)]


# --- options ----------------------------------------------------------------------------

@pytest.mark.parametrize("kw,match", [
    ({"timeouts": {State.HOME: 1.0}}, "missing"),
    ({"timeouts": {**DEFAULT_TIMEOUTS, State.LIFT: 0.0}}, "LIFT"),
    ({"timeouts": {**DEFAULT_TIMEOUTS, State.LIFT: float("inf")}}, "LIFT"),
    ({"backoff": 0.0}, "backoff"),
    ({"close_force": 1.5}, "close_force"),
])
def test_bad_options_raise(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        MachineOptions(**kw)


def test_fake_clock_is_injected() -> None:
    clock = FakeClock()
    _cell, m = make(cell=ScriptedCell(clock))
    out = m.run()
    assert out.steps[0].started == 0.0 and out.steps[1].started == pytest.approx(0.1)


# --- honest grasping: target choice, grip mode, grasp on the object, retry -------------

def test_network_path_names_no_scene_object_and_the_detection_picks_the_model() -> None:
    """A predictor trial asks perception for the class to pick (here "any"), never for
    the sim's "target"; the detected class, not the trial's, selects the model. The
    oracle (upper bound) keeps its privilege and names the target."""
    cell = ScriptedCell()
    cell.detected_class = "bowl"
    m = Machine(cell, poses(), None, "two_finger", PredictorSource("min_pnet"),
                MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    out = m.run()
    assert out.completed
    assert cell.capture_names == [""]
    cap = next(i for i in cell.issued if i.method == "capture")
    assert cap.args == (None,)  # "any": no class filter
    pred = next(i for i in cell.issued if i.method == "predict")
    assert pred.args[1] == "bowl" and pred.args[3] == "min_pnet"  # class from the detection
    cell2, m2 = make()  # oracle
    m2.run()
    assert cell2.capture_names == ["target"]


def _no_model_for(*classes: str, asked: list[str] | None = None):
    """A scripted predictor that has no model for ``classes`` (the predictor's error);
    every class it is asked for goes to ``asked``."""
    def make(cloud, object_class, hand, model):
        if asked is not None:
            asked.append(object_class)
        if object_class in classes:
            raise CallError("predictor.Predict", "FAILED_PRECONDITION",
                            f"no model for class {object_class!r} and hand {hand!r}")
        return ScriptedCell()._proposal()
    return make


def test_pick_any_skips_a_best_detection_whose_class_has_no_model() -> None:
    """Picking "any": the best detection is `other` (no model ships for it); the machine
    takes the best detection of the next class that has one, and picks it."""
    cell = ScriptedCell()
    cell.detected_class = "other"
    asked: list[str] = []
    cell.on(None, "predict", make=_no_model_for("other", asked=asked))
    m = Machine(cell, poses(), None, "two_finger", PredictorSource("default"),
                MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    out = m.run()
    assert out.completed, out.reason
    caps = [i.args[0] for i in cell.issued if i.method == "capture"]
    assert caps == [None, "bottle"]  # any, then the first class of OBJECT_CLASSES
    assert asked == ["other", "bottle"]


def test_pick_any_with_no_class_that_has_a_model_is_a_no_model_failure() -> None:
    cell = ScriptedCell()
    cell.detected_class = "other"
    cell.on(None, "predict", make=_no_model_for("bottle", "bowl", "ball", "other"))
    m = Machine(cell, poses(), None, "two_finger", PredictorSource("default"),
                MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.PREDICT
    assert out.reason.startswith("no model:") and "tried other, bottle, bowl, ball" in out.reason
    assert not any(i.method in ("move_j", "move_l") and i.state is State.APPROACH for i in cell.issued)


def test_a_named_class_without_a_model_fails_without_trying_others() -> None:
    cell = ScriptedCell()
    cell.on(None, "predict", make=_no_model_for("bottle"))
    m = Machine(cell, poses(), "bottle", "two_finger", PredictorSource("default"),
                MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    out = m.run()
    assert out.final is State.FAILED and out.reason.startswith("no model:")
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == ["bottle"]


class _SceneOf(ScriptedCell):
    """A scripted cell whose fake detector sees only ``present`` classes: a capture of
    another class fails NOT_FOUND, as the perception service's does."""

    def __init__(self, present: tuple[str, ...]) -> None:
        super().__init__()
        self.present = present
        self.detected_class = present[0] if present else "ball"

    def capture(self, object_class, *, timeout, object_name=""):  # type: ignore[no-untyped-def]
        if object_class is not None and object_class not in self.present:
            self.on(None, "capture", error=CallError(
                "perception.GetObjectCloud", "NOT_FOUND", f"no {object_class} detected"))
        else:
            self.rules.pop((None, "capture"), None)
        return super().capture(object_class, timeout=timeout, object_name=object_name)


def _run_any(cell: ScriptedCell, order: tuple[str, ...], object_class: str | None = None):  # type: ignore[no-untyped-def]
    m = Machine(cell, poses(), object_class, "two_finger", PredictorSource("default"),
                MachineOptions(pick_order=order), clock=cell.clock)
    cell.state_of = lambda: m.state
    return m.run()


def test_pick_order_picks_the_first_listed_class_that_is_detected() -> None:
    cell = _SceneOf(("ball", "bowl"))  # the detector's best detection would be the ball
    out = _run_any(cell, ("bottle", "bowl"))
    assert out.completed, out.reason
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == ["bottle", "bowl"]
    assert out.cloud is not None and out.cloud.object_class == "bowl"


def test_pick_order_without_any_of_its_classes_takes_the_best_detection() -> None:
    cell = _SceneOf(("ball",))
    out = _run_any(cell, ("bottle", "bowl"))
    assert out.completed, out.reason
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == ["bottle", "bowl", None]
    assert out.cloud is not None and out.cloud.object_class == "ball"


def test_pick_order_leaves_a_named_class_and_the_default_alone() -> None:
    cell = _SceneOf(("ball", "bottle"))
    assert _run_any(cell, ("bottle",), object_class="ball").completed
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == ["ball"]
    cell = _SceneOf(("ball", "bottle"))
    assert _run_any(cell, ()).completed
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == [None]


def test_pick_order_comes_first_when_the_best_detection_has_no_model() -> None:
    """A pick_order class captured but without a model: the next classes are tried in
    pick_order, then in OBJECT_CLASSES order."""
    cell = _SceneOf(("other", "ball", "bottle"))
    asked: list[str] = []
    cell.on(None, "predict", make=_no_model_for("ball", asked=asked))
    out = _run_any(cell, ("ball",))
    assert out.completed, out.reason
    assert asked == ["ball", "bottle"]


@pytest.mark.parametrize("order", [("mug",), ("ball", "ball")])
def test_a_bad_pick_order_is_refused(order: tuple[str, ...]) -> None:
    with pytest.raises(ValueError, match="pick_order must name distinct classes"):
        MachineOptions(pick_order=order)


@pytest.mark.parametrize("opening", [True, False])
def test_grip_mode_comes_from_the_prediction(opening: bool) -> None:
    cell = ScriptedCell()
    cell.grip_by_opening = opening
    m = Machine(cell, poses(), "bowl", "two_finger", PredictorSource("default"),
                MachineOptions(), clock=cell.clock)
    cell.state_of = lambda: m.state
    if opening:  # an inside grasp: held while the opened jaws stall short of open
        cell.on(State.VERIFY_HOLD, "gripper_state", value=GripperReading(False, 0.3))
    out = m.run()
    assert out.completed
    by_state = [(i.state, i.method) for i in cell.issued if i.method.startswith("gripper")]
    if opening:
        assert (State.APPROACH, "gripper_close") in by_state
        assert (State.CLOSE, "gripper_open") in by_state
        assert (State.RELEASE, "gripper_close") in by_state
    else:
        assert (State.CLOSE, "gripper_close") in by_state
        assert (State.APPROACH, "gripper_close") not in by_state


def test_grasp_off_the_object_is_refused_by_the_orchestrator_too() -> None:
    """A proposal the source calls ok, but whose grasp point is 20 cm from the
    object's cloud: VALIDATE fails it before the arm moves there."""
    cell, m = make()
    base = cell.capture

    def far_capture(object_class, *, timeout, object_name=""):
        call = base(object_class, timeout=timeout, object_name=object_name)
        r = call.result()
        call._value = dataclasses.replace(r, xyz=r.xyz + np.float32(0.2))
        return call
    cell.capture = far_capture  # type: ignore[method-assign]
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.VALIDATE
    assert "not on the object" in out.reason and "cloud bounds" in out.reason
    assert not any(i.state is State.APPROACH for i in cell.issued)


def test_failed_hold_releases_reobserves_and_retries_once() -> None:
    cell, m = make()
    reads = iter([GripperReading(False, 0.97), GripperReading(True, 0.6)])
    cell.on(State.VERIFY_HOLD, "gripper_state", make=lambda: next(reads))
    out = m.run()
    assert out.completed and out.attempts == 2 and out.first_hold is False
    states = [s.state for s in out.steps]
    i = states.index("regrasp")
    assert states[i - 1] == "verify_hold" and out.steps[i - 1].trigger == "retry"
    assert states[i + 1:i + 4] == ["observe", "capture", "predict"]  # re-observe
    regrasp = [i.method for i in cell.issued if i.state is State.REGRASP]
    assert regrasp == ["move_l", "gripper_open", "move_l"]  # set down, release, back off
    assert cell.methods().count("capture") == 2


@pytest.mark.parametrize("retries", [0, 1, 2])
def test_retries_are_configurable(retries: int) -> None:
    cell, m = make(options=MachineOptions(hold_retries=retries))
    cell.on(State.VERIFY_HOLD, "gripper_state", value=GripperReading(False, 0.97))
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.VERIFY_HOLD
    assert out.attempts == retries + 1
    assert cell.methods().count("capture") == retries + 1


@pytest.mark.parametrize("cls,hand", [("ball", "two_finger"), ("bottle", "two_finger"),
                                      ("bowl", "two_finger"), ("bowl", "five_finger")])
def test_centroid_baseline_grasps_at_the_centroid(cls: str, hand: str) -> None:
    from eyegrasp import hands, safety
    from orchestrator.cell import CloudReading
    from orchestrator.grasping import CentroidSource

    centre = np.array([-0.45, -0.05, {"ball": 0.05, "bottle": 0.10, "bowl": 0.035}[cls]])
    xyz = (np.random.default_rng(1).normal(0, 0.02, (3000, 3)) + centre).astype(np.float32)
    cloud = CloudReading("c", xyz, cls, xyz.mean(0), 3000)
    p = CentroidSource().propose(None, cloud, cls, hand, poses().observe, timeout=1.0).result()
    assert p.ok, p.reasons
    T = tcp_of(p.grasp, hands.T_FLANGE_TCP[hand])
    expect = xyz.mean(0).astype(float)
    if cls == "bowl" and hand == "two_finger":
        expect[2] = 0.025  # the closed fingers next to the bowl's floor
    np.testing.assert_allclose(T[:3, 3], expect, atol=1e-6)
    assert safety.check_joint_target(p.grasp, T_flange_tool=hands.T_FLANGE_TCP[hand], hand=hand) == []
    assert p.grip_by_opening is (cls == "bowl" and hand == "two_finger")
    approach = T[:3, 2]
    if cls == "bottle":
        assert abs(approach[2]) < 1e-9  # from the side
    else:
        np.testing.assert_allclose(approach, [0, 0, -1], atol=1e-9)  # top-down


@pytest.mark.parametrize("short,done", [(0.08, True), (0.2, False)])
def test_release_descent_stopped_by_the_object_touching_down(short: float, done: bool) -> None:
    """A bowl hanging from its rim reaches the table before the hand reaches the release
    pose: within release_tolerance (0.12 rad) the machine releases there."""
    cell, m = make()
    p = poses()
    above, at = p.place + 0.01, p.place + 0.02
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), place_above=above, place=at)  # type: ignore[method-assign]
    calls = iter([Motion(True, "", 1.0, above),
                  Motion(False, "blocked (contact?)", 0.5, at + np.array([0, short, 0, 0, 0, 0]))])
    cell.on(State.TRANSPORT, "move_j", make=lambda _q: next(calls))
    out = m.run()
    assert out.completed is done
    if not done:
        assert out.failed_state is State.TRANSPORT and "release pose" in out.reason


# a side grasp (approach axis horizontal, along base +x): GRASP_Q with wrist 1 turned
SIDE_Q = GRASP_Q + np.array([0.0, 0.0, 0.0, np.pi / 2, 0.0, 0.0])


def test_side_grasp_backs_out_along_the_approach_before_rising() -> None:
    """After releasing a tall object held from the side the hand backs out along its
    approach, then rises: rising straight up drags the open hand along the object."""
    cell, m = make()
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), place_above=SIDE_Q + 0.01,  # type: ignore[method-assign]
                                                 place=SIDE_Q)
    out = m.run()
    assert out.completed, out.reason
    T_rel = tcp_of(m.targets.place, T_FLANGE_TCP)
    assert abs(T_rel[2, 2]) < 0.5
    retreat = [i for i in cell.issued if i.state is State.RETREAT]
    assert [i.method for i in retreat] == ["move_l", "move_l", "move_j"]
    T_back, T_up = retreat[0].args[0], retreat[1].args[0]
    np.testing.assert_allclose(T_back[:3, 3], T_rel[:3, 3] - 0.10 * T_rel[:3, 2], atol=1e-6)
    np.testing.assert_allclose(T_up[:2, 3], T_back[:2, 3], atol=1e-6)
    # as high as 10 cm above the pose above the place area (the way home clears the object)
    T_above = tcp_of(m.targets.place_above, T_FLANGE_TCP)
    assert T_up[2, 3] == pytest.approx(max(T_back[2, 3], T_above[2, 3]) + 0.10, abs=1e-6)


def test_unreachable_back_out_rises_from_the_release_pose() -> None:
    cell, m = make()
    base = cell._proposal
    cell._proposal = lambda: dataclasses.replace(base(), place_above=SIDE_Q + 0.01,  # type: ignore[method-assign]
                                                 place=SIDE_Q)
    cell.on(State.RETREAT, "move_l", error=CallError("arm.MoveL", "INVALID_ARGUMENT", "unreachable"))
    out = m.run()
    # the back-out was refused: the rise is tried from the release pose (refused too here)
    retreat = [i for i in cell.issued if i.state is State.RETREAT]
    assert [i.method for i in retreat] == ["move_l", "move_l"]
    np.testing.assert_allclose(retreat[1].args[0][:2, 3], tcp_of(m.targets.place, T_FLANGE_TCP)[:2, 3],
                               atol=1e-6)
    assert out.failed_state is State.RETREAT


def test_computed_place_of_a_side_grasp_releases_5_mm_up() -> None:
    from orchestrator.grasping import PLACE_DROP_SIDE, place_targets
    T_g = tcp_of(SIDE_Q, T_FLANGE_TCP)
    T_place = np.eye(4)
    T_place[:2, 3] = T_g[:2, 3] * 1.1  # the place centre further out along the same azimuth
    _q_above, q_at = place_targets(SIDE_Q, T_g, T_FLANGE_TCP, T_g[:2, 3], T_place, 0.0)
    assert PLACE_DROP_SIDE == pytest.approx(0.005)
    assert tcp_of(q_at, T_FLANGE_TCP)[2, 3] == pytest.approx(T_g[2, 3] + PLACE_DROP_SIDE, abs=1e-6)


def test_a_pick_order_class_found_absent_is_not_captured_again_by_the_no_model_pass() -> None:
    """The capture found no bottle (pick_order) and its best detection is `other` (no
    model): the pass over the classes with a model skips the bottle it already knows is
    absent and goes on to the bowl (one render less)."""
    cell = _SceneOf(("other", "bowl"))
    asked: list[str] = []
    cell.on(None, "predict", make=_no_model_for("other", asked=asked))
    out = _run_any(cell, ("bottle",))
    assert out.completed, out.reason
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == ["bottle", None, "bowl"]
    assert asked == ["other", "bowl"]


def test_the_no_model_failure_names_every_class_tried_including_the_absent_ones() -> None:
    cell = _SceneOf(("other",))
    cell.on(None, "predict", make=_no_model_for("other"))
    out = _run_any(cell, ("bottle",))
    assert out.final is State.FAILED and out.reason.startswith("no model:")
    assert "tried bottle, other, bowl, ball)" in out.reason
    assert [i.args[0] for i in cell.issued if i.method == "capture"] == \
        ["bottle", None, "bowl", "ball"]


def test_interrupt_cancels_the_motion_in_flight_before_the_stop(monkeypatch) -> None:
    """Ctrl-C while a MoveJ is in flight: that call is cancelled, then the Stop is sent
    (a Stop alone can overtake the MoveJ on its way to the arm and find nothing moving)."""
    from orch_scripted import ScriptedCall

    cell, m = make()
    cell.on(State.TRANSPORT, "move_j", interrupt=True)
    events: list[str] = []
    cancel = ScriptedCall.cancel
    monkeypatch.setattr(ScriptedCall, "cancel",
                        lambda self: (events.append(f"cancel {self.name}"), cancel(self))[1])
    stop = cell.stop_arm
    monkeypatch.setattr(cell, "stop_arm",
                        lambda **k: (events.append("stop_arm"), stop(**k))[1])
    with pytest.raises(KeyboardInterrupt):
        m.run()
    moving = [i for i in cell.issued if i.method == "move_j" and i.state is State.TRANSPORT]
    assert moving and moving[-1].call.cancelled
    assert events == [f"cancel {moving[-1].call.name}", "stop_arm"]
    assert cell.methods()[-1] == "stop_arm"
    done = [i for i in cell.issued if i.method == "move_j" and i.state is State.OBSERVE]
    assert done and not done[0].call.cancelled  # finished calls are left alone


# --- looking again from another side ---------------------------------------------------

class _HiddenFromObserve(ScriptedCell):
    """A fake detector that finds the object only with the camera at ``visible_from``
    (joints), as with a ball hidden behind a bowl from the observe pose."""

    def __init__(self, visible_from: list[np.ndarray]) -> None:
        super().__init__()
        self.visible_from = visible_from

    def capture(self, object_class, *, timeout, object_name=""):  # type: ignore[no-untyped-def]
        if any(np.allclose(self.q, v) for v in self.visible_from):
            self.rules.pop((None, "capture"), None)
        else:
            self.on(None, "capture", error=CallError(
                "perception.Capture", "NOT_FOUND", f"no {object_class} detected"))
        return super().capture(object_class, timeout=timeout, object_name=object_name)


def _look_poses(options: MachineOptions) -> list[np.ndarray]:
    from orchestrator.views import look_again_poses
    return look_again_poses(poses().observe, options.look_again)


def test_nothing_detected_from_the_observe_pose_looks_again_and_picks() -> None:
    opts = MachineOptions()
    assert opts.look_again == (25.0, -25.0)
    first, second = _look_poses(opts)
    cell = _HiddenFromObserve([second])  # seen only from the second look
    _, m = make(cell=cell, options=opts)
    out = m.run()
    assert out.completed, out.reason
    in_capture = [(i.method, i.args) for i in cell.issued if i.state is State.CAPTURE]
    assert [meth for meth, _ in in_capture] == ["capture", "move_j", "capture", "move_j", "capture"]
    np.testing.assert_allclose(in_capture[1][1][0], first)
    np.testing.assert_allclose(in_capture[3][1][0], second)
    # the pick goes on from where the camera saw the object
    approach = next(i for i in cell.issued if i.state is State.APPROACH)
    assert approach.method == "move_j" and out.attempts == 1


def test_nothing_detected_from_any_pose_fails_naming_the_poses() -> None:
    cell = _HiddenFromObserve([])
    _, m = make(cell=cell)
    out = m.run()
    assert out.final is State.FAILED and out.failed_state is State.CAPTURE
    assert out.reason == "no usable bottle cloud: no bottle detected (looked from 3 poses)"
    assert [i.method for i in cell.issued if i.state is State.CAPTURE].count("move_j") == 2
    assert "stop_arm" not in cell.methods()


def test_look_again_off_fails_from_the_observe_pose_without_moving() -> None:
    cell = _HiddenFromObserve([])
    _, m = make(cell=cell, options=MachineOptions(look_again=()))
    out = m.run()
    assert out.final is State.FAILED and out.reason == "no usable bottle cloud: no bottle detected"
    assert [i.method for i in cell.issued if i.state is State.CAPTURE] == ["capture"]


def test_a_blocked_look_again_move_is_a_fault() -> None:
    cell = _HiddenFromObserve([])
    cell.on(State.CAPTURE, "move_j", value=Motion(False, "blocked 0.2 rad short", 1.0, np.zeros(6)))
    _, m = make(cell=cell)
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is State.CAPTURE
    assert "look-again pose 1 (+25 deg) not reached" in out.reason


@pytest.mark.parametrize("bad", [(0.0,), (61.0,), (float("nan"),), (10.0, 20.0, 30.0, 40.0, 50.0)])
def test_bad_look_again_angles_are_refused(bad) -> None:
    with pytest.raises(ValueError, match="look_again"):
        MachineOptions(look_again=bad)


def test_look_again_comes_from_the_cell_config() -> None:
    from eyegrasp.config import load_config
    from orchestrator.options import orchestrator_options
    cfg = load_config("configs/sim_cell.toml")
    assert orchestrator_options(cfg).machine().look_again == (25.0, -25.0)
    assert orchestrator_options(cfg, look_again=[]).machine().look_again == ()
    with pytest.raises(ValueError, match="look_again"):
        orchestrator_options(cfg, look_again=[90.0])


def test_a_back_off_blocked_after_a_failed_hold_rises_straight_up_instead() -> None:
    cell, m = make()
    reads = iter([GripperReading(False, 1.0), GripperReading(True, 0.6)])
    cell.on(State.VERIFY_HOLD, "gripper_state", make=lambda: next(reads))
    moves = iter([Motion(True, "", 0.5, GRASP_Q.copy()),  # set down at the grasp pose
                  Motion(False, "blocked 0.02 rad short (contact?)", 0.5, GRASP_Q + 0.01)])
    cell.on(State.REGRASP, "move_l", make=lambda T: next(moves, Motion(True, "", 0.5, GRASP_Q)))
    out = m.run()
    assert out.completed and out.attempts == 2
    lifts = [c for c in cell.issued if c.state is State.REGRASP and c.method == "move_l"]
    assert len(lifts) == 3
    T_up = lifts[2].args[0]
    T_at = tcp_of(GRASP_Q + 0.01, T_FLANGE_TCP)
    np.testing.assert_allclose(T_up[:3, 3], T_at[:3, 3] + [0, 0, MachineOptions().retreat], atol=1e-9)
    np.testing.assert_allclose(T_up[:3, :3], T_at[:3, :3], atol=1e-12)


def test_a_retry_whose_back_out_the_arm_refuses_is_a_fault() -> None:
    """A protective stop: the grasp motion stops short, and the arm service refuses the
    back-out move until the stop is cleared (FAILED_PRECONDITION): FAULT, arm stopped."""
    cell, m = make(source=PredictorSource("cnn"))
    short = GRASP_Q + np.array([0, 0, 0.2, 0, 0, 0])
    cell.on(State.GRASP, "move_j", value=Motion(False, "protective stop", 0.4, short))
    cell.on(State.REGRASP, "move_j", error=CallError(
        "arm.MoveJ", "FAILED_PRECONDITION", "MoveJ refused: the arm is in a protective stop"))
    out = m.run()
    assert out.final is State.FAULT and out.failed_state is State.REGRASP
    assert "protective stop" in out.reason and out.arm_stopped is True
    assert cell.methods().count("capture") == 1  # no second attempt
