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
4. the predicted TCP (TCP-output models) above the table by ``table_margin`` m;
5. the cloud is usable (:func:`check_cloud`): not degenerate (its largest extent at
   least ``min_extent`` = 5 mm, at least ``min_distinct_points`` distinct points) and
   inside the model's training envelope (the range of cloud centroids and extents of
   its training clouds, stored in the checkpoint, widened by ``envelope_margin`` /
   ``extent_margin``): a cloud in the camera frame, or one shifted out of the
   workspace the data covered, is refused instead of answered with a guess;
6. the grasp is tied to the object (:func:`check_grasp_point`): the hand's grasp
   centre (the TCP at the predicted joints, ``FK(q) @ T_flange_tcp``: between the
   two-finger pads, in front of the five-finger palm) lies inside the cloud's
   axis-aligned bounds grown by a margin from the hand's geometry
   (:func:`grasp_margin`: half the two-finger maximum aperture, 37 mm; the
   five-finger TCP stand-off from the palm, 45 mm).

A refused prediction is not an error status: ``Predict`` answers OK with
``validation.ok = false`` and every reason (the joints are still reported, for
diagnosis). Error statuses are for requests that cannot be answered at all (bad
shapes, NaN, unknown class: INVALID_ARGUMENT; no model: FAILED_PRECONDITION).

The module never imports grpc; the servicer turns the result into ``Validation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eyegrasp import hands as _hands
from eyegrasp import kinematics, safety
from eyegrasp.hands import T_FLANGE_TCP

try:  # an independent closed-form UR5 IK (C++, ~0.14 ms vs ~1 ms for the numpy one)
    from ur_analytic_ik import ur5 as _ur5_ik
except ImportError:  # pragma: no cover - it is a dependency
    _ur5_ik = None


__all__ = ["T_FLANGE_TCP", "ValidationConfig", "ValidationResult", "check_cloud",
           "check_grasp_point", "check_jaw_width", "grasp_margin", "validate"]


@dataclass(frozen=True)
class ValidationConfig:
    table_z: float = 0.0  # table surface height in the base frame, m
    table_margin: float = 0.005  # TCP at least this far above the table, m
    link_margin: float = 0.005  # arm and tool capsules above the table, m (as eyegrasp.safety)
    fk_tol: float = 0.005  # FK(q) vs predicted TCP position, m
    fk_rot_tol: float = 0.05  # FK(q) vs predicted TCP orientation, rad
    min_extent: float = 0.005  # a cloud whose largest extent is below this is degenerate, m
    min_distinct_points: int = 32  # ... and one with fewer distinct points
    envelope_margin: float = 0.05  # centroid outside the training range by more: refused, m
    extent_margin: float = 0.03  # extent outside the training range by more: refused, m
    grasp_margin: float | None = None  # grasp centre vs cloud bounds, m (None: the hand's)
    jaw_margin: float = 0.002  # two-finger: object wider across the jaws than they open + this: refused, m

    def safety_limits(self) -> safety.SafetyLimits:
        """The arm's shared safety limits with this config's table and margins: what
        every joint target checked here (and every MoveJ target of the arm) gets."""
        return safety.SafetyLimits(table_z=self.table_z, tcp_margin=self.table_margin,
                                   link_margin=self.link_margin)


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


def grasp_margin(hand: str) -> float:
    """How far the hand's grasp centre may lie outside the object's cloud bounds, m,
    from the hand's geometry: a partial cloud (the camera sees one side) ends before
    the far side of the object, so a centred grasp can sit beyond the visible bounds
    by up to about the half-width the hand closes over. Two-finger: half the maximum
    aperture (pad to pad, jaws open) = 37 mm; five-finger: the TCP stand-off in front
    of the palm = 45 mm (the palm rests on the object's surface, the TCP is inside)."""
    if hand == "two_finger":
        return float(_hands.TWO_FINGER.aperture_max / 2.0)
    if hand == "five_finger":
        return float(_hands.FIVE_FINGER.tcp_standoff)
    raise ValueError(f"unknown hand {hand!r}")


def check_cloud(cloud: np.ndarray, envelope: dict | None,
                config: ValidationConfig = ValidationConfig()) -> list[str]:
    """Reasons to refuse a prediction from ``cloud`` (N, 3), base frame: degenerate,
    or outside the training ``envelope`` (training.cloud_envelope; None/{} = unknown,
    only the degeneracy checks run)."""
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    reasons: list[str] = []
    ext = c.max(axis=0) - c.min(axis=0)
    if float(ext.max()) < config.min_extent:
        reasons.append(f"cloud is degenerate: its largest extent is {ext.max() * 1000:.1f} mm "
                       f"(< {config.min_extent * 1000:.1f} mm)")
    distinct = len(np.unique(c, axis=0))
    if distinct < config.min_distinct_points:
        reasons.append(f"cloud is degenerate: {distinct} distinct points of {len(c)} "
                       f"(< {config.min_distinct_points})")
    if not envelope:
        return reasons
    cen = c.mean(axis=0)
    lo = np.asarray(envelope["centroid_min"]) - config.envelope_margin
    hi = np.asarray(envelope["centroid_max"]) + config.envelope_margin
    if np.any(cen < lo) or np.any(cen > hi):
        reasons.append(
            f"cloud centroid {np.round(cen, 3).tolist()} m is outside the model's training "
            f"envelope {np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()} (training range "
            f"+- {config.envelope_margin * 1000:.0f} mm): wrong frame or camera pose, or a "
            "workspace the data did not cover")
    elo = np.asarray(envelope["extent_min"]) - config.extent_margin
    ehi = np.asarray(envelope["extent_max"]) + config.extent_margin
    if np.any(ext < elo) or np.any(ext > ehi):
        reasons.append(
            f"cloud extent {np.round(ext, 3).tolist()} m is outside the model's training "
            f"range {np.round(np.maximum(elo, 0), 3).tolist()}..{np.round(ehi, 3).tolist()} "
            f"(+- {config.extent_margin * 1000:.0f} mm): not an object like the training ones")
    return reasons


def check_grasp_point(grasp_centre: np.ndarray, cloud: np.ndarray, hand: str,
                      config: ValidationConfig = ValidationConfig()) -> list[str]:
    """A reason when the grasp centre (TCP position, base frame) lies outside the
    cloud's axis-aligned bounds grown by the hand's margin (:func:`grasp_margin`)."""
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(grasp_centre, dtype=np.float64).reshape(3)
    m = config.grasp_margin if config.grasp_margin is not None else grasp_margin(hand)
    lo, hi = c.min(axis=0) - m, c.max(axis=0) + m
    out = np.maximum(lo - p, 0.0) + np.maximum(p - hi, 0.0)
    d = float(np.linalg.norm(out))
    if d > 0.0:
        return [f"grasp point {np.round(p, 3).tolist()} m is {d * 1000:.0f} mm outside the "
                f"object's cloud bounds + {m * 1000:.0f} mm "
                f"({np.round(c.min(axis=0), 3).tolist()}..{np.round(c.max(axis=0), 3).tolist()})"]
    return []


#: The jaw-width check is for top-down grasps (approach within this of straight down),
#: where the fingers descend around the object. A side grasp (a bottle's) reaches in
#: along the table, where a touching neighbour's points in the detection's cloud put
#: the cloud "wide" although the jaws fit the bottle (a clearing round: a bottle the
#: check refused at 85 mm had been placed without it).
JAW_CHECK_MAX_DOWN_DEG = 30.0


def check_jaw_width(T_tcp: np.ndarray, cloud: np.ndarray,
                    config: ValidationConfig = ValidationConfig()) -> list[str]:
    """A reason when the two-finger jaws, open, cannot close around the object: the
    cloud's extent along the closing axis (the TCP's y), over the points between the
    fingers (along the approach, TCP z, from the fingertips back to the jaw guide,
    ``finger_length``; within half the pad width plus 5 mm along TCP x: for a top-down
    grasp that includes the object's top face, which the wrist camera sees whole),
    exceeds the jaws' maximum opening (eyegrasp.hands ``TwoFingerSpec.aperture_max``,
    74 mm) by more than ``config.jaw_margin``. Such a grasp drives the jaws into the
    object ("grasp pose not reached: blocked"). A one-sided cloud can only understate
    the width, so this refuses nothing a wider view would allow. Not for a grip by
    opening (the inside grasp of a bowl), nor for a side grasp (:data:`JAW_CHECK_MAX_DOWN_DEG`)."""
    s = _hands.TWO_FINGER
    if -T_tcp[2, 2] < np.cos(np.radians(JAW_CHECK_MAX_DOWN_DEG)):
        return []  # a side grasp: see JAW_CHECK_MAX_DOWN_DEG
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    d = (c - T_tcp[:3, 3]) @ T_tcp[:3, :3]  # points in the TCP frame
    tips = s.pad_length / 2  # the TCP is the pads' centre; z points out of the fingertips
    between = ((d[:, 2] <= tips) & (d[:, 2] >= tips - s.finger_length)
               & (np.abs(d[:, 0]) <= s.pad_width / 2 + 0.005))
    if np.count_nonzero(between) < 10:
        return []
    width = float(d[between, 1].max() - d[between, 1].min())
    if width > s.aperture_max + config.jaw_margin:
        return [f"the object is {width * 1000:.0f} mm across the jaws between the fingers, which "
                f"open to {s.aperture_max * 1000:.0f} mm: the jaws would close on it"]
    return []


def validate(
    joints: np.ndarray,
    tcp: np.ndarray | None,
    hand: str,
    config: ValidationConfig = ValidationConfig(),
    *,
    cloud: np.ndarray | None = None,
    envelope: dict | None = None,
    grip_by_opening: bool = False,
) -> ValidationResult:
    """Validate a grasp ``joints`` (6,) and optionally the predicted TCP ``T_base_tcp``.

    When ``tcp`` is None (a joint-output model) the TCP is ``FK(q) @ T_flange_tcp``
    and the FK/IK check verifies that IK of that TCP returns ``q`` among its solutions.
    A two-finger grasp that grips by closing (``grip_by_opening`` False) must fit
    between the open jaws (:func:`check_jaw_width`).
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
    T_flange_tcp = T_FLANGE_TCP[hand]

    frames = kinematics.fk_all(q)
    T_fk = frames[6] @ T_flange_tcp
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
    sols = _ik_flange(T_target @ np.linalg.inv(T_flange_tcp))
    if len(sols) == 0:
        reasons.append("the grasp TCP is not reachable: IK has no solution within the joint limits")
    elif tcp is None:
        d = np.abs(kinematics.wrap_to_pi(sols - q)).max(axis=1).min()
        if d > 1e-5:
            reasons.append(f"IK of FK(q) does not return q (closest solution {d:.2e} rad away)")

    height = float(T_fk[2, 3] - config.table_z)
    if tcp is not None:
        height = min(height, float(tcp[2, 3] - config.table_z))
    # the shared safety checks: the same ones every MoveJ target of the arm gets
    reasons = safety.check_joint_target(q, T_flange_tool=T_flange_tcp, limits=config.safety_limits(),
                                        hand=hand) + reasons
    if tcp is not None and height < config.table_margin:
        reasons.append(
            f"predicted TCP is {height * 1000:.1f} mm above the table; at least "
            f"{config.table_margin * 1000:.1f} mm is required"
        )
    if cloud is not None:
        reasons += check_cloud(cloud, envelope, config)
        reasons += check_grasp_point(T_target[:3, 3], cloud, hand, config)
        if hand == "two_finger" and not grip_by_opening:
            reasons += check_jaw_width(T_target, cloud, config)
    return ValidationResult(not reasons, reasons, fk_err, height)
