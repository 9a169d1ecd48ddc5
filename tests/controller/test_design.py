"""LQR tracker, observer and digital redesign (eq. 6-19) against closed forms."""

import itertools

import numpy as np
import pytest
import scipy.linalg as sla

from eyegrasp.errors import InvalidArgument
from services.controller.design import (
    ContinuousModel,
    Weights,
    analogue_design,
    d2c,
    digital_redesign,
    zoh_blocks,
)
from services.controller.plant import linearize


def _plant_model():
    A, B, C = linearize()
    return ContinuousModel(A, B, C)


def test_scalar_lqr_tracker_matches_closed_form():
    a, b, q, r = 2.0, 3.0, 5.0, 0.7
    m = ContinuousModel(np.array([[a]]), np.array([[b]]), np.array([[1.0]]))
    an = analogue_design(m, Weights(np.array([[q]]), np.array([[r]]), np.array([[1.0]]), np.array([[1.0]])))
    P = r * (a + np.sqrt(a * a + b * b * q / r)) / (b * b)  # positive root of 2aP - b^2 P^2 / r + q = 0
    K = b * P / r
    Ec = -(b / r) * q / (a - b * K)  # eq. 10
    assert an.P[0, 0] == pytest.approx(P, rel=1e-12)
    assert an.Kc[0, 0] == pytest.approx(K, rel=1e-12)
    assert an.Ec[0, 0] == pytest.approx(Ec, rel=1e-12)


def test_care_residual_and_observer_gain():
    m = _plant_model()
    w = Weights.for_model(m, 1e6)
    an = analogue_design(m, w)
    A, B, C, P = m.A, m.B, m.C, an.P
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(w.Rc, B.T @ P) + C.T @ w.Qc @ C  # eq. 11
    assert np.abs(res).max() < 1e-9 * np.abs(C.T @ w.Qc @ C).max()
    np.testing.assert_allclose(an.Lc, an.Po @ C.T @ np.linalg.inv(w.Ro), rtol=1e-10)  # eq. 13
    assert np.linalg.eigvals(A - an.Lc @ C).real.max() < 0


def test_redesign_blocks_match_the_inverse_formulas():
    m = _plant_model()
    d = digital_redesign(m, Weights.for_model(m, 1e8), 0.01)
    A, T = m.A, 0.01
    G = sla.expm(A * T)
    Ainv = np.linalg.inv(A)
    H = (G - np.eye(4)) @ Ainv @ m.B
    GL = (G - np.eye(4)) @ Ainv @ d.analogue.Lc
    Kc = d.analogue.Kc
    np.testing.assert_allclose(d.G, G, rtol=1e-12)
    np.testing.assert_allclose(d.H, H, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(d.Kd, np.linalg.inv(np.eye(2) + Kc @ H) @ Kc @ G, rtol=1e-8)  # eq. 15
    np.testing.assert_allclose(d.Ed, np.linalg.inv(np.eye(2) + Kc @ H) @ d.analogue.Ec, rtol=1e-8)  # eq. 16
    np.testing.assert_allclose(d.Ld, GL @ np.linalg.inv(np.eye(2) + m.C @ GL), rtol=1e-8, atol=1e-12)  # eq. 19
    # separation: loop poles = controller poles and observer poles
    pe = np.sort_complex(np.concatenate([np.linalg.eigvals(d.G - d.H @ d.Kd),
                                         np.linalg.eigvals((np.eye(4) - d.Ld @ m.C) @ d.G)]))
    np.testing.assert_allclose(np.sort_complex(d.poles()), pe, atol=1e-8)


def test_d2c_inverts_zero_order_hold():
    m = _plant_model()
    G, (H,) = zoh_blocks(m.A, [m.B], 0.01)
    A2, B2 = d2c(G, H, 0.01)
    np.testing.assert_allclose(A2, m.A, atol=1e-9)
    np.testing.assert_allclose(B2, m.B, atol=1e-9)


def _step_gap(T, seconds=0.5):
    """max |y_digital(kT) - y_analogue(kT)| for a unit step on joint 1, state feedback (eq. 8 vs 14)."""
    m = _plant_model()
    w = Weights.for_model(m, 1e4)
    d = digital_redesign(m, w, T)
    Kc, Ec = d.analogue.Kc, d.analogue.Ec
    r = np.array([1.0, 0.0])
    Acl = m.A - m.B @ Kc
    K = round(seconds / T)
    x, gap = np.zeros(4), 0.0
    Phi, (Gam,) = zoh_blocks(Acl, [m.B @ Ec], T)
    xa = np.zeros(4)
    for _ in range(K):
        x = d.G @ x + d.H @ (-d.Kd @ x + d.Ed @ r)
        xa = Phi @ xa + Gam @ r
        gap = max(gap, np.abs(m.C @ (x - xa)).max())
    return gap


def test_digital_redesign_approaches_analogue_loop_as_T_shrinks():
    g = [_step_gap(T) for T in (0.02, 0.01, 0.005, 0.0025)]
    assert g[-1] < 5e-3  # unit step
    for a, b in itertools.pairwise(g):
        assert 0.45 < b / a < 0.55  # first order in T: halving T halves the gap


@pytest.mark.parametrize("kw, msg", [
    (dict(Qc=-np.eye(2)), "Qc must be positive semidefinite"),
    (dict(Rc=np.zeros((2, 2))), "Rc must be positive definite"),
    (dict(Rc=np.array([[1.0, 2.0], [0.0, 1.0]])), "Rc must be symmetric"),
    (dict(Qc=np.full((2, 2), np.nan)), "non-finite"),
    (dict(Ro=np.eye(3)), "Ro must be 2x2"),
])
def test_bad_weights_rejected(kw, msg):
    m = _plant_model()
    w = Weights.for_model(m, 1e6)
    w = Weights(**{**dict(Qc=w.Qc, Rc=w.Rc, Qo=w.Qo, Ro=w.Ro), **kw})
    with pytest.raises(InvalidArgument, match=msg):
        digital_redesign(m, w, 0.01)


@pytest.mark.parametrize("T", [0.0, -0.01, float("nan")])
def test_bad_sample_time_rejected(T):
    m = _plant_model()
    with pytest.raises(InvalidArgument, match="sample time"):
        digital_redesign(m, Weights.for_model(m, 1e6), T)


def test_unstable_digital_design_rejected():
    m = _plant_model()
    with pytest.raises(InvalidArgument, match="unstable"):
        digital_redesign(m, Weights.for_model(m, 1e6, qo_over_ro=1e12), 0.01)
