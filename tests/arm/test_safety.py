"""Safety checks: closed-form geometry, limits, workspace, capsule collisions."""

from __future__ import annotations

import numpy as np
import pytest

from eyegrasp import kinematics as k
from eyegrasp import safety as s
from eyegrasp.hands import T_FLANGE_TCP

HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
T_FT = T_FLANGE_TCP["two_finger"]


def _top_down(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [x, y, z]
    return T


def test_segment_distance_closed_forms() -> None:
    o = np.zeros(3)
    ex, ey, ez = np.eye(3)
    # crossing skew lines 1 apart
    assert s.segment_distance(-ex, ex, -ey + ez, ey + ez) == pytest.approx(1.0, abs=1e-15)
    # parallel, overlapping: distance is the offset
    assert s.segment_distance(o, ex, 0.5 * ex + 0.3 * ey, 2 * ex + 0.3 * ey) == pytest.approx(0.3)
    # collinear, disjoint: gap between end points
    assert s.segment_distance(o, ex, 3 * ex, 4 * ex) == pytest.approx(2.0)
    # point vs segment, point vs point
    assert s.segment_distance(ey, ey, -ex, ex) == pytest.approx(1.0)
    assert s.segment_distance(ey, ey, ez, ez) == pytest.approx(np.sqrt(2))
    # end point to interior
    assert s.segment_distance(o, ex, 2 * ex + ey, 2 * ex - ey) == pytest.approx(1.0)


def test_segment_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 401)
    P = rng.normal(size=(100, 4, 3))
    got = s.segment_distance(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    for i in range(100):
        a = P[i, 0] + t[:, None] * (P[i, 1] - P[i, 0])
        b = P[i, 2] + t[:, None] * (P[i, 3] - P[i, 2])
        brute = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min()
        # grid spacing bounds the brute-force excess: |d1|/800 + |d2|/800
        slack = (np.linalg.norm(P[i, 1] - P[i, 0]) + np.linalg.norm(P[i, 3] - P[i, 2])) / 400
        assert got[i] <= brute + 1e-12
        assert brute - got[i] <= slack


def test_home_and_grasp_poses_are_safe() -> None:
    assert s.check_joint_target(HOME) == []
    for hand in ("two_finger", "five_finger"):
        assert s.check_joint_target(HOME, T_flange_tool=T_FLANGE_TCP[hand], hand=hand) == []
        q = k.ik_closest(_top_down(-0.5, -0.1, 0.08), HOME, T_FLANGE_TCP[hand])
        assert s.check_joint_target(q, T_flange_tool=T_FLANGE_TCP[hand], hand=hand) == []


@pytest.mark.parametrize(
    ("q", "match"),
    [
        (np.zeros(5), "exactly 6 values"),
        ([0, 0, 0, np.nan, 0, 0], "finite"),
        ("six", "6 numbers|6 values"),
        ([0, -1.5, 3.3, -1.5, -1.5, 0], r"elbow joint \(joint 3\) = 3.3000 rad is outside"),
        ([7.0, -1.5, 1.5, -1.5, -1.5, 0], r"base joint \(joint 1\)"),
    ],
)
def test_bad_joint_targets(q: object, match: str) -> None:
    reasons = s.check_joint_target(q)
    assert reasons and any(__import__("re").search(match, r) for r in reasons), reasons


def test_tcp_below_table_and_outside_box() -> None:
    q = k.ik_closest(_top_down(-0.5, -0.1, 0.002), HOME)  # flange 2 mm above the table
    reasons = s.check_joint_target(q)
    assert any("below the table plane" in r for r in reasons), reasons
    limits = s.SafetyLimits(workspace_max=(0.95, 0.95, 0.5))
    q_up = np.array([0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0])  # straight up, z ~ 1.0
    assert any("TCP z" in r and "workspace box" in r for r in s.check_joint_target(q_up, limits=limits))
    assert s.check_joint_target(q_up) == []
    # a raised table makes the same home pose's tool too low... the home flange is at 0.49 m
    high = s.SafetyLimits(table_z=0.6, workspace_min=(-0.95, -0.95, 0.0))
    assert any("table" in r for r in s.check_joint_target(HOME, limits=high))


def test_arm_table_collision_with_tcp_above_table() -> None:
    # shoulder pitched down: the elbow goes under the table while the wrist comes back up
    q = np.array([0.0, 0.4, -1.9, -1.5, -1.5, 0.0])
    T = k.fk(q)
    assert T[2, 3] > 0.05  # flange above the table
    reasons = s.check_joint_target(q)
    assert any("upper arm" in r and "arm-table collision" in r for r in reasons), reasons


def _brute_capsule_gap(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> float:
    t = np.linspace(0.0, 1.0, 151)  # <= 2.9 mm spacing on the longest (0.43 m) capsule
    a = A + t[:, None] * (B - A)
    b = C + t[:, None] * (D - C)
    return float(np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min())


def test_self_collision_agrees_with_brute_force_geometry() -> None:
    """Self-collision verdicts on random configurations against an independent
    sampled-distance computation from the link frames (cases within 3 mm of the
    threshold, the sampling's resolution, are skipped)."""
    rng = np.random.default_rng(5)
    limits = s.SafetyLimits(table_z=-10.0, workspace_min=(-2, -2, -11), workspace_max=(2, 2, 2))
    tool = s.tool_capsules("two_finger")
    caps = s.ARM_CAPSULES + tool
    checked = flagged = 0
    for q in rng.uniform(-np.pi, np.pi, (100, 6)):
        F = k.fk_all(q)
        ends = [
            (F[c.frame] @ [*c.a, 1.0])[:3].tolist() + (F[c.frame] @ [*c.b, 1.0])[:3].tolist() for c in caps
        ]
        pairs = list(s._ARM_PAIRS) + [(i, 7) for i in s._TOOL_PARTNERS]
        gaps = []
        for i, j in pairs:
            e1, e2 = np.array(ends[i]), np.array(ends[j])
            g = _brute_capsule_gap(e1[:3], e1[3:], e2[:3], e2[3:]) - caps[i].radius - caps[j].radius
            gaps.append(g)
        gaps = np.array(gaps)
        if np.any(np.abs(gaps - limits.self_margin) < 0.003):
            continue
        expect = bool(np.any(gaps < limits.self_margin))
        got = any("self collision" in r for r in s.check_joint_target(q, limits=limits, hand="two_finger"))
        assert got == expect, (q, gaps)
        checked += 1
        flagged += expect
    assert checked > 60 and 10 < flagged < checked - 10  # both verdicts exercised


def test_folded_wrist_into_base_is_self_collision() -> None:
    # upper arm up, elbow folded to 2.8 rad: the wrists come back down onto the shoulder
    q = np.array([0.0, -np.pi / 2, 2.8, 0.0, np.pi / 2, 0.0])
    limits = s.SafetyLimits(table_z=-10.0, workspace_min=(-2, -2, -11))
    reasons = s.check_joint_target(q, T_flange_tool=T_FT, limits=limits, hand="two_finger")
    assert any("shoulder and wrist 2" in r and "self collision" in r for r in reasons), reasons
    q[2] = 2.0  # less folded: clear
    assert s.check_joint_target(q, T_flange_tool=T_FT, limits=limits, hand="two_finger") == []


def test_joint_path_through_table_is_rejected_endpoints_fine() -> None:
    # wrist 1 swings the tool through the table between two safe end points
    q_mid = k.ik_closest(_top_down(-0.5, -0.1, 0.0), HOME, T_FT)  # fingertips 20 mm deep
    qa, qb = q_mid.copy(), q_mid.copy()
    qa[3] -= 1.4
    qb[3] += 1.4
    kw = {"T_flange_tool": T_FT, "hand": "two_finger"}
    assert s.check_joint_target(qa, **kw) == [] and s.check_joint_target(qb, **kw) == []
    reasons = s.check_joint_path(qa, qb, **kw)
    assert reasons and reasons[0].startswith("path at 4"), reasons
    assert "tool" in reasons[0] and "arm-table collision" in reasons[0]
    assert s.check_joint_path(qa, qa, **kw) == []
    assert s.check_joint_path(HOME, qa, **kw) == []


def test_check_motion() -> None:
    assert s.check_motion(1.05, 1.4, 0.0) == []
    assert "speed" in s.check_motion(4.0, 1.4, 0.0)[0]
    assert "acceleration" in s.check_motion(1.0, 0.0, 0.0)[0]
    assert "finite" in s.check_motion(float("nan"), 1.0, 0.0)[0]
    assert "time" in s.check_motion(1.0, 1.0, -1.0)[0]
    # 2 rad in 0.5 s needs 6 rad/s peak (> pi)
    assert any("peak speed" in r for r in s.check_motion(0, 0, 0.5, distance=2.0))
    assert s.check_motion(0, 0, 3.0, distance=2.0) == []
    assert s.check_motion(0.25, 1.2, 0.0, kind="tool") == []
    assert "speed" in s.check_motion(2.0, 1.2, 0.0, kind="tool")[0]
    with pytest.raises(ValueError):
        s.check_motion(1, 1, 0, kind="cartesian")


@pytest.mark.parametrize(
    "kwargs",
    [
        {"tcp_margin": -1.0},
        {"max_joint_speed": 4.0},
        {"max_tool_speed": 0.0},
        {"workspace_min": (1.0, 0.0, 0.0), "workspace_max": (0.5, 1.0, 1.0)},
        {"joint_upper": (7.0,) * 6},
        {"table_z": float("nan")},
    ],
)
def test_limits_validated(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        s.SafetyLimits(**kwargs)


def test_inputs_not_modified_and_unknown_hand() -> None:
    q = HOME.copy()
    T = T_FT.copy()
    s.check_joint_target(q, T_flange_tool=T, hand="two_finger")
    s.check_joint_path(q, q + 0.1, T_flange_tool=T)
    np.testing.assert_array_equal(q, HOME)
    np.testing.assert_array_equal(T, T_FT)
    with pytest.raises(ValueError, match="unknown hand"):
        s.tool_capsules("three_finger")
