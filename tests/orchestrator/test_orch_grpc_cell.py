"""The state machine over real gRPC: GrpcCell against scripted servicers of the
contracts, served by the project's chassis."""

from __future__ import annotations

import numpy as np
import pytest
from orch_grpc_fakes import FakeServers
from orch_scripted import GRASP_Q

from eyegrasp.errors import FailedPrecondition
from orchestrator.cell import TrialSpec
from orchestrator.grpc_cell import GrpcCell
from orchestrator.machine import DEFAULT_TIMEOUTS, MachineOptions, State
from orchestrator.trial import CSV_FIELDS, TrialOptions, run_trial


@pytest.fixture
def servers():
    fs = FakeServers()
    cell = GrpcCell(fs.channels())
    yield fs, cell
    cell.close()
    fs.stop()


def test_full_pick_over_grpc_with_the_oracle(servers) -> None:
    fs, cell = servers
    r = run_trial(TrialSpec(0, seed=7, object="bottle", hand="two_finger", model="oracle"),
                  cell, TrialOptions(snapshot=True))
    assert r.final_state == "done", r.reason
    assert r.grasp_success and r.place_success and r.judged
    assert r.source == "oracle:top-down"
    np.testing.assert_allclose(r.grasp, GRASP_Q)
    assert fs.script.calls == ["Reset", "Open", "MoveJ", "MoveJ", "Capture", "PlanGrasp",
                               "MoveJ", "MoveJ", "Close", "MoveL", "SimCapture", "GetState",
                               "MoveJ", "Open", "MoveL", "MoveJ", "Judge"]
    assert r.snapshot is not None and r.snapshot.shape == (6, 8, 3)
    assert r.cloud.shape == (3000, 3) and r.object_pose[2, 3] == pytest.approx(0.05)
    assert r.seed_used == 7
    assert set(r.row()) == set(CSV_FIELDS)
    assert 0 < r.call_time <= r.wall


def test_full_pick_with_the_predictor(servers) -> None:
    fs, cell = servers
    r = run_trial(TrialSpec(1, 3, "ball", "five_finger", "min_pnet"), cell)
    assert r.final_state == "done" and r.source == "cnn/bottle/two_finger@test"
    req = fs.predictor.requests[0]
    assert req.model == 2 and req.hand == 1 and req.object_class == 3  # MIN_PNET, 5F, BALL
    assert req.cloud.count == 3000 and len(req.current.position) == 6
    # the capture asked for the neighbours, and their clouds went to the predictor as obstacles
    assert fs.perception.requests[0].include_neighbours
    assert [o.count for o in req.obstacles] == [500]


def test_the_oracles_capture_asks_for_no_neighbours(servers) -> None:
    fs, cell = servers
    run_trial(TrialSpec(1, 3, "ball", "two_finger", "oracle"), cell)
    assert fs.perception.requests and not any(r.include_neighbours for r in fs.perception.requests)


def test_arm_deadline_cancels_the_motion_and_stops_the_arm(servers) -> None:
    fs, cell = servers
    fs.script.hang.add("MoveL")
    timeouts = {**DEFAULT_TIMEOUTS, State.LIFT: 0.3}
    r = run_trial(TrialSpec(0, 0, "bottle", "two_finger", "oracle"), cell,
                  TrialOptions(machine=MachineOptions(timeouts=timeouts)))
    assert r.final_state == "fault" and r.failed_state == "lift"
    assert "arm.MoveL" in r.reason and "timeout" in r.reason
    assert r.arm_stopped is True and "Stop" in fs.script.calls
    assert fs.script.cancelled == ["MoveL"]  # the server saw the cancellation
    assert r.judged  # the judge (not the machine) decides success


def test_service_down_is_a_fault_with_the_code(servers) -> None:
    fs, cell = servers
    fs.servers["gripper"].stop(0).wait()
    r = run_trial(TrialSpec(0, 0, "bowl", "two_finger", "oracle"), cell)
    assert r.final_state == "fault" and r.failed_state == "home"
    assert "UNAVAILABLE" in r.reason and "gripper.Open" in r.reason
    assert r.arm_stopped is True


def test_nothing_detected_is_a_task_failure(servers) -> None:
    fs, cell = servers
    fs.script.fail["Capture"] = FailedPrecondition("no object in the chop box")
    r = run_trial(TrialSpec(0, 0, "bowl", "two_finger", "oracle"), cell)
    assert r.final_state == "failed" and r.failed_state == "capture"
    assert "no object in the chop box" in r.reason and r.arm_stopped is None
    assert r.judged and not r.grasp_success


def test_dropped_object_fails_in_verify_hold_and_judge_agrees(servers) -> None:
    fs, cell = servers
    fs.script.holding = False
    r = run_trial(TrialSpec(0, 0, "ball", "two_finger", "oracle"), cell)
    assert r.failed_state == "verify_hold" and r.judged and not r.grasp_success


def test_reset_failure_is_recorded(servers) -> None:
    fs, cell = servers
    fs.servers["sim"].stop(0).wait()
    r = run_trial(TrialSpec(0, 0, "ball", "two_finger", "oracle"), cell)
    assert r.final_state == "fault" and r.failed_state == "reset" and "UNAVAILABLE" in r.reason


def test_settle_step_follows_every_arm_motion(servers) -> None:
    fs, _ = servers
    cell = GrpcCell(fs.channels(), settle_s=0.1)
    try:
        r = run_trial(TrialSpec(0, 0, "ball", "two_finger", "oracle"), cell)
    finally:
        cell.close()
    assert r.final_state == "done"
    calls = fs.script.calls
    motions = [i for i, c in enumerate(calls) if c in ("MoveJ", "MoveL")]
    assert len(motions) == 8 and all(calls[i + 1] == "Step" for i in motions)
    assert calls.count("Step") == 8


def test_settled_motion_that_hangs_is_cancelled(servers) -> None:
    fs, _ = servers
    fs.script.hang.add("MoveJ")
    cell = GrpcCell(fs.channels(), settle_s=0.1)
    timeouts = {**DEFAULT_TIMEOUTS, State.HOME: 0.3}
    try:
        r = run_trial(TrialSpec(0, 0, "ball", "two_finger", "oracle"), cell,
                      TrialOptions(machine=MachineOptions(timeouts=timeouts)))
    finally:
        cell.close()
    assert r.final_state == "fault" and r.failed_state == "home" and r.arm_stopped
    assert fs.script.cancelled == ["MoveJ"] and "Step" not in fs.script.calls


def test_the_blocked_grasps_go_to_the_predictor_as_avoid_poses(servers) -> None:
    """GrpcCell.predict puts each pose of ``avoid`` on the wire (PredictRequest.avoid)."""
    from eyegrasp.convert import pose_from_proto
    from orchestrator.cell import CloudReading

    fs, cell = servers
    xyz = np.zeros((3000, 3), np.float32) + np.float32([-0.45, -0.05, 0.05])
    cloud = CloudReading("", xyz, "ball", xyz.mean(0), 3000)
    T = np.eye(4)
    T[:3, 3] = [-0.45, -0.05, 0.12]
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # pointing down
    call = cell.predict(cloud, "ball", "five_finger", "cnn", None, timeout=5.0, avoid=(T,))
    assert call.wait(5.0)
    call.result()
    req = fs.predictor.requests[-1]
    assert len(req.avoid) == 1
    np.testing.assert_allclose(pose_from_proto(req.avoid[0]), T, atol=1e-9)
    call = cell.predict(cloud, "ball", "five_finger", "cnn", None, timeout=5.0)
    assert call.wait(5.0)
    call.result()
    assert len(fs.predictor.requests[-1].avoid) == 0
