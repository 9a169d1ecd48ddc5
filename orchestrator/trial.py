"""One trial as a pure function of its spec and a cell: ``run_trial(spec, cell) ->
TrialResult``.

This is the unit of work of the demo, the evaluation and the data collection. It
holds no global state and returns plain, picklable data, so a distributed engine
(Ray's ``ray.remote(run_trial)``, Dask, a process pool) can fan trials out over
machines, each worker owning its own cell; nothing here assumes the cell is local.

Success (docs/results.md): the headline is the paper's, Place: the object picked up
and moved to the place area without dropping it (at rest there, upright for bottles
and bowls); Grasp: lifted >= 10 cm and held (the lift criterion of VGN, Breyer et al.
2020, not the paper's). Judged by the sim's ``Judge`` when the cell has one, else from
the hold check (grasp) and a completed sequence (place). ``attempts`` > 1 when the hold
check failed and the machine released, re-observed and tried again: the tables report
first-try success (attempts == 1) and success with the retry apart.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orchestrator.calls import CallError, wait_result
from orchestrator.cell import Cell, CellPoses, TrialSpec
from orchestrator.grasping import source_for
from orchestrator.machine import CallRecord, Machine, MachineOptions, State, StepRecord


@dataclass(frozen=True)
class TrialOptions:
    machine: MachineOptions = field(default_factory=MachineOptions)
    reset_timeout: float = 30.0
    judge_timeout: float = 10.0
    snapshot: bool = False  # overview picture after the lift (sim)


@dataclass
class TrialResult:
    spec: TrialSpec
    final_state: str  # "done" | "failed" | "fault"
    failed_state: str  # "" when done; "reset" when the scene could not be set up
    reason: str
    grasp_success: bool
    place_success: bool
    judged: bool  # success decided by the sim's Judge
    max_lift: float
    source: str  # which grasp source answered, e.g. "oracle:top-down"
    grasp: np.ndarray | None
    grasp_tcp: np.ndarray | None
    cloud: np.ndarray | None
    object_pose: np.ndarray | None
    arm_stopped: bool | None
    wall: float
    call_time: float
    steps: list[StepRecord] = field(default_factory=list)
    calls: list[CallRecord] = field(default_factory=list)
    snapshot: np.ndarray | None = None
    seed_used: int | None = None
    grip_by_opening: bool = False  # the grip mode the proposal carried (inside grasp)
    detector: str = ""  # the perception detector whose detection was picked
    attempts: int = 0  # grasp attempts (1 + retries)
    first_hold: bool | None = None  # the hold check of the first attempt

    @property
    def grasp_source(self) -> str:
        """"oracle" (upper bound), "centroid" (baseline) or "network:<kind>"."""
        m = self.spec.model
        if m in ("oracle", "centroid"):
            return m
        kind = self.source.split("/", 1)[0] if "/" in self.source else m
        return f"network:{kind}"

    @property
    def grasp_first_try(self) -> bool:
        return bool(self.grasp_success and self.attempts <= 1)

    @property
    def place_first_try(self) -> bool:
        return bool(self.place_success and self.attempts <= 1)

    @property
    def faulted(self) -> bool:
        return self.final_state == "fault"

    def row(self) -> dict[str, Any]:
        """One CSV row (no arrays)."""
        s = self.spec
        return {
            "index": s.index, "seed": s.seed, "object": s.object, "instance": s.instance,
            "distractors": s.distractors, "class": s.object_class,
            "hand": s.hand, "model": s.model, "source": self.source, "pick": s.pick or s.object_class,
            "detector": self.detector, "grasp_source": self.grasp_source,
            "attempts": self.attempts,
            "first_hold": "" if self.first_hold is None else int(self.first_hold),
            "grasp_success": int(self.grasp_success), "place_success": int(self.place_success),
            "judged": int(self.judged), "max_lift_m": f"{self.max_lift:.4f}",
            "final_state": self.final_state, "failed_state": self.failed_state,
            "reason": self.reason.replace("\n", " "),
            "arm_stopped": "" if self.arm_stopped is None else int(self.arm_stopped),
            "wall_s": f"{self.wall:.3f}", "call_s": f"{self.call_time:.3f}",
            "grasp_joints": "" if self.grasp is None else " ".join(f"{v:.5f}" for v in self.grasp),
        }


CSV_FIELDS = list(TrialResult(
    spec=TrialSpec(0, 0, "ball", "two_finger"), final_state="", failed_state="", reason="",
    grasp_success=False, place_success=False, judged=False, max_lift=0.0, source="",
    grasp=None, grasp_tcp=None, cloud=None, object_pose=None, arm_stopped=None, wall=0.0,
    call_time=0.0).row())


def run_trial(spec: TrialSpec, cell: Cell, options: TrialOptions | None = None,
              poses: CellPoses | None = None) -> TrialResult:
    """Runs one pick-and-place trial. ``poses`` skips the sim reset (hardware cells:
    the scene is whatever is on the table)."""
    opts = options or TrialOptions()
    t0 = time.monotonic()
    reset_calls: list[CallRecord] = []
    if poses is None:
        call = None
        try:
            call = cell.reset(spec, timeout=opts.reset_timeout)
            poses = wait_result(call, opts.reset_timeout)
        except CallError as err:
            return TrialResult(spec=spec, final_state="fault", failed_state="reset",
                               reason=str(err), grasp_success=False, place_success=False,
                               judged=False, max_lift=0.0, source="", grasp=None,
                               grasp_tcp=None, cloud=None, object_pose=None, arm_stopped=None,
                               wall=time.monotonic() - t0, call_time=time.monotonic() - t0)
        assert call is not None
        reset_calls.append(CallRecord(call.name, "reset",
                                      (call.finished or time.monotonic()) - call.started, "OK"))
    # the pipeline is told the class to pick (or any), not which scene object it is
    machine = Machine(cell, poses, spec.pick_class, spec.hand, source_for(spec.model),
                      opts.machine, snapshot_after=State.LIFT if opts.snapshot else None)
    out = machine.run()
    judged, grasp_ok, place_ok, lift = False, bool(out.holding), out.completed, 0.0
    judge_calls: list[CallRecord] = []
    reason = out.reason
    try:
        call = cell.judge(timeout=opts.judge_timeout)
        j = wait_result(call, opts.judge_timeout)
        judge_calls.append(CallRecord(call.name, "judge",
                                      (call.finished or time.monotonic()) - call.started, "OK"))
        judged, grasp_ok, place_ok, lift = True, j.grasp_success, j.place_success, j.max_lift
        if out.completed and not (j.grasp_success and j.place_success) and j.reason:
            reason = f"judge: {j.reason}"
    except CallError as err:
        if err.code != "UNIMPLEMENTED" and not reason:
            reason = f"judge unavailable: {err}"
    snapshot = out.snapshot
    if opts.snapshot and snapshot is None and out.final is not State.FAULT:
        try:
            snapshot = wait_result(cell.overview(timeout=10.0), 10.0)
        except CallError:
            snapshot = None
    p = out.proposal
    calls = reset_calls + out.calls + judge_calls
    return TrialResult(
        spec=spec, final_state=out.final.value,
        failed_state=out.failed_state.value if out.failed_state else "",
        reason=reason, grasp_success=bool(grasp_ok), place_success=bool(place_ok),
        judged=judged, max_lift=float(lift), source=p.source if p else "",
        grasp=None if p is None else p.grasp.copy(),
        grasp_tcp=None if p is None or p.tcp is None else p.tcp.copy(),
        cloud=None if out.cloud is None else out.cloud.xyz,
        object_pose=None if poses.T_base_target is None else poses.T_base_target.copy(),
        arm_stopped=out.arm_stopped, wall=time.monotonic() - t0,
        call_time=sum(c.duration for c in calls), steps=out.steps, calls=calls,
        snapshot=snapshot, seed_used=poses.seed,
        grip_by_opening=bool(p.grip_by_opening) if p else False,
        detector=out.cloud.detector if out.cloud is not None else "",
        attempts=out.attempts, first_hold=out.first_hold)
