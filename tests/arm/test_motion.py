"""Motion profiles, paths and the kinematic model against closed forms.

The model runs on an injected clock, so every timing here is exact (1e-12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eyegrasp import kinematics as kin
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from eyegrasp.hands import T_FLANGE_TCP
from services.arm import model as m
from services.arm.motion import (
    Decel,
    JointPath,
    linear_joint_path,
    slerp_R,
    trapezoid,
    trapezoid_for_duration,
)
from services.arm.options import HOME_Q

HOME = np.array(HOME_Q)


@pytest.mark.parametrize(("D", "v", "a"), [(1.0, 1.05, 1.4), (0.3, 1.05, 1.4), (2.0, 0.5, 10.0), (1e-4, 1.0, 1.0)])
def test_trapezoid_closed_form_and_consistency(D: float, v: float, a: float) -> None:
    p = trapezoid(D, v, a)
    if D >= v * v / a:
        assert p.duration == pytest.approx(D / v + v / a, abs=1e-12)
        assert p.v == v
    else:
        assert p.duration == pytest.approx(2 * math.sqrt(D / a), abs=1e-12)
        assert p.v == pytest.approx(math.sqrt(D * a))
    t = np.linspace(0, p.duration, 20001)
    s, sd = np.array([p.at(x) for x in t]).T
    assert s[0] == 0 and s[-1] == pytest.approx(D, abs=1e-12)
    assert sd.max() <= v + 1e-12 and sd[0] == 0 and sd[-1] == pytest.approx(0, abs=1e-12)
    # velocity integrates to position (trapezoid rule, error O(dt^2))
    integ = np.concatenate([[0], np.cumsum(0.5 * (sd[1:] + sd[:-1]) * np.diff(t))])
    np.testing.assert_allclose(integ, s, atol=1e-7 * max(D, 1e-3))
    acc = np.diff(sd) / np.diff(t)
    assert np.abs(acc).max() <= a * (1 + 1e-6)
    assert np.all(np.diff(s) >= -1e-15)


def test_trapezoid_for_duration_and_errors() -> None:
    p = trapezoid_for_duration(2.0, 3.0)
    assert p.duration == pytest.approx(3.0) and p.at(3.0)[0] == pytest.approx(2.0)
    assert p.v == pytest.approx(1.0) and p.a == pytest.approx(1.0)
    assert trapezoid(0.0, 1.0, 1.0).duration == 0.0
    for args in ((-1.0, 1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, math.nan)):
        with pytest.raises(InvalidArgument):
            trapezoid(*args)
    with pytest.raises(InvalidArgument):
        trapezoid_for_duration(1.0, 0.0)


def test_decel_closed_form() -> None:
    d = Decel(s0=0.5, v0=1.0, a=4.0)
    assert d.duration == pytest.approx(0.25)
    assert d.s_end == pytest.approx(0.5 + 1.0**2 / (2 * 4.0))
    assert d.at(10.0) == pytest.approx((d.s_end, 0.0))


def test_joint_line_and_lead_gain() -> None:
    q1 = HOME + np.array([0.5, -1.0, 0.2, 0, 0, 0])
    p = JointPath.joint_line(HOME, q1)
    assert p.length == pytest.approx(1.0) and p.lead_gain == pytest.approx(1.0)
    np.testing.assert_allclose(p.at(0.5), HOME + 0.5 * (q1 - HOME))
    np.testing.assert_allclose(p.velocity(0.5, 2.0), 2.0 * (q1 - HOME))


def test_slerp_is_geodesic() -> None:
    from eyegrasp.transforms import rot_z

    R = slerp_R(np.eye(3), rot_z(1.2), np.array([0.0, 0.25, 1.0]))
    np.testing.assert_allclose(R[1], rot_z(0.3), atol=1e-12)
    np.testing.assert_allclose(R[2], rot_z(1.2), atol=1e-12)
    Rh = slerp_R(np.eye(3), rot_z(math.pi), np.array([0.5]))  # half turn
    np.testing.assert_allclose(Rh[0], rot_z(math.pi / 2), atol=1e-9)


def test_linear_joint_path_is_straight_and_rejects_unreachable() -> None:
    T_ft = T_FLANGE_TCP["two_finger"]
    T0 = kin.fk(HOME, T_ft)
    T1 = T0.copy()
    T1[:3, 3] += [0.1, 0.05, -0.1]
    p = linear_joint_path(HOME, T1, T_ft)
    assert p.length == pytest.approx(0.15)
    for s in np.linspace(0, p.length, 37):
        pos = kin.fk(p.at(s), T_ft)[:3, 3]
        expect = T0[:3, 3] + s / p.length * (T1[:3, 3] - T0[:3, 3])
        assert np.linalg.norm(pos - expect) < 2e-5  # piecewise-linear joints, 2 mm steps
    np.testing.assert_allclose(kin.fk(p.end, T_ft), T1, atol=1e-9)
    far = T0.copy()
    far[:3, 3] = [1.2, 0.0, 0.3]
    with pytest.raises(InvalidArgument, match="joint jump|no UR5 joint configuration"):
        linear_joint_path(HOME, far, T_ft)  # the line leaves the reach of the arm


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_model_timing_stop_scaling_and_halt_exact() -> None:
    clk = Clock()
    arm = m.ArmModel(HOME, time_scale=2.0, clock=clk)
    q1 = HOME.copy()
    q1[0] += 1.0
    prof = trapezoid(1.0, 1.05, 1.4)
    mid = arm.start(JointPath.joint_line(HOME, q1), prof)
    clk.t += prof.duration / 2 / 2.0  # half the controller time, at time_scale 2
    s = arm.sample()
    assert s.moving and s.qd[0] == pytest.approx(prof.at(prof.duration / 2)[1])
    clk.t += prof.duration / 2 / 2.0 + 1e-9
    assert arm.wait(mid, 0.0) == (m.REACHED, pytest.approx(prof.duration, abs=1e-6))
    np.testing.assert_allclose(arm.sample().q, q1)
    # speed scaling halves the trajectory rate: double the duration
    arm.set_speed_scaling(0.5)
    mid = arm.start(JointPath.joint_line(q1, HOME), prof)
    clk.t += prof.duration * 2 / 2.0 + 1e-9
    assert arm.wait(mid, 0.0)[1] == pytest.approx(2 * prof.duration, abs=1e-6)
    arm.set_speed_scaling(1.0)
    # stop in the cruise phase: decelerates at the given rate
    q2 = HOME.copy()
    q2[0] -= 3.0
    prof = trapezoid(3.0, 1.05, 1.4)
    mid = arm.start(JointPath.joint_line(HOME, q2), prof)
    clk.t += 2.0 / 2.0  # 2 s controller time: cruising at 1.05
    s_at, v_at = prof.at(2.0)
    arm.stop(3.0)
    clk.t += (v_at / 3.0) / 2.0 + 1e-9
    reason, dur = arm.wait(mid, 0.0)
    assert reason == m.STOPPED and dur == pytest.approx(2.0 + v_at / 3.0, abs=1e-6)
    assert arm.sample().q[0] == pytest.approx(HOME[0] - (s_at + v_at**2 / 6.0), abs=1e-9)
    # a protective stop freezes the arm and refuses motion until cleared
    q3 = arm.sample().q
    mid = arm.start(JointPath.joint_line(q3, HOME), trapezoid(float(np.abs(HOME - q3).max()), 1.0, 1.0))
    clk.t += 0.1
    arm.halt(m.PROTECTIVE_STOP)
    assert arm.wait(mid, 0.0)[0] == m.PROTECTIVE_STOP
    q_ps = arm.sample().q
    clk.t += 5.0
    np.testing.assert_array_equal(arm.sample().q, q_ps)
    with pytest.raises(FailedPrecondition):
        arm.start(JointPath.joint_line(q_ps, HOME), trapezoid(1.0, 1.0, 1.0))
    arm.clear_protective_stop()
    # a path that does not start at the current joints is refused
    with pytest.raises(FailedPrecondition, match="does not start"):
        arm.start(JointPath.joint_line(HOME + 0.1, HOME), trapezoid(0.1, 1.0, 1.0))


def test_stop_deceleration_is_not_softened_by_the_speed_slider() -> None:
    clk = Clock()
    arm = m.ArmModel(HOME, time_scale=1.0, clock=clk)
    arm.set_speed_scaling(0.5)
    q2 = HOME.copy()
    q2[0] -= 3.0
    prof = trapezoid(3.0, 1.05, 1.4)
    mid = arm.start(JointPath.joint_line(HOME, q2), prof)
    clk.t += 4.0  # 2 s of trajectory time at half speed: cruising
    v_ctrl = -arm.sample().qd[0]
    assert v_ctrl == pytest.approx(0.5 * 1.05)
    arm.stop(5.0)
    clk.t += v_ctrl / 5.0 + 1e-9  # standstill after v / a of controller time
    reason, _ = arm.wait(mid, 0.0)
    assert reason == m.STOPPED
    assert arm.sample().qd[0] == 0.0
