"""A local pool of trial workers, each owning its own in-process cell.

``run_pool(specs, workers, cell_spec, options)`` yields ``TrialResult``s as they finish.
Workers are spawned processes (MuJoCo/EGL must not be forked) fed from a queue; each
builds a ``LocalCell`` (``cell_spec``) once, runs the pure ``run_trial(spec, cell)``
and stops its cell before exiting; a worker that dies has its trial reported lost.
``workers == 1`` runs inline in this process. The unit of work is plain data in and
out, so Ray or Dask can replace this pool without touching the trial code.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import queue as queue_mod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from orchestrator.cell import TrialSpec
from orchestrator.trial import TrialOptions, TrialResult, run_trial

log = logging.getLogger("orchestrator.pool")


@dataclass(frozen=True)
class WorkerCell:
    """What each worker builds: services of ``config`` in-process (``LocalCell``)."""

    config: str | None = None
    names: tuple[str, ...] = ("sim", "perception")
    direct_sim: bool = True  # arm/gripper commands straight to the sim
    optional: tuple[str, ...] = ()  # may stay NOT_SERVING (predictor without models)
    options: dict[str, dict[str, Any]] = field(
        default_factory=lambda: {"perception": {"publish": False}})
    keep_snapshot: bool = False


_CELL: Any = None  # this worker's cell
_LOCAL: Any = None
_OPTIONS: TrialOptions | None = None
_SPEC: WorkerCell | None = None


def worker_init(cell_spec: WorkerCell, trial_options: TrialOptions) -> Any:
    """Builds this process's cell once; returns the ``GrpcCell``."""
    global _CELL, _LOCAL, _OPTIONS, _SPEC
    os.environ.setdefault("MUJOCO_GL", "egl")
    from eyegrasp.config import load_config
    from eyegrasp.runtime import limit_threads
    from orchestrator.local import LocalCell

    limit_threads(1)
    logging.basicConfig(level=logging.WARNING)
    _LOCAL = LocalCell(load_config(cell_spec.config), list(cell_spec.names),
                       direct_sim=cell_spec.direct_sim, options=cell_spec.options,
                       optional=set(cell_spec.optional))
    _CELL = _LOCAL.start().grpc_cell
    _OPTIONS, _SPEC = trial_options, cell_spec
    return _CELL


def worker_trial(spec: TrialSpec) -> TrialResult:
    assert _CELL is not None and _SPEC is not None
    r = run_trial(spec, _CELL, _OPTIONS)
    r.steps, r.calls = [], []  # keep what crosses the pipe small
    if not _SPEC.keep_snapshot:
        r.snapshot = None
    return r


def _worker_main(cell_spec: WorkerCell, topts: TrialOptions, tasks: Any, results: Any) -> None:
    """A worker process: its own cell; specs in, results out; None stops it."""
    worker_init(cell_spec, topts)
    try:
        while (spec := tasks.get()) is not None:
            results.put(("start", os.getpid(), spec))
            try:
                results.put(("done", os.getpid(), worker_trial(spec)))
            except Exception as exc:  # a bug: report it, keep the worker
                results.put(("error", os.getpid(), (spec, repr(exc))))
    finally:
        _LOCAL.stop()


def _run_pool(specs: Sequence[TrialSpec], workers: int, cell_spec: WorkerCell,
              topts: TrialOptions) -> Iterator[TrialResult]:
    """Worker processes (spawned: MuJoCo/EGL must not be forked) fed from a queue. Each
    stops its cell before exiting; a worker that dies has its trial reported lost."""
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    for spec in specs:
        tasks.put(spec)
    procs = [ctx.Process(target=_worker_main, args=(cell_spec, topts, tasks, results),
                         daemon=True, name=f"collect-{i}") for i in range(workers)]
    for pr in procs:
        tasks.put(None)
        pr.start()
    in_flight: dict[int, TrialSpec] = {}
    left = len(specs)
    try:
        while left:
            try:
                kind, pid, payload = results.get(timeout=5.0)
            except queue_mod.Empty:
                dead = [pr for pr in procs if not pr.is_alive() and pr.pid in in_flight]
                for pr in dead:
                    spec = in_flight.pop(pr.pid)
                    log.error("worker %d died (exit %s) in trial %d", pr.pid, pr.exitcode,
                              spec.index)
                    left -= 1
                if not any(pr.is_alive() for pr in procs) and left:
                    raise RuntimeError(f"all collection workers exited with {left} trials left") from None
                continue
            if kind == "start":
                in_flight[pid] = payload
            elif kind == "done":
                in_flight.pop(pid, None)
                left -= 1
                yield payload
            else:
                spec, err = payload
                in_flight.pop(pid, None)
                left -= 1
                log.error("trial %d raised in worker %d: %s", spec.index, pid, err)
    finally:
        for pr in procs:
            pr.join(timeout=30)
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
                pr.join(timeout=5)


def _run_inline(specs: Sequence[TrialSpec], cell_spec: WorkerCell,
                topts: TrialOptions) -> Iterator[TrialResult]:
    worker_init(cell_spec, topts)
    try:
        for spec in specs:
            yield worker_trial(spec)
    finally:
        _LOCAL.stop()


def run_pool(specs: Sequence[TrialSpec], workers: int, cell_spec: WorkerCell,
             topts: TrialOptions) -> Iterator[TrialResult]:
    """Results of ``specs`` (in completion order) from ``workers`` worker cells."""
    if workers > 1:
        return _run_pool(specs, workers, cell_spec, topts)
    return _run_inline(specs, cell_spec, topts)
