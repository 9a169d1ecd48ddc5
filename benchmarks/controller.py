"""Controller benchmarks: one 10 s closed-loop simulation of the paper's tracker on the
delayed nonlinear plant at T/100 (100 000 RK4 steps; tau_i = 0.5T, tau_o = 0.3T,
tau_s = 0.12T), with the C kernel and with the plain-Python RK4 transcription of the same
algorithm measured in the same run (the baseline), and the full
``eyegrasp controller reproduce`` command (a subprocess, cold imports included).

``python -m benchmarks controller [--quick] [--n 5] [--no-reproduce]``
Targets (issue 8): >= 50x real time for the simulation, <= 30 s for reproduce on 2 cores.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=5, help="repetitions of the C-kernel simulation")
    parser.add_argument("--no-reproduce", action="store_true", help="skip timing the reproduce command")


def _sim(use_c: bool) -> tuple[float, object]:
    from services.controller.closed_loop import PaperTracker, simulate
    from services.controller.design import DEFAULT_QC, DEFAULT_QO, ContinuousModel, Weights, digital_redesign
    from services.controller.plant import Delays, linearize

    A, B, C = linearize()
    m = ContinuousModel(A, B, C)
    d = digital_redesign(m, Weights.for_model(m, DEFAULT_QC, DEFAULT_QO), 0.01)
    tr = PaperTracker(d)
    t0 = time.perf_counter()
    res = simulate(tr, Delays(0.005, 0.003, 0.0012), 1, 10.0, use_c=use_c)
    return time.perf_counter() - t0, res


def run(args: argparse.Namespace) -> dict:
    from eyegrasp.runtime import limit_threads

    limit_threads(1)
    quick = getattr(args, "quick", False)
    n = 2 if quick else max(1, getattr(args, "n", 5))
    _sim(True)  # warm up (kernel load, imports)
    c_times = []
    for _ in range(n):
        dt, res_c = _sim(True)
        c_times.append(dt)
    py_dt, res_py = _sim(False)
    import numpy as np

    agree = float(np.nanmax(np.abs(res_c.y - res_py.y)))
    c_best = min(c_times)
    rows = [
        {"case": "closed loop 10 s @ T/100, plain-Python RK4 (baseline)", "seconds": py_dt,
         "x_real_time": 10.0 / py_dt, "speedup_vs_baseline": 1.0},
        {"case": "closed loop 10 s @ T/100, C kernel (best of %d)" % n, "seconds": c_best,
         "x_real_time": 10.0 / c_best, "speedup_vs_baseline": py_dt / c_best},
    ]
    out = {"rows": rows, "baseline": {"case": rows[0]["case"], "seconds": py_dt},
           "max_abs_difference_c_vs_python_rad": agree,
           "target": ">= 50x real time; reproduce <= 30 s"}
    if not (quick or getattr(args, "no_reproduce", False)):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "services.controller.cli", "reproduce", "--out", tmp],
                           cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            rep = time.perf_counter() - t0
        rows.append({"case": "eyegrasp controller reproduce (subprocess, wall)", "seconds": rep,
                     "x_real_time": "", "speedup_vs_baseline": ""})
    return out


if __name__ == "__main__":  # runnable without benchmarks/__main__.py
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    add_arguments(p)
    from benchmarks.common import print_payload

    print_payload("controller", run(p.parse_args()))
