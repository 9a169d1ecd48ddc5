"""Validation of predictions: what it must reject, and that good grasps pass."""

from __future__ import annotations

import numpy as np
import pytest

from eyegrasp import kinematics
from eyegrasp.hands import T_FLANGE_TCP
from services.predictor.synthetic import grasp_label
from services.predictor.validation import ValidationConfig, validate

# Every check runs with the shared eyegrasp.safety checks and with the local fallback.
CONFIGS = [ValidationConfig(), ValidationConfig(use_shared_safety=False)]


@pytest.fixture
def good():
    T, q = grasp_label(np.array([-0.45, -0.05]), 0.08, "ball", "two_finger")
    return T, q


def test_a_synthetic_grasp_passes(good):
    T, q = good
    r = validate(q, None, "two_finger")
    assert r.ok, r.reasons
    assert r.tcp_height == pytest.approx(T[2, 3], abs=1e-9)
    r2 = validate(q, T, "two_finger")
    assert r2.ok and r2.fk_tcp_error < 1e-9


def test_non_finite_joints(good):
    _, q = good
    q = q.copy()
    q[2] = np.nan
    r = validate(q, None, "two_finger")
    assert not r.ok and "not finite" in r.reasons[0]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_joint_limits(good, cfg):
    _, q = good
    q = q.copy()
    q[2] = 3.3  # elbow beyond +-pi
    r = validate(q, None, "two_finger", cfg)
    assert not r.ok
    assert any("joint 3" in m and "outside" in m for m in r.reasons), r.reasons


@pytest.mark.parametrize("cfg", CONFIGS)
def test_tcp_below_table_margin(cfg):
    _, q = grasp_label(np.array([-0.45, -0.05]), 0.003, "ball", "two_finger")
    r = validate(q, None, "two_finger", cfg)  # TCP 3 mm above the table, margin 5 mm
    assert not r.ok and any(("table" in m and "margin" in m) or "required" in m for m in r.reasons)
    assert r.tcp_height == pytest.approx(0.003, abs=1e-9)
    _, q2 = grasp_label(np.array([-0.45, -0.05]), 0.03, "ball", "two_finger")
    assert validate(q2, None, "two_finger", cfg).ok


@pytest.mark.parametrize("cfg", CONFIGS)
def test_arm_links_below_the_table(cfg):
    # shoulder pointing the upper arm down into the table
    q = np.array([0.0, 0.6, 0.3, -1.5, -1.57, 0.0])
    r = validate(q, None, "two_finger", cfg)
    assert not r.ok and any("table" in m for m in r.reasons), r.reasons


def test_fk_mismatch_with_predicted_tcp(good):
    T, q = good
    T2 = T.copy()
    T2[0, 3] += 0.02  # predicted TCP 20 mm away from FK(q)
    r = validate(q, T2, "two_finger")
    assert not r.ok and r.fk_tcp_error == pytest.approx(0.02, abs=1e-9)
    assert any("20.0 mm" in m for m in r.reasons)


def test_unreachable_tcp(good):
    _, q = good
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [-1.5, 0.0, 0.2]  # 1.5 m out: beyond the UR5's reach
    r = validate(q, T, "two_finger")
    assert not r.ok and any("not reachable" in m for m in r.reasons)


def test_hand_matters(good):
    _, q = good
    # the same joints with the other hand's TCP: consistent with its own FK
    T5 = kinematics.fk(q, T_FLANGE_TCP["five_finger"])
    assert validate(q, T5, "five_finger").fk_tcp_error < 1e-9
    assert not validate(q, None, "three_finger").ok
