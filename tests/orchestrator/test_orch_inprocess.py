"""The design card's integration test: a full pick through the real arm (fake backend),
gripper (fake) and perception (fake source) servicers, in-process, over gRPC."""

from __future__ import annotations

import numpy as np
import pytest
from orch_predictor_stub import build as predictor_stub

from eyegrasp import hands, kinematics
from eyegrasp.config import load_config
from orchestrator.cell import TrialSpec
from orchestrator.local import LocalCell
from orchestrator.options import orchestrator_options
from orchestrator.trial import TrialOptions, run_trial

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fake_cell():
    cfg = load_config("configs/fake_cell.toml")
    local = LocalCell(cfg, ["arm", "gripper", "perception", "predictor"],
                      options={"arm": {"time_scale": 200.0, "tool": "two_finger"},
                               "gripper": {"fake_object_width": 0.04},
                               "perception": {"publish": False}},
                      builds={"predictor": predictor_stub})
    with local as cell:
        yield local, cell, orchestrator_options(cfg)


def test_full_pick_with_the_in_process_fake_arm(fake_cell) -> None:
    _local, cell, opts = fake_cell
    spec = TrialSpec(0, seed=0, object="ball", hand="two_finger", model="default")  # fake seed 0
    r = run_trial(spec, cell, TrialOptions(machine=opts.machine()),
                  poses=opts.cell_poses("two_finger"))
    assert r.final_state == "done", f"{r.failed_state}: {r.reason}"
    assert r.grasp_success and r.place_success and not r.judged
    assert [s.state for s in r.steps][-1] == "retreat"
    # the arm really went through the grasp: the predicted joints put the TCP at the
    # centroid of the perceived cloud (x, y) within 1 mm
    T = kinematics.fk(r.grasp, hands.T_FLANGE_TCP["two_finger"])
    np.testing.assert_allclose(T[:2, 3], r.cloud.mean(axis=0)[:2], atol=1e-3)
    # and ended at home (the last MoveJ): the arm's state agrees
    st = cell.arm.GetState(__import__("eyegrasp.v1.arm_pb2", fromlist=["x"]).GetArmStateRequest(),
                           timeout=2)
    np.testing.assert_allclose(list(st.joints.position), opts.home_q, atol=2e-3)


def test_unreachable_grasp_is_refused_by_the_arm_not_executed(fake_cell) -> None:
    _local, cell, opts = fake_cell
    poses = opts.cell_poses("two_finger")
    bad = poses.__class__(**{**poses.__dict__, "place": np.array([0, 0, 3.1, 0, 0, 0.0])})
    r = run_trial(TrialSpec(1, 1, "ball", "two_finger"), cell,
                  TrialOptions(machine=opts.machine()), poses=bad)
    assert r.final_state == "fault" and r.failed_state == "transport", r.reason
    assert "INVALID_ARGUMENT" in r.reason and r.arm_stopped is True
