"""``eyegrasp clear``: table clearing, the clutter-removal benchmark of VGN and GPD.

A round puts 3-6 objects on the table (bottles, bowls and balls: parametric instances,
held-out by default; they may touch) and then picks and places until the table is
empty, nothing is detected any more, or ``--max-failures`` consecutive attempts fail
(VGN's rule: two). Each attempt is one honest pick-and-place through the cell's
services (``run_trial`` with the scene left as it is): the pipeline is asked for
``any`` object, the detector's best detection and its class choose the model; nothing
of the sim's ground truth is used to choose or grasp. The sim's judge is asked
afterwards, per object, what happened (ground truth is used only to score):

- an attempt is a **grasp success** (VGN's GSR) when an object that was on the table
  was lifted >= 10 cm in the hand and not dropped, and a **place** when an object was
  put down in the place area standing (the paper's success);
- **percent cleared** = objects placed / objects in the round (VGN's "percent
  cleared" counts objects removed from the workspace by a successful grasp; an object
  we lift but drop on its way is not cleared here), reported with objects lost (pushed
  off the table or dropped outside the place area).

Rounds are a pure function of their spec (seeded scene, seeded captures) and run on
in-process worker cells (``--workers``), like ``eval --workers``. The run folder gets
``rounds.csv`` (one row per round), ``attempts.csv`` (one row per attempt),
``summary.md`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import dataclasses
import io
import json
import logging
import multiprocessing as mp
import multiprocessing.util
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from eyegrasp.config import load_config
from eyegrasp.errors import EyegraspError
from eyegrasp.runtime import atomic_write_text
from orchestrator import pool
from orchestrator.calls import CallError, wait_result
from orchestrator.cell import HANDS, INSTANCE_SPLITS, MODEL_KINDS, PICK_ANY, TrialSpec
from orchestrator.options import orchestrator_options
from orchestrator.pool import WorkerCell
from orchestrator.runs import new_run_dir
from orchestrator.series import served_models
from orchestrator.trial import TrialOptions, run_trial

log = logging.getLogger("orchestrator.clear")

CLASSES = ("bottle", "bowl", "ball")
#: At most this many bowls in a round (a bowl's footprint is 12-16 cm across).
MAX_BOWLS = 2


@dataclass(frozen=True)
class RoundSpec:
    """One clearing round: the objects (sim names, "bowl@1003"), hand, model, seed."""

    index: int
    seed: int
    hand: str
    objects: tuple[str, ...]
    model: str = "default"
    max_failures: int = 2
    depth_noise: bool = True

    def __post_init__(self) -> None:
        if self.hand not in HANDS:
            raise ValueError(f"unknown hand {self.hand!r}; known: {', '.join(HANDS)}")
        if self.model not in MODEL_KINDS:
            raise ValueError(f"unknown model {self.model!r}; known: {', '.join(MODEL_KINDS)}")
        if not 1 <= len(self.objects) <= 6:
            raise ValueError(f"a round has 1-6 objects, got {len(self.objects)}")
        if self.max_failures < 1:
            raise ValueError("max_failures must be >= 1")

    @property
    def max_attempts(self) -> int:
        """A bound on a round's attempts: twice its objects plus the failures allowed."""
        return 2 * len(self.objects) + self.max_failures


@dataclass
class Attempt:
    round: int
    attempt: int
    detected: str  # class the pipeline picked ("" = nothing detected)
    source: str
    grasp_success: bool
    placed: str  # the object placed in this attempt ("" = none)
    lost: tuple[str, ...]  # objects that left the table without a place in this attempt
    final_state: str
    failed_state: str
    reason: str
    wall_s: float


@dataclass
class RoundResult:
    spec: RoundSpec
    attempts: list[Attempt] = field(default_factory=list)
    placed: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    end: str = ""  # cleared | nothing detected | N consecutive failures | attempt limit | fault
    wall_s: float = 0.0

    @property
    def n_objects(self) -> int:
        return len(self.spec.objects)

    @property
    def cleared_pct(self) -> float:
        return 100.0 * len(self.placed) / self.n_objects

    def row(self) -> dict[str, Any]:
        s = self.spec
        return {"round": s.index, "seed": s.seed, "hand": s.hand, "model": s.model,
                "objects": " ".join(s.objects), "n_objects": self.n_objects,
                "attempts": len(self.attempts),
                "grasp_successes": sum(a.grasp_success for a in self.attempts),
                "placed": len(self.placed), "lost": len(self.lost),
                "cleared_pct": f"{self.cleared_pct:.1f}", "end": self.end,
                "wall_s": f"{self.wall_s:.2f}"}


ROUND_FIELDS = list(RoundResult(RoundSpec(0, 0, "two_finger", ("ball",))).row())
ATTEMPT_FIELDS = [f.name for f in dataclasses.fields(Attempt)]


def plan_rounds(rounds: int, hand: str, model: str, seed: int, *, objects: tuple[int, int] = (3, 6),
                instances: str = "heldout", max_failures: int = 2,
                depth_noise: bool = True) -> list[RoundSpec]:
    """``rounds`` seeded rounds: round ``i`` has seed ``seed + i``; its object count is
    uniform in ``objects`` (inclusive), each object's class uniform among bottle, bowl,
    ball (at most :data:`MAX_BOWLS` bowls) and its instance uniform in the split."""
    lo, hi = objects
    if not 1 <= lo <= hi <= 6:
        raise ValueError(f"objects per round must be 1 <= lo <= hi <= 6, got {lo}-{hi}")
    if instances not in INSTANCE_SPLITS:
        raise ValueError(f"unknown instance split {instances!r}; known: {', '.join(INSTANCE_SPLITS)}")
    split = INSTANCE_SPLITS[instances]
    out = []
    for i in range(rounds):
        rng = np.random.default_rng([seed + i, 7])
        n = int(rng.integers(lo, hi + 1))
        names: list[str] = []
        while len(names) < n:
            cls = CLASSES[int(rng.integers(len(CLASSES)))]
            if cls == "bowl" and sum(x.startswith("bowl") for x in names) >= MAX_BOWLS:
                continue
            k = int(split[int(rng.integers(len(split)))])
            names.append(cls if k == 0 else f"{cls}@{k}")
        out.append(RoundSpec(i, seed + i, hand, tuple(names), model, max_failures, depth_noise))
    return out


def _on_table(T: np.ndarray, poses: Any) -> bool:
    """Whether an object at ``T`` is still on the table to be cleared: over the
    workspace, resting on the table (not pushed off it, not left in the air)."""
    p = T[:3, 3]
    lo, hi = poses.workspace_min, poses.workspace_max
    return bool(lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]
                and poses.table_height - 0.004 <= p[2] <= poses.table_height + 0.25)


def _scene_names(n: int) -> list[str]:
    return ["target"] + [f"distractor_{i}" for i in range(n - 1)]


def run_round(spec: RoundSpec, cell: Any, topts: TrialOptions) -> RoundResult:
    """One round on ``cell`` (a ``GrpcCell`` of a sim cell).

    Before each attempt the sim is reset with the objects still on the table, each
    where it lies (the first reset lays them out at random): a placed object is taken
    away, as VGN removes a grasped object, so the place area is free for the next."""
    t0 = time.monotonic()
    res = RoundResult(spec)
    left: list[tuple[str, np.ndarray | None]] = [(n, None) for n in spec.objects]
    failures = 0
    for k in range(spec.max_attempts):
        seed = spec.seed * 100 + k
        try:
            poses = wait_result(cell.reset_scene(left, seed=seed, hand=spec.hand,
                                                 depth_noise=spec.depth_noise,
                                                 timeout=topts.reset_timeout),
                                topts.reset_timeout)
            now = wait_result(cell.scene_objects(timeout=10.0), 10.0)
        except CallError as err:
            res.end = f"fault: {err}"
            break
        names = _scene_names(len(left))
        left = [(obj, now[sn]) for (obj, _), sn in zip(left, names, strict=True)]
        if not left:
            break
        # the attempt's spec: only what the pipeline may know (pick any, model, hand)
        tspec = TrialSpec(index=spec.index * 100 + k, seed=seed, object="ball",
                          hand=spec.hand, model=spec.model, depth_noise=spec.depth_noise,
                          pick=PICK_ANY)
        r = run_trial(tspec, cell, topts, poses=poses)
        try:
            verdicts = {sn: wait_result(cell.judge(timeout=topts.judge_timeout, object=sn),
                                        topts.judge_timeout) for sn in names}
            after = wait_result(cell.scene_objects(timeout=10.0), 10.0)
        except CallError as err:
            res.end = f"fault: {err}"
            break
        placed, lost, keep = [], [], []
        for (obj, _), sn in zip(left, names, strict=True):
            if verdicts[sn].place_success:
                placed.append(obj)
            elif not _on_table(after[sn], poses):
                lost.append(obj)
            else:
                keep.append((obj, after[sn]))
        grasped = any(v.grasp_success or v.place_success for v in verdicts.values())
        res.placed += placed
        res.lost += lost
        left = keep
        detected = r.source.split("/")[1] if r.source.count("/") >= 2 else ""
        reason = "" if placed else ("no object placed" if r.reason.startswith("judge:")
                                    else r.reason.replace("\n", " ")[:300])
        res.attempts.append(Attempt(spec.index, k, detected, r.source, bool(grasped),
                                    placed[0] if placed else "", tuple(lost), r.final_state,
                                    r.failed_state, reason, r.wall))
        if not left:
            break
        if r.failed_state == "capture" and "no usable" in r.reason:
            res.end = "nothing detected"
            break
        failures = 0 if placed else failures + 1
        if failures >= spec.max_failures:
            res.end = f"{failures} consecutive failures"
            break
    if not res.end:
        res.end = "cleared" if not left else "attempt limit"
    res.wall_s = time.monotonic() - t0
    return res


def _worker_round(spec: RoundSpec) -> RoundResult:
    assert pool._CELL is not None and pool._OPTIONS is not None
    return run_round(spec, pool._CELL, pool._OPTIONS)


def _worker_init(cell_spec: WorkerCell, topts: TrialOptions) -> None:
    """A pool worker's cell, stopped when the worker exits: the in-process cell's
    service threads are not daemons, and a worker process joins its threads before it
    ends, so without the stop the pool's shutdown waits for ever (multiprocessing runs
    finalizers of exitpriority >= 0 before it joins the threads)."""
    pool.worker_init(cell_spec, topts)
    multiprocessing.util.Finalize(None, pool._LOCAL.stop, exitpriority=10)


def run_rounds(specs: Sequence[RoundSpec], cell_spec: WorkerCell, topts: TrialOptions,
               workers: int) -> Iterator[RoundResult]:
    """Rounds on ``workers`` spawned processes, each with its own in-process cell
    (``workers == 1``: in this process)."""
    if workers <= 1:
        cell = pool.worker_init(cell_spec, topts)
        try:
            for s in specs:
                yield run_round(s, cell, topts)
        finally:
            pool._LOCAL.stop()
        return
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                                initargs=(cell_spec, topts)) as ex:
        futs = [ex.submit(_worker_round, s) for s in specs]
        for f in cf.as_completed(futs):
            yield f.result()


def summarise(results: Sequence[RoundResult]) -> dict[str, Any]:
    """GSR, percent cleared and the ends of rounds, by hand and model."""
    out: dict[str, Any] = {}
    for key in sorted({(r.spec.hand, r.spec.model) for r in results}):
        rs = [r for r in results if (r.spec.hand, r.spec.model) == key]
        att = [a for r in rs for a in r.attempts]
        n_obj = sum(r.n_objects for r in rs)
        ends: dict[str, int] = {}
        for r in rs:
            e = r.end.split(":")[0]
            ends[e] = ends.get(e, 0) + 1
        out[f"{key[0]}/{key[1]}"] = {
            "rounds": len(rs), "objects": n_obj, "attempts": len(att),
            "grasp_success_rate": 100.0 * sum(a.grasp_success for a in att) / max(len(att), 1),
            "place_rate": 100.0 * sum(bool(a.placed) for a in att) / max(len(att), 1),
            "percent_cleared": 100.0 * sum(len(r.placed) for r in rs) / max(n_obj, 1),
            "lost": sum(len(r.lost) for r in rs),
            "rounds_fully_cleared": sum(len(r.placed) == r.n_objects for r in rs),
            "ends": ends,
        }
    return out


def _table(summary: dict[str, Any]) -> str:
    lines = ["| hand / model | rounds | objects | attempts | grasp success (GSR) | place per "
             "attempt | percent cleared | lost | rounds cleared | round ends |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for k, v in summary.items():
        ends = ", ".join(f"{e} {n}" for e, n in sorted(v["ends"].items()))
        lines.append(f"| {k} | {v['rounds']} | {v['objects']} | {v['attempts']} | "
                     f"{v['grasp_success_rate']:.1f} % | {v['place_rate']:.1f} % | "
                     f"{v['percent_cleared']:.1f} % | {v['lost']} | {v['rounds_fully_cleared']} | "
                     f"{ends} |")
    return "\n".join(lines)


def _write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def write_run(run_dir: Path, results: Sequence[RoundResult], title: str,
              extra: dict[str, Any]) -> str:
    results = sorted(results, key=lambda r: r.spec.index)
    _write_csv(run_dir / "rounds.csv", ROUND_FIELDS, [r.row() for r in results])
    _write_csv(run_dir / "attempts.csv", ATTEMPT_FIELDS,
               [{**dataclasses.asdict(a), "lost": " ".join(a.lost)}
                for r in results for a in r.attempts])
    summary = summarise(results)
    atomic_write_text(run_dir / "summary.json",
                      json.dumps({"summary": summary, **extra}, indent=2) + "\n")
    text = f"# {title}\n\n{_table(summary)}\n"
    atomic_write_text(run_dir / "summary.md", text)
    return text


def clear_main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(
        prog="eyegrasp clear",
        description="Table clearing in the simulated cell: 3-6 objects per round, pick and "
                    "place ('any' object, the honest pipeline) until the table is empty, "
                    "nothing is detected or --max-failures consecutive failures; grasp "
                    "success rate and percent cleared (VGN / GPD's clutter removal).")
    p.add_argument("--rounds", type=int, default=50)
    p.add_argument("--objects", default="3-6", metavar="LO-HI",
                   help="objects per round (e.g. 4-4 for VGN's 4-object piles; default 3-6)")
    p.add_argument("--hands", default=",".join(HANDS))
    p.add_argument("--model", default="default", help=f"one of {list(MODEL_KINDS)}")
    p.add_argument("--instances", default="heldout", choices=sorted(INSTANCE_SPLITS))
    p.add_argument("--max-failures", type=int, default=2)
    p.add_argument("--pick-order", default=None, metavar="CLASSES",
                   help="classes to pick first, e.g. bottle (tall objects before their "
                        "neighbours can knock them over); default: the cell config's "
                        "[orchestrator] pick_order, else the detector's best detection; "
                        "\"\" = none (overrides the config's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first round")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--config", help="cell config (default: configs/sim_cell.toml)")
    p.add_argument("--run-dir", help="run folder (default: runs/<stamp>-clear)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    try:
        lo, _, hi = args.objects.partition("-")
        n = (int(lo), int(hi or lo))
        if args.rounds < 1 or args.workers < 1:
            raise ValueError("--rounds and --workers must be >= 1")
        hands = [h.strip() for h in args.hands.split(",") if h.strip()]
        specs = [s for h in hands for s in plan_rounds(args.rounds, h, args.model, args.seed,
                                                        objects=n, instances=args.instances,
                                                        max_failures=args.max_failures)]
        specs = [dataclasses.replace(s, index=i) for i, s in enumerate(specs)]
        cfg = load_config(args.config)
        opts = orchestrator_options(cfg)
        mopts = opts.machine()
        if args.pick_order is not None:
            mopts = dataclasses.replace(mopts, pick_order=tuple(
                c.strip() for c in args.pick_order.split(",") if c.strip()))
        models = served_models(cfg)
    except (ValueError, EyegraspError) as exc:
        print(f"eyegrasp clear: {exc}", file=sys.stderr)
        return 2
    kind = "min_pnet" if args.model == "default" else args.model  # checked per class below
    missing = [] if models is None else sorted(
        {f"{c}/{h}" for h in hands for c in CLASSES
         if not any(mc == c and mh == h and (args.model == "default" or mk == kind)
                    for mk, mc, mh in models)})
    if models is None:
        print("eyegrasp clear: the predictor did not start (no models?)", file=sys.stderr)
        return 2
    if missing:
        print(f"eyegrasp clear: no model for {', '.join(missing)} (train one: docs/predictor.md)",
              file=sys.stderr)
        return 2
    run_dir = Path(args.run_dir) if args.run_dir else new_run_dir(cfg, "clear")
    run_dir.mkdir(parents=True, exist_ok=True)
    topts = TrialOptions(machine=mopts, reset_timeout=opts.reset_timeout,
                         judge_timeout=opts.judge_timeout)
    cell_spec = WorkerCell(config=cfg.path or None, names=("sim", "perception", "predictor"),
                           optional=("predictor",))
    t0 = time.monotonic()
    results: list[RoundResult] = []
    bar = tqdm(total=len(specs), desc="rounds", unit="round", disable=args.no_progress,
               file=sys.stderr, dynamic_ncols=True)
    title = f"eyegrasp clear --rounds {args.rounds} --objects {args.objects} --model {args.model}"
    if mopts.pick_order:
        title += f" --pick-order {','.join(mopts.pick_order)}"
    try:
        for r in run_rounds(specs, cell_spec, topts, args.workers):
            results.append(r)
            bar.update(1)
            s = summarise(results)
            bar.set_postfix(cleared=f"{np.mean([v['percent_cleared'] for v in s.values()]):.0f}%")
            write_run(run_dir, results, title + " (running)", {})
    except KeyboardInterrupt:
        bar.close()
        if results:
            write_run(run_dir, results, title + " (interrupted)", {})
        print(f"eyegrasp clear: interrupted; partial results in {run_dir}", file=sys.stderr)
        return 130
    bar.close()
    text = write_run(run_dir, results, title, {"wall_s": time.monotonic() - t0,
                                               "args": vars(args)})
    print(text)
    print(f"run folder: {run_dir}")
    return 0
