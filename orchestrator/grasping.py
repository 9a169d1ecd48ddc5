"""Grasp geometry: forward kinematics, pre-grasp and lift targets, grasp checks.

The pre-grasp is the grasp TCP backed off along the approach axis (the TCP z axis,
pointing out of the flange towards the object): ``T_base_pre = T_base_tcp @
Trans(0, 0, -backoff)``, solved with the closed-form UR5 IK, taking the solution
nearest the grasp joints so that the final MoveJ is a short, nearly straight move.
The lift target is the grasp TCP raised along the base z axis (the paper's success
criterion lifts the object >= 10 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eyegrasp import kinematics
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


def place_targets(grasp_q: np.ndarray, T_grasp: np.ndarray, T_flange_tcp: np.ndarray,
                  object_xy: np.ndarray, T_base_place: np.ndarray, table_height: float,
                  *, drop: float = 0.02, above: float = 0.13
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """Joints above and at the release pose that carry the object to the place area
    keeping the grasp (the sim oracle's rule): the grasp is rotated about the base z
    axis from the object's azimuth to the place centre's, so the object arrives in the
    pose it was picked in, ``drop`` above the table. None when unreachable."""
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
                 T_base_place: np.ndarray | None = None) -> tuple[GraspTargets | None, str]:
    """Checks a grasp and derives its pre-grasp and lift targets.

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
        T_pre = T_grasp.copy()
        T_pre[:3, 3] = T_grasp[:3, 3] - backoff * T_grasp[:3, 2]
        pre = ik_nearest(T_pre @ np.linalg.inv(T_flange_tcp), q)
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


# --- grasp sources ------------------------------------------------------------------

class PredictorSource:
    """Grasps from the predictor service (a trained network; ``model`` is the kind:
    "default" = the registry's default for (class, hand), "cnn", "min_pnet", "obb")."""

    def __init__(self, model: str = "default") -> None:
        self.model = model
        self.name = f"predictor:{model}"

    def propose(self, cell, cloud, object_class: str, hand: str,
                current: np.ndarray | None, *, timeout: float):
        return cell.predict(cloud, object_class, hand, self.model, current, timeout=timeout)


class OracleSource:
    """Grasps from the sim's scripted planner on ground truth (``SimService.PlanGrasp``):
    the label source for data collection and the upper bound in evaluations."""

    name = "oracle"
    model = "oracle"

    def propose(self, cell, cloud, object_class: str, hand: str,
                current: np.ndarray | None, *, timeout: float):
        return cell.plan_grasp(timeout=timeout)


def source_for(model: str) -> PredictorSource | OracleSource:
    return OracleSource() if model == "oracle" else PredictorSource(model)
