"""Tolerable state delay: the largest tau_s for which the closed loop of Figure 12 stays
bounded on the nonlinear plant (eq. 23), found by bisection, plus sweeps over the
design weights Qc/Rc (the paper's Table 1 reports one point of this curve: tau_s between
0.12T and 0.13T, for weights it does not give).

The linearised check runs the same loop on the linear plant x' = A x(t - tau_s) +
B u(t - tau_i) (same grid, same delays) from a small initial state with r = 0 and asks
whether the state decays: its growth factor over the last half of the run (per second)
must be below 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eyegrasp.errors import InvalidArgument
from services.controller.closed_loop import Metrics, simulate
from services.controller.plant import Delays, linearize


@dataclass
class SweepPoint:
    tau_s: float
    metrics: Metrics
    linear_stable: bool | None = None


@dataclass
class Tolerance:
    tolerable_tau_s: float  # s; 0 when even tau_s = 0 is not bounded
    bounded_at_zero: bool
    hit_max: bool  # bounded up to max_tau_s: the limit is beyond the search range
    points: list[SweepPoint]


def linear_decay_rate(tracker, delays: Delays, duration: float = 2.0, substeps: int = 100) -> float:  # type: ignore[no-untyped-def]
    """Growth of the linearised loop's state norm per second over the second half of a run from
    x(0) = [0.01, 0, -0.01, 0] with r = 0 (< 1: decaying, > 1: growing)."""
    A, B, _ = linearize()
    x0 = np.array([0.01, 0.0, -0.01, 0.0])
    res = simulate(tracker, delays, lambda t: np.zeros((*np.shape(t), 2)), duration, substeps=substeps,
                   linear=(A, B), x0=x0, diverge_threshold=1e9, xmax=1e12)
    y = res.y
    n = np.sqrt((y ** 2).sum(axis=1))
    K = len(n) - 1
    if not np.isfinite(n).all():
        return math.inf
    h = K // 2
    # robust to oscillation: compare the peak norms of the two halves of the second half
    a = n[h: h + h // 2].max()
    b = n[h + h // 2:].max()
    if a == 0.0:
        return 0.0
    dt = (K - h) / 2 * tracker.design.T
    return float((b / a) ** (1.0 / dt))


def tolerable_tau_s(make_tracker: Callable[[], object], tau_i: float, tau_o: float, ref: int = 1,
                    duration: float = 10.0, *, max_tau_s: float = 0.05, tolerance: float = 1e-5,
                    coriolis: str = "paper", saturate: bool = False, substeps: int = 100,
                    check_linear: bool = False, on_point: Callable[[SweepPoint], None] | None = None) -> Tolerance:
    """Bisection on tau_s in [0, max_tau_s] for the bounded/unbounded boundary (assumed single)."""
    for name, v in (("max_tau_s", max_tau_s), ("tolerance", tolerance)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidArgument(f"{name} must be > 0 s, got {v!r}")
    if tolerance >= max_tau_s:
        raise InvalidArgument(f"tolerance ({tolerance}) must be below max_tau_s ({max_tau_s})")
    tracker = make_tracker()
    points: list[SweepPoint] = []

    def run(ts: float) -> bool:
        d = Delays(tau_i, tau_o, ts)
        res = simulate(tracker, d, ref, duration, coriolis=coriolis, saturate=saturate, substeps=substeps)
        lin = linear_decay_rate(tracker, d, substeps=substeps) < 1.0 if check_linear else None
        p = SweepPoint(ts, res.metrics, lin)
        points.append(p)
        if on_point:
            on_point(p)
        return res.metrics.bounded and lin is not False

    if not run(0.0):
        return Tolerance(0.0, False, False, points)
    if run(max_tau_s):
        return Tolerance(max_tau_s, True, True, points)
    lo, hi = 0.0, max_tau_s
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        if run(mid):
            lo = mid
        else:
            hi = mid
    points.sort(key=lambda p: p.tau_s)
    return Tolerance(lo, True, False, points)
