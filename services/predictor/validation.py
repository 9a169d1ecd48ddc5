"""Validation of every prediction before anyone can act on it (DESIGN.md, pick step 3).

Checks, each adding a human-readable reason when it fails:

1. finite: all joint angles (and the TCP pose) are finite numbers;
2. joint limits, workspace, TCP table clearance and capsule collisions (arm and hand
   vs the table, arm vs itself): :func:`eyegrasp.safety.check_joint_target`, the same
   checks the arm service applies to every MoveJ target;
3. FK/IK consistency: the TCP of ``FK(q) @ T_flange_tcp`` agrees with the predicted TCP
   (position within ``fk_tol`` m, orientation within ``fk_rot_tol`` rad), the IK of
   that TCP has a solution (reachable) and, for joint predictions, one IK solution
   is ``q`` itself (IK from ``ur_analytic_ik``, FK from :mod:`eyegrasp.kinematics`);
4. the predicted TCP (TCP-output models) above the table by ``table_margin`` m.

Without :mod:`eyegrasp.safety` (or with ``use_shared_safety=False``) a local fallback
checks joint limits, TCP height and link-frame clearance above the table.

The module never imports grpc; the servicer turns the result into ``Validation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eyegrasp import kinematics
from eyegrasp.hands import T_FLANGE_TCP

try:  # an independent closed-form UR5 IK (C++, ~0.14 ms vs ~1 ms for the numpy one)
    from ur_analytic_ik import ur5 as _ur5_ik
except ImportError:  # pragma: no cover - it is a dependency
    _ur5_ik = None

try:  # the arm engineer's shared safety checks (the same ones every MoveJ target gets)
    from eyegrasp import safety as _safety
except ImportError:  # pragma: no cover - depends on what has landed
    _safety = None  # type: ignore[assignment]

__all__ = ["T_FLANGE_TCP", "ValidationConfig", "ValidationResult", "validate"]


@dataclass(frozen=True)
class ValidationConfig:
    table_z: float = 0.0  # table surface height in the base frame, m
    table_margin: float = 0.005  # TCP at least this far above the table, m
    link_margin: float = 0.005  # arm and tool capsules above the table, m (as eyegrasp.safety)
    fk_tol: float = 0.005  # FK(q) vs predicted TCP position, m
    fk_rot_tol: float = 0.05  # FK(q) vs predicted TCP orientation, rad
    use_shared_safety: bool = True


@dataclass
class ValidationResult:
    ok: bool
    reasons: list[str] = field(default_factory=list)
    fk_tcp_error: float = 0.0
    tcp_height: float = float("nan")


def _rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def _ik_flange(T_base_flange: np.ndarray) -> np.ndarray:
    """Closed-form IK solutions (k, 6) of a flange pose, verified by our FK to 1e-6.

    Uses ``ur_analytic_ik`` (an implementation independent of
    :mod:`eyegrasp.kinematics`, so FK/IK consistency checks two codes against each
    other) and falls back to :func:`eyegrasp.kinematics.ik`."""
    if _ur5_ik is None:
        return kinematics.ik(T_base_flange)
    sols = np.array(_ur5_ik.inverse_kinematics(np.ascontiguousarray(T_base_flange))).reshape(-1, 6)
    sols = sols[np.all(np.isfinite(sols), axis=1)]
    if len(sols) == 0:
        return sols
    err = np.abs(kinematics.fk(sols) - T_base_flange).max(axis=(1, 2))
    return sols[err < 1e-6]


def _own_checks(q: np.ndarray, frames: np.ndarray, height: float, config: ValidationConfig) -> list[str]:
    """Joint limits, TCP height and link-frame table clearance (used only when
    :mod:`eyegrasp.safety` is unavailable or disabled)."""
    reasons: list[str] = []
    lo, hi = kinematics.JOINT_LOWER, kinematics.JOINT_UPPER
    for i in np.flatnonzero((q < lo) | (q > hi)):
        reasons.append(f"joint {i + 1} = {q[i]:.4f} rad is outside the UR5 limits [{lo[i]:.4f}, {hi[i]:.4f}]")
    if height < config.table_margin:
        reasons.append(
            f"TCP is {height * 1000:.1f} mm above the table; at least "
            f"{config.table_margin * 1000:.1f} mm is required"
        )
    names = ("shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3", "flange")
    for i in range(2, 7):
        z = float(frames[i, 2, 3] - config.table_z)
        if z < config.link_margin:
            reasons.append(
                f"{names[i - 1]} frame is {z * 1000:.1f} mm above the table "
                f"(< {config.link_margin * 1000:.1f} mm): the arm would hit the table"
            )
    return reasons


def validate(
    joints: np.ndarray,
    tcp: np.ndarray | None,
    hand: str,
    config: ValidationConfig = ValidationConfig(),
) -> ValidationResult:
    """Validate a grasp ``joints`` (6,) and optionally the predicted TCP ``T_base_tcp``.

    When ``tcp`` is None (a joint-output model) the TCP is ``FK(q) @ T_flange_tcp``
    and the FK/IK check verifies that IK of that TCP returns ``q`` among its solutions.
    """
    reasons: list[str] = []
    q = np.asarray(joints, dtype=np.float64)
    if q.shape != (6,):
        return ValidationResult(False, [f"joints must have 6 values, got shape {q.shape}"])
    if not np.all(np.isfinite(q)):
        return ValidationResult(False, ["joints are not finite (NaN or inf in the prediction)"])
    if tcp is not None and not np.all(np.isfinite(tcp)):
        return ValidationResult(False, ["predicted TCP pose is not finite"])
    if hand not in T_FLANGE_TCP:
        return ValidationResult(False, [f"unknown hand {hand!r}"])
    T_ft = T_FLANGE_TCP[hand]

    frames = kinematics.fk_all(q)
    T_fk = frames[6] @ T_ft
    fk_err = 0.0
    if tcp is not None:
        fk_err = float(np.linalg.norm(T_fk[:3, 3] - tcp[:3, 3]))
        rot_err = _rot_angle(T_fk[:3, :3], tcp[:3, :3])
        if fk_err > config.fk_tol:
            reasons.append(
                f"FK of the joints puts the TCP {fk_err * 1000:.1f} mm from the predicted TCP "
                f"(tolerance {config.fk_tol * 1000:.1f} mm)"
            )
        if rot_err > config.fk_rot_tol:
            reasons.append(
                f"FK of the joints turns the TCP {np.degrees(rot_err):.2f} deg from the predicted "
                f"TCP orientation (tolerance {np.degrees(config.fk_rot_tol):.2f} deg)"
            )
    T_target = T_fk if tcp is None else tcp
    sols = _ik_flange(T_target @ np.linalg.inv(T_ft))
    if len(sols) == 0:
        reasons.append("the grasp TCP is not reachable: IK has no solution within the joint limits")
    elif tcp is None:
        d = np.abs(kinematics.wrap_to_pi(sols - q)).max(axis=1).min()
        if d > 1e-5:
            reasons.append(f"IK of FK(q) does not return q (closest solution {d:.2e} rad away)")

    height = float(T_fk[2, 3] - config.table_z)
    if tcp is not None:
        height = min(height, float(tcp[2, 3] - config.table_z))
    if config.use_shared_safety and _safety is not None:
        limits = _safety.SafetyLimits(
            table_z=config.table_z, tcp_margin=config.table_margin, link_margin=config.link_margin
        )
        reasons = _safety.check_joint_target(q, T_flange_tool=T_ft, limits=limits, hand=hand) + reasons
        if tcp is not None and height < config.table_margin:
            reasons.append(
                f"predicted TCP is {height * 1000:.1f} mm above the table; at least "
                f"{config.table_margin * 1000:.1f} mm is required"
            )
    else:
        reasons = _own_checks(q, frames, height, config) + reasons
    return ValidationResult(not reasons, reasons, fk_err, height)
