"""Helpers shared by the benchmarks: timing, percentiles, tables, result files."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eyegrasp.runtime import atomic_write_text

RESULTS = Path(__file__).resolve().parent / "results"


def time_calls(fn: Callable[[], Any], n: int, warmup: int = 3) -> np.ndarray:
    """Wall time (s) of ``n`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def stats_ms(samples_s: Sequence[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(samples_s, dtype=float) * 1e3
    return {
        "n": int(a.size),
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
        "mean_ms": float(a.mean()),
    }


class Table:
    """Rows of dicts printed as an aligned text table."""

    def __init__(self, rows: list[dict[str, Any]] | None = None) -> None:
        self.rows: list[dict[str, Any]] = list(rows or [])

    def add(self, **row: Any) -> None:
        self.rows.append(row)

    def render(self) -> str:
        if not self.rows:
            return "(no rows)"
        cols: list[str] = []
        for r in self.rows:
            cols.extend(k for k in r if k not in cols)

        def fmt(v: Any) -> str:
            if isinstance(v, float):
                return f"{v:.4g}"
            return str(v)

        cells = [[fmt(r.get(c, "")) for c in cols] for r in self.rows]
        widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
        lines.append("  ".join("-" * w for w in widths))
        lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
        return "\n".join(lines)


def machine() -> dict[str, Any]:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, check=False).stdout.strip()
    except OSError:
        rev = ""
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "git": rev,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def write_results(name: str, payload: dict[str, Any]) -> Path:
    path = RESULTS / f"{name}.json"
    doc = {"benchmark": name, "machine": machine(), **payload}
    atomic_write_text(path, json.dumps(doc, indent=2, default=float) + "\n")
    return path


def print_payload(name: str, payload: dict[str, Any]) -> None:
    print(f"== benchmark {name} ==")
    rows = payload.get("rows", [])
    print(Table(rows).render())
    for key, value in payload.items():
        if key != "rows" and not isinstance(value, dict | list):
            print(f"{key}: {value}")
