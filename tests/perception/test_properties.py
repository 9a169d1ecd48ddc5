"""Property tests of the pipeline stages (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.perception import pipeline as pl
from services.perception.frame import Intrinsics


@settings(max_examples=40, deadline=None)
@given(fx=st.floats(100, 2000), fy=st.floats(100, 2000), cx=st.floats(0, 640),
       cy=st.floats(0, 480), seed=st.integers(0, 2**32 - 1))
def test_back_projection_inverts_the_pinhole_projection(fx, fy, cx, cy, seed) -> None:  # type: ignore[no-untyped-def]
    K = Intrinsics(640, 480, fx, fy, cx, cy)
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(0.1, 3.0, 50)]
    u = fx * P[:, 0] / P[:, 2] + cx
    v = fy * P[:, 1] / P[:, 2] + cy
    np.testing.assert_allclose(pl.back_project(u, v, P[:, 2], K), P, rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(m=st.integers(1, 200), n=st.integers(1, 300), seed=st.integers(0, 2**63),
       method=st.sampled_from(["random", "farthest"]))
def test_sampling_gives_exactly_n_input_points(m, n, seed, method) -> None:  # type: ignore[no-untyped-def]
    P = np.random.default_rng(seed % 1000).uniform(-1, 1, (m, 3)).astype(np.float32)
    S = pl.sample_points(P, n, method, seed, min_points=1)
    assert S.shape == (n, 3)
    # every sampled point is an input point; with n <= m they are distinct
    member = (S[:, None, :] == P[None, :, :]).all(axis=2).any(axis=1)
    assert member.all()
    if n <= m:
        assert len(np.unique(S, axis=0)) == n
    else:
        assert len(np.unique(S, axis=0)) == len(np.unique(P, axis=0))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lo=st.floats(-1, 0), size=st.floats(0.01, 1))
def test_chop_box_keeps_exactly_the_inside(seed, lo, size) -> None:  # type: ignore[no-untyped-def]
    P = np.random.default_rng(seed).uniform(-1.5, 1.5, (500, 3))
    box = pl.ChopBox((lo, lo, lo), (lo + size, lo + size, lo + size))
    kept = pl.chop_box(P, box)
    inside = np.all((P >= lo) & (P <= lo + size), axis=1)
    np.testing.assert_array_equal(kept, P[inside])
