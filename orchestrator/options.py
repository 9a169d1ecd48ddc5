"""The ``[orchestrator]`` table of the cell config, parsed strictly.

Example (every key optional; the defaults work for configs/sim_cell.toml)::

    [orchestrator]
    trials = 20                      # eyegrasp demo: trials in the series
    objects = ["bottle", "bowl", "ball"]
    hands = ["five_finger", "two_finger"]
    model = "default"                # predictor model kind, or "oracle"
    seed = 0
    timeouts = { capture = 20.0 }    # per-state timeouts, s (state names, lower case)
    ready_timeout = 90.0             # s for a service to become SERVING
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eyegrasp import hands as eyehands
from eyegrasp.config import CellConfig, parse_options
from orchestrator.cell import CATALOGUE_CLASS, HANDS, MODEL_KINDS, CellPoses, check_joints
from orchestrator.machine import DEFAULT_TIMEOUTS, MachineOptions, State
from orchestrator.supervisor import SupervisorOptions

# Poses of a cell without a simulator, base (DH) frame, working side +x. HOME: TCP
# 0.49 m in front of the base, 0.30 m up. OBSERVE: the wrist camera (eyegrasp.hands
# T_FLANGE_CAMERA_DEFAULT) at (0.15, 0, 0.50) m with its optical axis 45 deg down
# towards +x (paper, Figure 24). PLACE: two-finger TCP pointing down at (0.30, -0.45,
# 0.25) m. All three are eyegrasp.kinematics.ik_closest solutions near HOME.
HOME_Q = (np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)
OBSERVE_Q = (1.6645, -2.5253, 1.6903, -0.8686, -0.6171, -2.9792)
PLACE_Q = (1.9556, -1.4639, 1.5775, -1.6843, -1.5708, -2.7568)


@dataclass(frozen=True)
class OrchestratorOptions:
    # series (eyegrasp demo)
    trials: int = 20
    objects: list[str] = field(default_factory=lambda: ["bottle", "bowl", "ball"])
    hands: list[str] = field(default_factory=lambda: ["five_finger", "two_finger"])
    model: str = "default"
    seed: int = 0
    depth_noise: bool = True
    overview_images: bool = True
    # state machine
    timeouts: dict[str, float] = field(default_factory=dict)
    backoff: float = 0.10
    lift: float = 0.15
    retreat: float = 0.10
    close_force: float = 0.0
    # a failed hold check: release, re-observe and try again this many times (0 = off)
    hold_retries: int = 1
    # the hand stopped short of the grasp pose or the pre-grasp (blocked by contact): back
    # out, re-observe and try again this many times, the blocked grasp avoided (0 = off)
    blocked_retries: int = 1
    # a grasp refused before the arm moves (the source's validation, or not on the object's
    # cloud): capture again from the look-again poses first this many times (0 = off)
    refused_retries: int = 1
    # picking "any": the classes looked for first (MachineOptions.pick_order); [] = the
    # detector's best detection
    pick_order: list[str] = field(default_factory=list)
    # nothing detected from the observe pose: look again with the camera turned by each
    # of these angles about the point it looks at, deg (MachineOptions.look_again); [] = off
    look_again: list[float] = field(default_factory=lambda: [25.0, -25.0])
    reset_timeout: float = 30.0
    judge_timeout: float = 10.0
    # sim cells: simulated seconds to let the arm settle after each motion through the
    # arm service (SimService.Step); 0 = off
    sim_settle_s: float = 0.25
    # after a fault: how long to wait for the services to be SERVING again, s
    recover_timeout: float = 120.0
    # cell poses of cells without a simulator (the sim's SceneInfo gives its own), rad
    home_q: list[float] = field(default_factory=lambda: list(HOME_Q))
    observe_q: list[float] = field(default_factory=lambda: list(OBSERVE_Q))
    place_q: list[float] = field(default_factory=lambda: list(PLACE_Q))
    table_height: float = 0.0
    # cells without a simulator: fence, speed, calibration, judge (orchestrator/realcell.py)
    real_cell: dict[str, Any] = field(default_factory=dict)
    # supervisor
    ready_timeout: float = 90.0
    grace: float = 8.0
    backoff_initial: float = 0.5
    backoff_max: float = 10.0
    crash_limit: int = 5
    crash_window: float = 60.0

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        bad = [o for o in self.objects if o not in CATALOGUE_CLASS]
        if bad or not self.objects:
            raise ValueError(f"objects must be a non-empty list of {sorted(CATALOGUE_CLASS)}, "
                             f"got {self.objects}")
        bad = [h for h in self.hands if h not in HANDS]
        if bad or not self.hands:
            raise ValueError(f"hands must be a non-empty list of {list(HANDS)}, got {self.hands}")
        if self.model not in ("oracle", "centroid") and self.model not in MODEL_KINDS:
            raise ValueError(f"model must be 'oracle', 'centroid' or one of {list(MODEL_KINDS)}, "
                             f"got {self.model!r}")
        states = {s.value for s in DEFAULT_TIMEOUTS}
        unknown = sorted(set(self.timeouts) - states)
        if unknown:
            raise ValueError(f"timeouts: unknown state(s) {unknown}; known: {sorted(states)}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        for name in ("home_q", "observe_q", "place_q"):
            check_joints(getattr(self, name), name)
        self.machine()  # validates the rest
        self.supervisor()

    def machine(self) -> MachineOptions:
        timeouts = {**DEFAULT_TIMEOUTS, **{State(k): float(v) for k, v in self.timeouts.items()}}
        return MachineOptions(timeouts=timeouts, backoff=self.backoff, lift=self.lift,
                              retreat=self.retreat, close_force=self.close_force,
                              hold_retries=self.hold_retries,
                              blocked_retries=self.blocked_retries,
                              refused_retries=self.refused_retries,
                              pick_order=tuple(self.pick_order),
                              look_again=tuple(float(a) for a in self.look_again))

    def cell_poses(self, hand: str) -> CellPoses:
        """Poses of a cell without a simulator (fake or hardware)."""
        return CellPoses(home=np.array(self.home_q), observe=np.array(self.observe_q),
                         place=np.array(self.place_q),
                         T_flange_tcp=np.array(eyehands.T_FLANGE_TCP[hand]),
                         table_height=self.table_height, hand=hand)

    def supervisor(self, echo: bool = True) -> SupervisorOptions:
        return SupervisorOptions(ready_timeout=self.ready_timeout, grace=self.grace,
                                 backoff_initial=self.backoff_initial,
                                 backoff_max=self.backoff_max, crash_limit=self.crash_limit,
                                 crash_window=self.crash_window, echo=echo)


def orchestrator_options(cell: CellConfig, **overrides: Any) -> OrchestratorOptions:
    table = {**cell.orchestrator, **{k: v for k, v in overrides.items() if v is not None}}
    return parse_options(OrchestratorOptions, table,
                         where=f"{cell.path or 'config'}: [orchestrator]")
