"""Grasp geometry: forward kinematics, pre-grasp and lift targets, grasp checks.

The pre-grasp is the grasp TCP backed off along the approach axis (the TCP z axis,
pointing out of the flange towards the object): ``T_base_pre = T_base_tcp @
Trans(0, 0, -backoff)``, solved with the closed-form UR5 IK, taking the solution
nearest the grasp joints so that the final MoveJ is a short, nearly straight move.
A side approach's pre-grasp is also raised (``side_rise``), so that the MoveJ there does
not sweep the open hand through a tall object. The lift target is the grasp TCP raised along the base z axis (the paper's success
criterion lifts the object >= 10 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eyegrasp import hands, kinematics
from eyegrasp.errors import InvalidArgument

JOINT_LIMIT = 2.0 * np.pi  # UR5: every joint +-360 deg


def fk_flange(q: np.ndarray) -> np.ndarray:
    """T_base_flange(q), DH base frame (UR5 DH parameters, ``eyegrasp.kinematics``)."""
    return kinematics.fk(np.asarray(q, dtype=np.float64))


def tcp_of(q: np.ndarray, T_flange_tcp: np.ndarray) -> np.ndarray:
    """T_base_tcp = T_base_flange(q) @ T_flange_tcp."""
    return fk_flange(q) @ T_flange_tcp


def ik_nearest(T_base_flange: np.ndarray, q_ref: np.ndarray) -> np.ndarray | None:
    """IK solution of ``T_base_flange`` nearest ``q_ref`` within the joint limits, or
    None when unreachable (``eyegrasp.kinematics.ik_closest``)."""
    try:
        return kinematics.ik_closest(T_base_flange, q_ref)
    except InvalidArgument:  # Unreachable subclasses it
        return None


@dataclass(frozen=True)
class GraspTargets:
    grasp: np.ndarray  # (6,)
    pregrasp: np.ndarray  # (6,)
    T_grasp: np.ndarray  # T_base_tcp at the grasp
    T_lift: np.ndarray  # T_base_tcp after the lift
    place_above: np.ndarray | None = None  # (6,) above the place area (None: cell pose)
    place: np.ndarray | None = None  # (6,) release pose


#: release height above the pick height, m: side grasps (tall objects, bottles) set the
#: object down with its bottom 5 mm above the table (from 2 cm it lands on an edge and
#: can topple); top-down grasps 2 cm (the closed fingers reach below the object)
PLACE_DROP_SIDE = 0.005
PLACE_DROP_TOP = 0.02


def is_side_approach(T_base_tcp: np.ndarray) -> bool:
    """The approach axis (TCP z) is within 60 deg of horizontal."""
    return abs(float(np.asarray(T_base_tcp)[2, 2])) < 0.5


def place_targets(grasp_q: np.ndarray, T_grasp: np.ndarray, T_flange_tcp: np.ndarray,
                  object_xy: np.ndarray, T_base_place: np.ndarray, table_height: float,
                  *, drop: float | None = None, above: float = 0.13
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """Joints above and at the release pose that carry the object to the place area
    keeping the grasp (the sim oracle's rule): the grasp is rotated about the base z
    axis from the object's azimuth to the place centre's, so the object arrives in the
    pose it was picked in, ``drop`` above the table (None: ``PLACE_DROP_SIDE`` for a
    side approach, ``PLACE_DROP_TOP`` otherwise). None when unreachable."""
    if drop is None:
        drop = PLACE_DROP_SIDE if is_side_approach(T_grasp) else PLACE_DROP_TOP
    az_o = float(np.arctan2(object_xy[1], object_xy[0]))
    pc = T_base_place[:3, 3]
    az_p = float(np.arctan2(pc[1], pc[0]))
    c, s = np.cos(az_p - az_o), np.sin(az_p - az_o)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    off = T_grasp[:3, 3] - np.array([object_xy[0], object_xy[1], table_height])
    T_place = np.eye(4)
    T_place[:3, :3] = Rz @ T_grasp[:3, :3]
    T_place[:3, 3] = np.array([pc[0], pc[1], table_height]) + Rz @ off
    T_place[2, 3] += drop
    T_above = T_place.copy()
    T_above[2, 3] += above
    inv_tool = np.linalg.inv(T_flange_tcp)
    q_above = ik_nearest(T_above @ inv_tool, grasp_q)
    if q_above is None:
        return None
    q_place = ik_nearest(T_place @ inv_tool, q_above)
    if q_place is None:
        return None
    return q_above, q_place


def plan_targets(grasp_q: np.ndarray, T_flange_tcp: np.ndarray, *, table_height: float,
                 backoff: float, lift: float, min_clearance: float,
                 pregrasp_q: np.ndarray | None = None,
                 workspace_min: np.ndarray | None = None,
                 workspace_max: np.ndarray | None = None,
                 place: tuple[np.ndarray, np.ndarray] | None = None,
                 object_xy: np.ndarray | None = None,
                 T_base_place: np.ndarray | None = None,
                 side_rise: float = 0.0) -> tuple[GraspTargets | None, str]:
    """Checks a grasp and derives its pre-grasp and lift targets.

    A side approach (approach axis within 60 deg of horizontal) has its pre-grasp also
    ``side_rise`` above the backed-off pose, as the sim oracle plans its own (6 cm
    there): the MoveJ to a pre-grasp level with a tall object's side sweeps the open
    hand through it.

    Returns (targets, "") or (None, reason). Checks: finite, within the joint limits,
    TCP at least ``min_clearance`` above the table, TCP inside the workspace box,
    pre-grasp reachable.
    """
    q = np.asarray(grasp_q, dtype=np.float64)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        return None, f"grasp joints must be 6 finite values, got {q.tolist()}"
    if np.any(np.abs(q) > JOINT_LIMIT):
        return None, f"grasp joints outside +-2pi: {np.round(q, 3).tolist()}"
    T_grasp = tcp_of(q, T_flange_tcp)
    z = float(T_grasp[2, 3])
    if z < table_height + min_clearance:
        return None, (f"grasp TCP {z - table_height:.3f} m above the table, below the "
                      f"clearance {min_clearance:.3f} m")
    p = T_grasp[:3, 3]
    if workspace_min is not None and workspace_max is not None:
        lo, hi = np.asarray(workspace_min), np.asarray(workspace_max)
        if np.any(p < lo - 1e-9) or np.any(p > hi + 1e-9):
            return None, (f"grasp TCP {np.round(p, 3).tolist()} outside the workspace "
                          f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()}")
    if pregrasp_q is None:
        T_base_pregrasp = T_grasp.copy()
        T_base_pregrasp[:3, 3] = T_grasp[:3, 3] - backoff * T_grasp[:3, 2]
        if abs(float(T_grasp[2, 2])) < 0.5:
            T_base_pregrasp[2, 3] += side_rise
        pre = ik_nearest(T_base_pregrasp @ np.linalg.inv(T_flange_tcp), q)
        if pre is None:
            return None, f"pre-grasp {backoff:.3f} m back along the approach is unreachable"
    else:
        pre = np.asarray(pregrasp_q, dtype=np.float64)
    T_lift = T_grasp.copy()
    T_lift[2, 3] += lift
    if place is None and object_xy is not None and T_base_place is not None:
        place = place_targets(q, T_grasp, T_flange_tcp, object_xy, T_base_place, table_height)
    above, at = place if place is not None else (None, None)
    return GraspTargets(grasp=q, pregrasp=pre, T_grasp=T_grasp, T_lift=T_lift,
                        place_above=above, place=at), ""


def grasp_margin(hand: str) -> float:
    """How far the grasp centre may lie outside the object's cloud bounds, m: half the
    two-finger maximum aperture (37 mm), the five-finger TCP stand-off from the palm
    (45 mm). The same rule as the predictor's validation, computed here again so that
    a grasp source that ignores its own validation still cannot move the arm there."""
    if hand == "two_finger":
        return hands.TWO_FINGER.aperture_max / 2.0
    return hands.FIVE_FINGER.tcp_standoff


def grasp_point_check(T_grasp: np.ndarray, cloud: np.ndarray, hand: str,
                      margin: float | None = None) -> str:
    """"" when the grasp centre (TCP position of ``T_grasp``) lies inside the cloud's
    axis-aligned bounds grown by ``margin`` (None: :func:`grasp_margin`), else why not."""
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        return "the object's cloud is empty"
    m = grasp_margin(hand) if margin is None else float(margin)
    p = np.asarray(T_grasp, dtype=np.float64)[:3, 3]
    lo, hi = c.min(axis=0) - m, c.max(axis=0) + m
    d = float(np.linalg.norm(np.maximum(lo - p, 0.0) + np.maximum(p - hi, 0.0)))
    if d > 0.0:
        return (f"grasp point {np.round(p, 3).tolist()} m is {d * 1000:.0f} mm outside the "
                f"object's cloud bounds + {m * 1000:.0f} mm")
    return ""


# --- grasp sources ------------------------------------------------------------------

class PredictorSource:
    """Grasps from the predictor service (a trained network; ``model`` is the kind:
    "default" = the registry's default for (class, hand), "cnn", "min_pnet", "obb")."""

    def __init__(self, model: str = "default") -> None:
        self.model = model
        self.name = f"predictor:{model}"

    def propose(self, cell, cloud, object_class: str, hand: str,
                current: np.ndarray | None, *, timeout: float, avoid: tuple[np.ndarray, ...] = ()):
        """``avoid``: TCP poses of grasps that were blocked (PredictRequest.avoid)."""
        return cell.predict(cloud, object_class, hand, self.model, current, timeout=timeout,
                            avoid=avoid)


class OracleSource:
    """Grasps from the sim's scripted planner on ground truth (``SimService.PlanGrasp``):
    the label source for data collection and the upper bound in evaluations."""

    name = "oracle"
    model = "oracle"

    def propose(self, cell, cloud, object_class: str, hand: str,
                current: np.ndarray | None, *, timeout: float, avoid: tuple[np.ndarray, ...] = ()):
        """``avoid`` is not used: the planner plans again on the scene as it is now."""
        return cell.plan_grasp(timeout=timeout)


class CentroidSource:
    """The baseline: the grasp centre (TCP) at the cloud's centroid, with the class's
    fixed approach and grip mode (no learning): two-finger ball and bowl top-down
    (the bowl as an inside grasp, gripping by opening, TCP lowered to 25 mm above the
    table so the closed fingers reach next to the floor), two-finger bottle from the
    side (approach radial from the robot base, jaws horizontal); five-finger palm
    down over balls and bowls, radial side approach on bottles. Yaw: the fingers or
    jaws point away from the robot, turned (``CENTROID_TURNS``) until the arm reaches
    the grasp and its pre-grasp. Joints: the closed-form IK solution nearest the
    current joints that passes the arm's safety checks. What the tables compare the
    networks with."""

    name = "centroid"
    model = "centroid"

    def propose(self, cell, cloud, object_class: str, hand: str,
                current: np.ndarray | None, *, timeout: float, avoid: tuple[np.ndarray, ...] = ()):
        """``avoid`` is not used: the baseline has one grasp per cloud and class."""
        from orchestrator.calls import DoneCall
        from orchestrator.cell import GraspProposal

        ref = current if current is not None else np.array(
            [0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
        q, T = None, np.eye(4)
        for turn in CENTROID_TURNS:  # the first that the arm can reach, with its pre-grasp
            T = centroid_grasp(np.asarray(cloud.xyz), object_class, hand, turn)
            q = safe_ik(T, hand, ref)
            T_base_pregrasp = T.copy()
            T_base_pregrasp[:3, 3] -= 0.10 * T[:3, 2]
            if q is not None and safe_ik(T_base_pregrasp, hand, q) is not None:
                break
            q = None
        if q is None:
            return DoneCall("centroid.Propose", GraspProposal(
                grasp=np.zeros(6), source="centroid", ok=False,
                reasons=("the centroid grasp is not reachable",), tcp=T))
        return DoneCall("centroid.Propose", GraspProposal(
            grasp=q, source=f"centroid:{object_class}", ok=True, tcp=T,
            grip_by_opening=bool(hand == "two_finger" and object_class == "bowl")))


def safe_ik(T_base_tcp: np.ndarray, hand: str, q_ref: np.ndarray) -> np.ndarray | None:
    """Of the closed-form IK solutions of the TCP pose, the one nearest ``q_ref`` that
    passes the arm's safety checks (``eyegrasp.safety.check_joint_target``: limits, the
    table, self-collision), each joint taken at its 2 pi equivalent nearest ``q_ref``;
    None when none does."""
    from eyegrasp import safety

    T_flange_tcp = hands.T_FLANGE_TCP[hand]
    best = None
    for q in kinematics.ik(T_base_tcp, T_flange_tcp):
        q = q + 2 * np.pi * np.round((q_ref - q) / (2 * np.pi))
        if np.any(np.abs(q) > JOINT_LIMIT) or safety.check_joint_target(q, T_flange_tool=T_flange_tcp,
                                                                        hand=hand):
            continue
        d = float(np.linalg.norm(q - q_ref))
        if best is None or d < best[0]:
            best = (d, q)
    return None if best is None else best[1]


def _frame(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    z = z / np.linalg.norm(z)
    x = x_hint - np.dot(x_hint, z) * z
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


#: turns (rad) of the baseline's approach tried in order: about the vertical for side
#: grasps, about the approach axis (the yaw) for top-down ones, as the oracle does
CENTROID_TURNS = (0.0, 0.35, -0.35, 0.7, -0.7, 1.05, -1.05, 1.57)


def centroid_grasp(cloud: np.ndarray, object_class: str, hand: str,
                   turn: float = 0.0) -> np.ndarray:
    """T_base_tcp of the centroid baseline (see :class:`CentroidSource`), its approach
    turned by ``turn`` rad (about the vertical axis)."""
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    radial = np.array([c[0], c[1], 0.0])
    radial /= max(float(np.linalg.norm(radial)), 1e-9)
    ct, st = np.cos(turn), np.sin(turn)
    radial = np.array([ct * radial[0] - st * radial[1], st * radial[0] + ct * radial[1], 0.0])
    down = np.array([0.0, 0.0, -1.0])
    p = c.copy()
    if object_class == "bottle":
        R = _frame(radial, down) if hand == "two_finger" else \
            _frame(radial, np.cross(np.array([0.0, 0.0, 1.0]), radial))
    else:
        R = _frame(down, radial)
        if hand == "two_finger" and object_class == "bowl":
            p[2] = 0.025  # closed fingers next to the bowl's floor (table at z = 0)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def source_for(model: str) -> PredictorSource | OracleSource | CentroidSource:
    if model == "oracle":
        return OracleSource()
    if model == "centroid":
        return CentroidSource()
    return PredictorSource(model)
