"""OKID + ERA against a known linear system and on the manipulator (Figure 15)."""

import numpy as np
import pytest

from services.controller import okid
from services.controller.plant import linearize


def _random_system(n, m, p, seed):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ np.diag(rng.uniform(0.3, 0.95, n) * rng.choice([-1, 1], n)) @ Q.T
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n))


def _runs(A, B, C, runs, N, seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(runs, N, B.shape[1]))
    y = np.zeros((runs, N, C.shape[0]))
    for r in range(runs):
        x = np.zeros(A.shape[0])
        for k in range(N):
            y[r, k] = C @ x
            x = A @ x + B @ u[r, k]
    return u, y


def _markov(A, B, C, K):
    out, Ak = [np.zeros((C.shape[0], B.shape[1]))], np.eye(A.shape[0])
    for _ in range(K):
        out.append(C @ Ak @ B)
        Ak = Ak @ A
    return np.array(out)


def test_okid_recovers_known_system_from_noise_free_data():
    A, B, C = _random_system(4, 2, 2, seed=7)
    u, y = _runs(A, B, C, runs=30, N=30, seed=1)
    D, alpha, beta = okid.observer_markov(u, y, order=2)
    Y = okid.system_markov(D, alpha, beta, 11)
    np.testing.assert_allclose(Y, _markov(A, B, C, 11), atol=1e-8)
    A2, B2, C2, D2, _s = okid.era(Y, 5, 5)
    assert A2.shape == (4, 4)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A2)), np.sort_complex(np.linalg.eigvals(A)), atol=1e-8)
    np.testing.assert_allclose(_markov(A2, B2, C2, 15), _markov(A, B, C, 15), atol=1e-8)
    assert np.abs(D2).max() < 1e-10


@pytest.mark.parametrize("n", [2, 3, 5])
def test_era_finds_true_order(n):
    A, B, C = _random_system(n, 2, 2, seed=n)
    Y = _markov(A, B, C, 13)
    *_, s = okid.era(Y, 6, 6)
    A2, *_ = okid.era(Y, 6, 6)
    assert A2.shape == (n, n)
    assert s[n - 1] / s[0] > 1e-6 and s[n] / s[0] < 1e-12


def test_era_agrees_with_python_control():
    import control
    A, B, C = _random_system(3, 2, 2, seed=11)
    Y = _markov(A, B, C, 13)
    A2, _B2, _C2, *_ = okid.era(Y, 6, 6)
    sys, _hsv = control.eigensys_realization(np.transpose(Y, (1, 2, 0)), 3, m=6, n=6, dt=True)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(sys.A)), np.sort_complex(np.linalg.eigvals(A2)), atol=1e-8)


def test_identifies_the_manipulator():
    ident = okid.identify()
    assert ident.order == 4
    s = ident.hankel_singular_values
    assert s[4] / s[3] < 1e-10  # exact order 4 (shared/notes/control.md)
    A, _, _ = linearize()
    poles_c = np.sort(np.log(np.linalg.eigvals(ident.A).astype(complex)).real / ident.T)
    np.testing.assert_allclose(poles_c, np.sort(np.linalg.eigvals(A).real), rtol=5e-3)
    errs = dict(ident.output_errors)
    assert errs[0.1] < 1e-5 and errs[0.2] < 1e-5 and errs[0.3] < 1e-4  # Figure 15's 1e-6..1e-5 for short horizons
    assert errs[1.0] > errs[0.3]  # and it grows with the horizon (nonlinearity)
