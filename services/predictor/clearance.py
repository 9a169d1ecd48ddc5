"""Clearance from neighbouring objects: turn a predicted grasp until the open hand
misses them.

The networks see the target's isolated cloud only (the paper's input, section 3.3), so
they predict the grasp of the object as if it stood alone. In clutter the open hand on
its way in (pre-grasp -> grasp) and at the grasp then runs into a neighbour: with three
touching distractors that was 51 of the five-finger CNN's 105 failed picks ("grasp
pose not reached: blocked", docs/results.md "Clutter"). A grasp of an upright object
can be turned about the object's vertical axis and stay a grasp of the same kind (the
oracle plans side grasps turned up to +-80 deg, rim grasps on any side of the bowl,
top-down grasps at any yaw: services/sim/oracle.py), so :func:`clear_grasp` tries the
network's grasp turned by :attr:`ClearanceConfig.turns` and keeps the turn of fewest
neighbour points inside the open hand (:func:`eyegrasp.hands.open_hand_shapes`, grown
by ``margin``) along the approach (``steps`` poses from the pre-grasp, ``backoff`` back
along the approach and ``side_rise`` up for a side grasp, as the orchestrator plans it,
to the grasp) and the lift; ties go to the smaller turn. A grasp near one of ``avoid``
(grasps blocked earlier in the same pick: the hand met something this check did not
see, e.g. the far side of a neighbour the camera cannot see, or the target itself)
ranks after every grasp that is not, whatever its points (:func:`near_avoided`). A turn is taken only when it
passes ``accept`` (the predictor's validation) and its pre-grasp and lift are reachable
and pass the arm's checks (:func:`path_safe`), and a five-finger side grasp only up to
43 deg clockwise of the radial approach (:attr:`ClearanceConfig.five_side_min_offset`:
further round the soft hand holds a bottle tilted and it topples at the place). A grasp already clear is not touched, so
a scene without neighbours gets exactly the network's grasp.

The neighbours are what perception measured: the clouds of the capture's other
detections (``PredictRequest.obstacles``), less their points within ``exclude`` of the
target's own cloud (a second detection of the target itself, a touching neighbour's
contact patch). Nothing here knows the simulator.

Turns about the vertical through ``pivot``: the TCP for side and top-down grasps (the
two-finger TCP on the bottle's axis, the five-finger one 8 mm in front of it, the
top-down TCP over the object's centre), the centre of the cloud's horizontal bounds for
the five-finger rim grasp (its TCP sits near the rim); the refinement that follows
(:mod:`refine`) snaps a turned side or rim grasp onto the fitted axis or rim again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eyegrasp import hands, kinematics, safety
from eyegrasp.errors import InvalidArgument
from eyegrasp.transforms import angle_between, angle_xy, rot_z

__all__ = ["ClearanceConfig", "ClearanceResult", "approach_offset", "approach_poses", "check_avoid",
           "clear_grasp", "hand_hits", "near_avoided", "neighbour_points", "path_safe"]


@dataclass(frozen=True)
class ClearanceConfig:
    margin: float = 0.005  # neighbour points within this of the open hand count, m
    exclude: float = 0.012  # neighbour points within this of the target's cloud dropped, m
    near: float = 0.35  # only neighbour points within this of the grasp TCP, m
    max_points: int = 3000  # at most this many neighbour points (evenly subsampled)
    backoff: float = 0.10  # the pre-grasp this far back along the approach (MachineOptions.backoff), m
    side_rise: float = 0.10  # ... and a side grasp's this far up (MachineOptions.side_rise), m
    lift: float = 0.15  # the lift (MachineOptions.lift), m
    steps: int = 6  # poses from the pre-grasp to the grasp
    lift_steps: int = 3  # poses of the lift above the grasp
    #: turns tried about the vertical, rad (the oracle's first tier and fallback: +-80 deg)
    turns: tuple[float, ...] = (0.35, -0.35, 0.7, -0.7, 1.05, -1.05, 1.4, -1.4)
    #: a five-finger side grasp turned to an approach further clockwise (seen from above)
    #: of the radial from the robot's base than this is not taken, rad: the soft hand
    #: holds a bottle approached so tilted 8-20 deg after the lift and it topples when
    #: released. The oracle's side-wrap forced to one approach on 20 held-out bottles
    #: (seeds 0-19, instances 1001-1020): -80 deg 10/18 placed, -60 deg
    #: 10/20, -40 deg 20/20, -20 deg 20/20, 0 deg 19/20, +20 deg 18/18, +40 deg 20/20,
    #: +60 deg 20/20, +80 deg 15/16 (docs/predictor.md). The oracle plans within the
    #: same limit (``eyegrasp.hands.FIVE_FINGER.side_min_offset``).
    five_side_min_offset: float = hands.FIVE_FINGER.side_min_offset
    #: a grasp whose TCP is within ``avoid_distance`` (m) of a blocked grasp's and whose
    #: orientation is within ``avoid_angle`` (rad) of it is that grasp again: the
    #: smallest turn tried (20 deg) is not taken, the next (40 deg) is
    avoid_distance: float = 0.03
    avoid_angle: float = 0.44


@dataclass
class ClearanceResult:
    joints: np.ndarray  # the chosen grasp, finished
    raw: np.ndarray  # ... before ``finish`` (the turned network grasp)
    turn: float  # rad, about the vertical (0: the grasp as it came)
    hits: int  # neighbour points inside the open hand at the chosen grasp
    hits_before: int  # ... at the grasp as it came
    note: str


def check_avoid(avoid: np.ndarray) -> None:
    """Raises InvalidArgument unless ``avoid`` is (K, 4, 4) rigid transforms, K <= 8."""
    a = np.asarray(avoid, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or len(a) > 8:
        raise InvalidArgument(f"avoid must be at most 8 poses of shape (4, 4), got {a.shape}")
    for k, T in enumerate(a):
        if (not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1])
                or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
                or np.linalg.det(T[:3, :3]) < 0):
            raise InvalidArgument(f"avoid[{k}] is not a finite rigid transform")


def near_avoided(T: np.ndarray, avoid: np.ndarray | None,
                 cfg: ClearanceConfig = ClearanceConfig()) -> bool:
    """True when TCP pose ``T`` is within ``avoid_distance`` and ``avoid_angle`` (the
    angle of the rotation between them) of one of the ``avoid`` poses."""
    if avoid is None:
        return False
    for A in np.asarray(avoid, dtype=np.float64).reshape(-1, 4, 4):
        if np.linalg.norm(T[:3, 3] - A[:3, 3]) > cfg.avoid_distance:
            continue
        if angle_between(A[:3, :3], T[:3, :3]) <= cfg.avoid_angle:
            return True
    return False


def neighbour_points(obstacles: np.ndarray | None, cloud: np.ndarray, T_tcp: np.ndarray,
                     cfg: ClearanceConfig = ClearanceConfig()) -> np.ndarray:
    """The usable neighbour points (M, 3): finite, within ``near`` of the TCP, not within
    ``exclude`` of the target's ``cloud``, at most ``max_points``."""
    if obstacles is None or len(obstacles) == 0:
        return np.zeros((0, 3))
    from scipy.spatial import cKDTree

    o = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    o = o[np.all(np.isfinite(o), axis=1)]
    o = o[np.linalg.norm(o - T_tcp[:3, 3], axis=1) <= cfg.near]
    if len(o) > cfg.max_points:
        o = o[np.linspace(0, len(o) - 1, cfg.max_points).astype(int)]
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    c = c[np.all(np.isfinite(c), axis=1)]
    if len(o) and len(c):
        d, _ = cKDTree(c).query(o, distance_upper_bound=cfg.exclude)
        o = o[~np.isfinite(d)]
    return o


def approach_poses(T_grasp: np.ndarray, cfg: ClearanceConfig = ClearanceConfig()) -> np.ndarray:
    """TCP poses (K, 4, 4) the open hand passes: from the pre-grasp (``backoff`` back
    along the approach, TCP z; a side approach, within 60 deg of horizontal, also
    ``side_rise`` up) to the grasp, then up to the lift."""
    T_pre = T_grasp.copy()
    T_pre[:3, 3] -= cfg.backoff * T_grasp[:3, 2]
    if abs(float(T_grasp[2, 2])) < 0.5:
        T_pre[2, 3] += cfg.side_rise
    out = []
    for u in np.linspace(0.0, 1.0, cfg.steps):
        T = T_grasp.copy()
        T[:3, 3] = T_pre[:3, 3] + u * (T_grasp[:3, 3] - T_pre[:3, 3])
        out.append(T)
    for u in np.linspace(0.0, 1.0, cfg.lift_steps + 1)[1:]:
        T = T_grasp.copy()
        T[2, 3] += u * cfg.lift
        out.append(T)
    return np.array(out)


def hand_hits(T_tcps: np.ndarray, points: np.ndarray, hand: str, T_flange_tcp: np.ndarray,
              margin: float = 0.005) -> int:
    """How many of ``points`` (M, 3, base frame) lie inside the open hand (grown by
    ``margin``) at any of the TCP poses ``T_tcps`` (K, 4, 4)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(p):
        return 0
    shapes = hands.open_hand_shapes(hand)
    T_tcp_flange = np.linalg.inv(T_flange_tcp)
    hit = np.zeros(len(p), dtype=bool)
    for T in np.asarray(T_tcps).reshape(-1, 4, 4):
        T_f = T @ T_tcp_flange  # base <- flange
        local = (p - T_f[:3, 3]) @ T_f[:3, :3]
        hit |= hands.points_in_shapes(local, shapes, margin)
    return int(hit.sum())


def path_safe(q: np.ndarray, hand: str, T_flange_tcp: np.ndarray,
              limits: safety.SafetyLimits = safety.DEFAULT_LIMITS,
              cfg: ClearanceConfig = ClearanceConfig()) -> str:
    """"" when the pre-grasp and the top of the lift of grasp ``q`` have IK solutions
    near ``q`` that pass the arm's checks (:func:`eyegrasp.safety.check_joint_target`:
    limits, table, self-collision), else why not. A grasp turned towards the robot can
    be valid while its pre-grasp, backed off and risen, folds the upper arm into the
    table (a clearing round: "arm refused the pre-grasp ... link2_0 - table")."""
    T = kinematics.fk(q, T_flange_tcp)
    poses = approach_poses(T, cfg)
    for what, Tp in (("pre-grasp", poses[0]), ("lift", poses[-1])):
        try:
            qp = kinematics.ik_closest(Tp, q, T_flange_tcp)
        except InvalidArgument as exc:
            return f"{what} unreachable: {exc}"
        reasons = safety.check_joint_target(qp, T_flange_tool=T_flange_tcp, limits=limits, hand=hand)
        if reasons:
            return f"{what}: {'; '.join(reasons)}"
    return ""


def approach_offset(T_tcp: np.ndarray) -> float:
    """The signed angle (rad, counter-clockwise seen from above) from the radial through
    the TCP (from the robot's base outwards) to the grasp's horizontal approach."""
    return angle_xy(T_tcp[:2, 3], T_tcp[:2, 2])


def _turned(T: np.ndarray, pivot_xy: np.ndarray, angle: float) -> np.ndarray:
    R = rot_z(angle)
    out = T.copy()
    out[:3, :3] = R @ T[:3, :3]
    out[:2, 3] = pivot_xy + (R[:2, :2] @ (T[:2, 3] - pivot_xy))
    return out


def clear_grasp(q: np.ndarray, obstacles: np.ndarray | None, cloud: np.ndarray, hand: str,
                T_flange_tcp: np.ndarray, *, pivot_xy: np.ndarray | None = None,
                finish: Callable[[np.ndarray], np.ndarray] | None = None,
                accept: Callable[[np.ndarray], bool] | None = None,
                limits: safety.SafetyLimits = safety.DEFAULT_LIMITS,
                cfg: ClearanceConfig = ClearanceConfig(),
                avoid: np.ndarray | None = None) -> ClearanceResult:
    """The grasp ``q`` (joints, after ``finish``: the refinement) turned about the
    vertical through ``pivot_xy`` (None: the TCP's) so that the open hand meets the
    fewest ``obstacles`` points (:func:`neighbour_points`) on the way in and up; ``q``
    finished and unturned when it meets none, when there are none, or when no turn is
    better. ``finish`` maps a turned grasp's joints to the grasp to check (identity by
    default); ``accept`` (e.g. the predictor's validation) refuses a candidate, and so
    does :func:`path_safe` (its pre-grasp or lift unreachable or unsafe), with ``limits``.
    A candidate near one of ``avoid`` (:func:`near_avoided`) ranks after every one that
    is not; ``q`` near one is turned even with no neighbour points."""
    q = np.asarray(q, dtype=np.float64)
    finish = finish or (lambda x: x)
    q0 = finish(q)
    if q0.shape != (6,) or not np.all(np.isfinite(q0)):
        return ClearanceResult(q0, q, 0.0, 0, 0, "")
    T0 = kinematics.fk(q0, T_flange_tcp)
    pts = neighbour_points(obstacles, cloud, T0, cfg)
    avoided0 = near_avoided(T0, avoid, cfg)
    if not len(pts) and not avoided0:
        return ClearanceResult(q0, q, 0.0, 0, 0, "")
    hits0 = hand_hits(approach_poses(T0, cfg), pts, hand, T_flange_tcp, cfg.margin)
    if hits0 == 0 and not avoided0:
        return ClearanceResult(q0, q, 0.0, 0, 0, "clear of the neighbours")
    T_net = kinematics.fk(q, T_flange_tcp)
    pivot = T_net[:2, 3] if pivot_xy is None else np.asarray(pivot_xy, dtype=np.float64)[:2]
    best = ((avoided0, hits0), 0.0, q0, q)
    for turn in cfg.turns:
        try:
            qt = kinematics.ik_closest(_turned(T_net, pivot, turn), q, T_flange_tcp)
        except InvalidArgument:
            continue  # not reachable turned this far
        qf = finish(qt)
        if not np.all(np.isfinite(qf)):
            continue
        Tf = kinematics.fk(qf, T_flange_tcp)
        if (hand == "five_finger" and abs(float(Tf[2, 2])) < 0.5
                and approach_offset(Tf) < cfg.five_side_min_offset):
            continue  # see ClearanceConfig.five_side_min_offset
        h = hand_hits(approach_poses(Tf, cfg), pts, hand, T_flange_tcp, cfg.margin)
        cost = (near_avoided(Tf, avoid, cfg), h)
        if cost < best[0] and (accept is None or accept(qf)) and not path_safe(qf, hand, T_flange_tcp,
                                                                              limits, cfg):
            best = (cost, turn, qf, qt)
            if cost == (False, 0):
                break  # turns come smallest first
    (av, h), turn, qb, raw = best
    if turn == 0.0:
        why = ("the grasp blocked before; no turn away from it is valid" if avoided0 else
               f"{hits0} neighbour points in the open hand; no turn is clearer")
        return ClearanceResult(q0, q, 0.0, hits0, hits0, why)
    away = " away from the blocked grasp" if avoided0 and not av else ""
    return ClearanceResult(qb, raw, turn, h, hits0,
                           f"turned {np.degrees(turn):+.0f} deg about the object's axis{away}: "
                           f"{hits0} -> {h} neighbour points in the open hand")
