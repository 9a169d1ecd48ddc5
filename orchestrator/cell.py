"""The ``Cell`` interface the state machine talks to, and the plain data crossing it.

A ``Cell`` bundles the arm, gripper, perception, predictor and (in simulation) the sim
judge/oracle. Every method *starts* a call that carries its own deadline (``timeout``
seconds) and returns a ``Call`` handle (``orchestrator.calls``); nothing here blocks.
Implementations: ``orchestrator.grpc_cell.GrpcCell`` (the services' gRPC contracts,
in-process or across processes) and the scripted fakes of the tests.

Values are numpy arrays and frozen dataclasses, never protos, so the machine does not
depend on grpc. Joint vectors are (6,) float64, UR order, rad; poses are 4x4 ``T_a_b``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from orchestrator.calls import Call

OBJECT_CLASSES = ("bottle", "bowl", "ball", "other")
HANDS = ("five_finger", "two_finger")
MODEL_KINDS = ("default", "cnn", "min_pnet", "obb")
#: Grasp sources besides the networks: the oracle (scripted planner on the sim's ground
#: truth: the upper bound) and the centroid baseline (grasp at the cloud's centroid
#: with the class's fixed approach: what a network has to beat).
PRIVILEGED_SOURCES = ("oracle",)
BASELINE_SOURCES = ("centroid",)
#: What a trial may ask the pipeline to pick: a class, or "any" detected object.
PICK_ANY = "any"

# Catalogue objects of the sim and the class each one counts as (paper, Table 6:
# the spray bottle counts as a bottle, the sock ball and the doll as sports balls).
CATALOGUE_CLASS = {
    "bottle": "bottle",
    "bowl": "bowl",
    "ball": "ball",
    "spray_bottle": "bottle",
    "sock_ball": "ball",
    "doll": "ball",
    # instances only (no catalogue object; services/sim/instances.py): the parametric
    # boxes, cans and mugs of clutter, the class ``other``'s training targets
    "box": "other",
    "can": "other",
    "mug": "other",
}
TRAINING_OBJECTS = ("bottle", "bowl", "ball")
UNSEEN_OBJECTS = ("spray_bottle", "sock_ball", "doll")
#: The objects of class ``other`` that exist as parametric instances only ("box@17"): a
#: trial of one needs an instance split other than "reference".
INSTANCE_ONLY_OBJECTS = ("box", "can", "mug")
#: Objects with parametric instances (services/sim/instances.py): "bottle@17".
INSTANCED_OBJECTS = TRAINING_OBJECTS + INSTANCE_ONLY_OBJECTS
#: ``--instances``: which instances a series' trials use, chosen by the trial's seed:
#: the catalogue object ("reference"), the training split (1-40) or the held-out split
#: (1001-1020; in no training set). Mirrors services/sim/instances.py SPLITS.
INSTANCE_SPLITS = {"reference": (0,), "train": tuple(range(1, 41)),
                   "heldout": tuple(range(1001, 1021))}
MAX_DISTRACTORS = 5


def instance_for(object: str, split: str, seed: int) -> int:
    """The instance a trial of ``object`` with ``seed`` uses under ``split`` (0 = the
    catalogue object; objects without instances always 0). Paired seeds give paired
    instances, whichever model or hand the trial is for."""
    if split not in INSTANCE_SPLITS:
        raise ValueError(f"unknown instance split {split!r}; known: {', '.join(INSTANCE_SPLITS)}")
    if object not in INSTANCED_OBJECTS:
        return 0
    pool = INSTANCE_SPLITS[split]
    return pool[seed % len(pool)]


def check_joints(q: object, what: str) -> np.ndarray:
    """(6,) finite float64 copy of ``q`` or ``ValueError`` naming ``what``."""
    arr = np.asarray(q, dtype=np.float64).reshape(-1)
    if arr.shape != (6,):
        raise ValueError(f"{what}: expected 6 joint angles, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: joint angles must be finite, got {arr.tolist()}")
    return arr.copy()


@dataclass(frozen=True)
class CellPoses:
    """Fixed poses and mounting of the cell for the current trial."""

    home: np.ndarray
    observe: np.ndarray  # camera ~45 deg to the table (paper, Figure 24)
    place: np.ndarray  # above the place area
    T_flange_tcp: np.ndarray
    table_height: float  # base frame z of the table top, m
    hand: str
    workspace_min: np.ndarray = field(default_factory=lambda: np.full(3, -np.inf))
    workspace_max: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    T_base_target: np.ndarray | None = None  # ground-truth pose of the target (sim only)
    T_base_place: np.ndarray | None = None  # centre of the place area on the table
    seed: int | None = None  # scene seed actually used (sim only)


@dataclass(frozen=True)
class Motion:
    reached: bool
    reason: str
    duration: float  # controller time, s (sim time for the sim)
    q: np.ndarray  # joints after the motion


@dataclass(frozen=True)
class GripperReading:
    holding: bool
    position: float  # 0 open .. 1 closed
    fault: str = ""


@dataclass(frozen=True)
class CloudReading:
    cloud_id: str
    xyz: np.ndarray  # (N, 3) float32, base frame
    object_class: str
    centroid: np.ndarray  # (3,)
    raw_points: int
    score: float = 1.0
    detector: str = ""  # the perception detector that found it ("ground_truth", ...)
    #: the clouds (base frame) of the capture's other detections: what the grasp must
    #: keep clear of (PredictRequest.obstacles)
    neighbours: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class GraspProposal:
    """A grasp from a grasp source. ``ok``/``reasons`` are the source's own validation
    (the predictor's ``Validation``; the oracle is always ok)."""

    grasp: np.ndarray  # (6,) grasp joints
    source: str  # e.g. "min_pnet/bottle/two_finger@ab12" or "oracle:top-down"
    ok: bool = True
    reasons: tuple[str, ...] = ()
    tcp: np.ndarray | None = None  # T_base_tcp of the grasp, when known
    pregrasp: np.ndarray | None = None  # (6,), when the source plans it
    close_force: float = 0.0  # fraction of max, 0 = default
    inference_time: float = 0.0
    place_above: np.ndarray | None = None  # (6,), when the source plans the place
    place: np.ndarray | None = None  # (6,) release pose
    grip_by_opening: bool = False  # inside grasp (bowl, two-finger): grip by opening


@dataclass(frozen=True)
class JudgeReading:
    grasp_success: bool
    place_success: bool
    max_lift: float
    reason: str = ""


@dataclass(frozen=True)
class UserObject:
    """A user's mesh object from an objects file (orchestrator/objects_file.py): plain
    strings and numbers, so a spec carrying one pickles to worker processes and Ray."""

    mesh: str  # absolute path of the OBJ/STL file
    object_class: str  # one of OBJECT_CLASSES: the class the trial picks
    scale: float = 1.0  # file units -> m
    mass: float = 0.1  # kg
    up: str = "z"  # the file's up axis ("x", "y", "z", "-x", "-y", "-z")

    def __post_init__(self) -> None:
        if self.object_class not in OBJECT_CLASSES:
            raise ValueError(f"class must be one of {OBJECT_CLASSES}, got {self.object_class!r}")


@dataclass(frozen=True)
class TrialSpec:
    """One trial: which object, hand and grasp source, and the scene seed.

    ``object`` is the sim's scene set-up (which catalogue object the scene puts on the
    table, and which one the judge judges); the pipeline is told only ``pick``: the
    class to pick ("" = the class of ``object``, as a user would name it) or "any".
    ``user`` is set for a user's mesh object (``--objects-file``): ``object`` is then its
    name in the file and the sim is reset with the mesh, its scale, mass and class.
    """

    index: int
    seed: int
    object: str  # catalogue name
    hand: str  # "five_finger" | "two_finger"
    model: str = "default"  # "oracle", "centroid" or a predictor model kind
    depth_noise: bool = False
    distractors: int = 0  # random distractors around the object (never of its class)
    pick: str = ""  # "" = the object's class; a class name; or "any"
    user: UserObject | None = None  # a user's mesh object (objects file)
    instance: int = 0  # parametric instance of ``object`` (0 = the catalogue object)

    def __post_init__(self) -> None:
        if self.user is None and self.object not in CATALOGUE_CLASS:
            raise ValueError(
                f"unknown object {self.object!r}; known: {', '.join(CATALOGUE_CLASS)} "
                "(a mesh of your own: --objects-file FILE, docs/sim.md 'Your own objects')")
        if self.hand not in HANDS:
            raise ValueError(f"unknown hand {self.hand!r}; known: {', '.join(HANDS)}")
        if self.model not in PRIVILEGED_SOURCES + BASELINE_SOURCES + MODEL_KINDS:
            raise ValueError(
                f"unknown model {self.model!r}; known: oracle, centroid, {', '.join(MODEL_KINDS)}")
        if self.pick not in ("", PICK_ANY, *OBJECT_CLASSES):
            raise ValueError(f"pick must be a class {OBJECT_CLASSES} or 'any', got {self.pick!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not 0 <= self.distractors <= MAX_DISTRACTORS:
            raise ValueError(f"distractors must be 0..{MAX_DISTRACTORS}, got {self.distractors}")
        if self.instance and (self.user is not None or self.object not in INSTANCED_OBJECTS
                              or not 0 < self.instance < 10**6):
            raise ValueError(f"instance {self.instance} of {self.object!r}: only "
                             f"{', '.join(INSTANCED_OBJECTS)} have instances (1..999999)")
        if self.user is None and self.object in INSTANCE_ONLY_OBJECTS and not self.instance:
            raise ValueError(f"{self.object!r} exists as parametric instances only: give "
                             "--instances train or heldout")

    @property
    def sim_object(self) -> str:
        """The name the sim's Reset is given: ``"bottle"`` or an instance ``"bottle@17"``."""
        return f"{self.object}@{self.instance}" if self.instance else self.object

    @property
    def object_class(self) -> str:
        return self.user.object_class if self.user is not None else CATALOGUE_CLASS[self.object]

    @property
    def pick_class(self) -> str | None:
        """The class the pipeline is asked to pick (None = any detected object)."""
        if self.pick == PICK_ANY:
            return None
        return self.pick or self.object_class


class Cell(Protocol):
    """What the state machine needs from a cell. Every method starts a call with a
    deadline of ``timeout`` seconds and returns its handle."""

    def reset(self, spec: TrialSpec, *, timeout: float) -> Call[CellPoses]: ...

    def move_j(self, q: np.ndarray, *, timeout: float) -> Call[Motion]: ...

    def move_l(self, T_base_tcp: np.ndarray, *, timeout: float) -> Call[Motion]: ...

    def stop_arm(self, *, timeout: float) -> Call[np.ndarray]: ...

    def gripper_open(self, *, timeout: float) -> Call[GripperReading]: ...

    def gripper_close(self, force: float, *, timeout: float) -> Call[GripperReading]: ...

    def gripper_state(self, *, timeout: float) -> Call[GripperReading]: ...

    def capture(self, object_class: str | None, *, timeout: float,
                object_name: str = "") -> Call[CloudReading]:
        """The best detection of ``object_class`` (None = any class); ``object_name``
        (the sim's scene object, oracle paths only) restricts it to that object."""
        ...

    def predict(self, cloud: CloudReading, object_class: str, hand: str, model: str,
                current: np.ndarray | None, *, timeout: float,
                avoid: Sequence[np.ndarray] = ()) -> Call[GraspProposal]:
        """A network's (or baseline's) grasp of ``cloud``; ``avoid``: TCP poses (4x4,
        base) of grasps already blocked in this pick, to keep away from."""
        ...

    def plan_grasp(self, *, timeout: float) -> Call[GraspProposal]: ...

    def judge(self, *, timeout: float) -> Call[JudgeReading]: ...

    def overview(self, *, timeout: float) -> Call[np.ndarray]: ...
