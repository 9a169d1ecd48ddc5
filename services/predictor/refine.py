"""Rim refinement of a predicted inside grasp (the two-finger bowl grasp).

The two-finger gripper holds a bowl from the inside (services/sim/oracle.py): closed
fingers lowered next to the floor, then opened against the inner wall. The fingers'
outer faces are 33 mm from the TCP, the bowls' floors 36-42 mm in radius
(services/sim/instances.py), so the grasp tolerates about 4 mm of lateral error before
a finger lands on the wall's foot. The networks predict it to 8 mm (mean absolute
lateral error on the held-out instances, docs/results.md "Table 3"), while the height
is within 1.5 mm. The bowl's rim, the top of its cloud, is a circle whose centre is the
bowl's axis: a least-squares circle fit (Kasa's algebraic fit: x^2 + y^2 = 2ax + 2by +
c, centre (a, b), radius sqrt(c + a^2 + b^2)) to the points of the cloud's top band
finds that axis to 1-3 mm on the same clouds. :func:`refine_inside_grasp` moves the
predicted TCP onto it, keeping the network's height and orientation, and solves the
joints with the closed-form IK nearest the network's (eyegrasp.kinematics.ik_closest).

It uses the cloud only (what perception measured), never the simulator. It refuses to
move the grasp (returns the network's) when the fit is not a bowl's rim: too few
points, a radius outside ``radius_range``, a centre further than ``max_shift`` from the
prediction, a residual above ``max_rms``, or no IK solution; the reason is returned.
The predictor applies it to joint predictions whose grip mode is "by opening"
(PredictorOptions.refine_inside; off: the paper's plain regression).

:func:`refine_side_grasp` does the same for the side grasp of a bottle (option
``refine_side``, on by default). The oracle's two-finger label puts the TCP on the
bottle's axis (0.1 mm from the axis fitted below, held-out instances), its five-finger
label with the palm face 3 mm off the surface; the networks are 8-15 mm from those
points, and a pad that meets the bottle off its axis pushes it over. The axis is the
centre of the circle fitted to the cloud's points within ``band`` of the TCP's height
(a cylinder's cross-section; the half the camera sees is enough): the geometric
least-squares circle, started from Kasa's, which shrinks a circle seen on a short arc;
an arc under ``min_arc_deg`` is refused. The two-finger TCP (between the pads) is moved
onto the axis; the five-finger TCP to where the oracle puts it, ``standoff`` in front of
the palm face: ``axis - a (r + 3 mm - standoff)``, ``a`` the horizontal approach. Height
and orientation are kept; the same refusals as the rim's (radius, residual, shift, IK)
and an approach more than 60 deg from horizontal (not a side grasp).

:func:`refine_rim_grasp` does it for the five-finger rim grasp of a bowl (option
``refine_rim``, on by default): the TCP moved to ``tcp_inside`` inside the rim circle
fitted to the cloud's top band (geometric fit, an arc of at least ``min_arc_deg``),
along the fingers' horizontal direction, which is where the oracle puts it
(``eyegrasp.hands.FiveFingerSpec.rim_inset``: far enough in that a narrow tall bowl is
held upright, not hanging from its rim).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eyegrasp import kinematics
from eyegrasp.errors import InvalidArgument
from eyegrasp.transforms import angle_xy, rot_z


@dataclass(frozen=True)
class RimConfig:
    band: float = 0.006  # the top band of the cloud: points within this of its highest, m
    search_radius: float = 0.10  # only points within this (xy) of the predicted TCP, m
    min_points: int = 20
    radius_range: tuple[float, float] = (0.04, 0.11)  # a bowl's rim radius, m
    max_shift: float = 0.025  # the refined TCP at most this far (xy) from the prediction, m
    max_rms: float = 0.004  # circle-fit residual, m
    geometric: bool = False  # the geometric least-squares circle instead of Kasa's
    min_arc_deg: float = 0.0  # the rim points must span at least this arc (0: no check)


@dataclass(frozen=True)
class RimFit:
    centre: np.ndarray  # (2,) xy, m
    radius: float
    rms: float
    n: int


def fit_circle(xy: np.ndarray) -> RimFit:
    """Kasa's algebraic least-squares circle through the points ``xy`` (N, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
        raise InvalidArgument(f"a circle needs at least 3 points (N, 2), got {xy.shape}")
    m = xy.mean(axis=0)  # centred for conditioning
    p = xy - m
    A = np.column_stack([2 * p, np.ones(len(p))])
    sol, *_ = np.linalg.lstsq(A, (p * p).sum(axis=1), rcond=None)
    a, b, c = sol
    r2 = c + a * a + b * b
    if not np.isfinite(r2) or r2 <= 0:
        raise InvalidArgument("the points do not lie on a circle")
    r = float(np.sqrt(r2))
    centre = np.array([a, b]) + m
    rms = float(np.sqrt(np.mean((np.linalg.norm(xy - centre, axis=1) - r) ** 2)))
    return RimFit(centre, r, rms, len(xy))


def rim_fit(cloud: np.ndarray, near_xy: np.ndarray, cfg: RimConfig = RimConfig()) -> RimFit:
    """The rim circle of the bowl near ``near_xy`` in ``cloud`` (N, 3, base frame).
    Raises InvalidArgument when the points there are not a bowl's rim."""
    c = np.asarray(cloud, dtype=np.float64)
    c = c[np.all(np.isfinite(c), axis=1)]
    c = c[np.linalg.norm(c[:, :2] - np.asarray(near_xy)[:2], axis=1) <= cfg.search_radius]
    if len(c) < cfg.min_points:
        raise InvalidArgument(f"{len(c)} cloud points near the grasp, at least {cfg.min_points} needed")
    top = c[c[:, 2] >= c[:, 2].max() - cfg.band]
    if len(top) < cfg.min_points:
        raise InvalidArgument(f"{len(top)} points on the rim band, at least {cfg.min_points} needed")
    fit = fit_circle_geometric(top[:, :2]) if cfg.geometric else fit_circle(top[:, :2])
    lo, hi = cfg.radius_range
    if not lo <= fit.radius <= hi:
        raise InvalidArgument(f"rim radius {1000 * fit.radius:.0f} mm outside {1000 * lo:.0f}-{1000 * hi:.0f} mm")
    if fit.rms > cfg.max_rms:
        raise InvalidArgument(f"rim fit residual {1000 * fit.rms:.1f} mm > {1000 * cfg.max_rms:.1f} mm")
    if cfg.min_arc_deg:
        span = arc_span_deg(top[:, :2], fit.centre)
        if span < cfg.min_arc_deg:
            raise InvalidArgument(f"the rim points cover {span:.0f} deg (< {cfg.min_arc_deg:.0f})")
    return fit


def refine_inside_grasp(q: np.ndarray, cloud: np.ndarray, T_flange_tcp: np.ndarray,
                        cfg: RimConfig = RimConfig()) -> tuple[np.ndarray, float | None, str]:
    """(joints, shift in m or None, why): the inside grasp ``q`` moved onto the rim's
    centre, or ``q`` unchanged with the reason the rim was not used."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        return q, None, "no finite prediction to refine"
    T = kinematics.fk(q, T_flange_tcp)
    try:
        fit = rim_fit(cloud, T[:2, 3], cfg)
    except InvalidArgument as exc:
        return q, None, f"rim not used: {exc}"
    return _move_tcp_xy(q, T, fit.centre, T_flange_tcp, cfg.max_shift, "rim", "its centre is",
                        f"onto the rim centre (radius {1000 * fit.radius:.0f} mm)")


def _move_tcp_xy(q: np.ndarray, T: np.ndarray, target_xy: np.ndarray, T_flange_tcp: np.ndarray,
                 max_shift: float, what: str, far: str, onto: str
                 ) -> tuple[np.ndarray, float | None, str]:
    """The refinements' last step: ``q`` (TCP pose ``T``) with the TCP moved to
    ``target_xy``, height and orientation kept, joints by the IK nearest ``q``; ``q``
    unchanged when the move is longer than ``max_shift`` or has no IK solution."""
    shift = float(np.linalg.norm(target_xy - T[:2, 3]))
    if shift > max_shift:
        return q, None, (f"{what} not used: {far} {1000 * shift:.0f} mm from the prediction "
                         f"(> {1000 * max_shift:.0f})")
    T_new = T.copy()
    T_new[:2, 3] = target_xy
    try:
        q_new = kinematics.ik_closest(T_new, q, T_flange_tcp)
    except InvalidArgument as exc:
        return q, None, f"{what} not used: {exc}"
    return q_new, shift, f"moved {1000 * shift:.1f} mm {onto}"


@dataclass(frozen=True)
class AxisConfig:
    band: float = 0.015  # points within this of the TCP's height, m
    search_radius: float = 0.08  # only points within this (xy) of the predicted TCP, m
    min_points: int = 30
    radius_range: tuple[float, float] = (0.015, 0.06)  # a bottle's radius, m
    max_shift: float = 0.025  # the refined TCP at most this far (xy) from the prediction, m
    max_rms: float = 0.003  # circle-fit residual, m
    min_arc_deg: float = 80.0  # the fitted points must span at least this arc of the circle
    max_tilt_deg: float = 60.0  # the approach at most this far from horizontal
    clearance: float = 0.003  # five-finger: the palm face this far off the surface, m


def arc_span_deg(xy: np.ndarray, centre: np.ndarray) -> float:
    """The arc (deg) of the circle about ``centre`` that the points ``xy`` cover: 360
    minus the largest angular gap between them."""
    a = np.sort(np.arctan2(xy[:, 1] - centre[1], xy[:, 0] - centre[0]))
    gaps = np.diff(np.r_[a, a[0] + 2 * np.pi])
    return float(np.degrees(2 * np.pi - gaps.max()))


def fit_circle_geometric(xy: np.ndarray) -> RimFit:
    """The geometric least-squares circle (minimises the points' distances to it; Gauss-
    Newton from Kasa's fit, scipy.optimize.least_squares). Kasa's algebraic fit is biased
    towards a smaller circle on a short arc; this one is not (to first order)."""
    from scipy.optimize import least_squares

    xy = np.asarray(xy, dtype=np.float64)
    k = fit_circle(xy)
    m = xy.mean(axis=0)
    p = xy - m

    def resid(v: np.ndarray) -> np.ndarray:
        return np.hypot(p[:, 0] - v[0], p[:, 1] - v[1]) - v[2]

    sol = least_squares(resid, np.r_[k.centre - m, k.radius], method="lm")
    centre, r = sol.x[:2] + m, float(abs(sol.x[2]))
    rms = float(np.sqrt(np.mean((np.linalg.norm(xy - centre, axis=1) - r) ** 2)))
    return RimFit(centre, r, rms, len(xy))


def axis_fit(cloud: np.ndarray, tcp: np.ndarray, cfg: AxisConfig = AxisConfig()) -> RimFit:
    """The cross-section circle of the upright cylinder (a bottle) at the height of
    ``tcp`` (3,) in ``cloud`` (N, 3, base frame). Raises InvalidArgument when the points
    there are not a cylinder of a bottle's radius."""
    c = np.asarray(cloud, dtype=np.float64)
    c = c[np.all(np.isfinite(c), axis=1)]
    t = np.asarray(tcp, dtype=np.float64)
    near = c[(np.abs(c[:, 2] - t[2]) <= cfg.band)
             & (np.linalg.norm(c[:, :2] - t[:2], axis=1) <= cfg.search_radius)]
    if len(near) < cfg.min_points:
        raise InvalidArgument(f"{len(near)} cloud points at the grasp height, at least "
                              f"{cfg.min_points} needed")
    fit = fit_circle_geometric(near[:, :2])
    lo, hi = cfg.radius_range
    if not lo <= fit.radius <= hi:
        raise InvalidArgument(f"axis radius {1000 * fit.radius:.0f} mm outside "
                              f"{1000 * lo:.0f}-{1000 * hi:.0f} mm")
    if fit.rms > cfg.max_rms:
        raise InvalidArgument(f"axis fit residual {1000 * fit.rms:.1f} mm > {1000 * cfg.max_rms:.1f} mm")
    span = arc_span_deg(near[:, :2], fit.centre)
    if span < cfg.min_arc_deg:
        raise InvalidArgument(f"the points cover {span:.0f} deg of the circle (< {cfg.min_arc_deg:.0f})")
    return fit


def refine_side_grasp(q: np.ndarray, cloud: np.ndarray, T_flange_tcp: np.ndarray,
                      standoff: float | None = None, cfg: AxisConfig = AxisConfig()
                      ) -> tuple[np.ndarray, float | None, str]:
    """(joints, shift in m or None, why): the side grasp ``q`` of a bottle moved onto
    the axis fitted at its height (``standoff`` None: the two-finger TCP, between the
    pads) or, for a hand whose TCP is ``standoff`` in front of its palm face (the
    five-finger hand), to the TCP with the palm ``cfg.clearance`` off the surface; or
    ``q`` unchanged with the reason it was not."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        return q, None, "no finite prediction to refine"
    T = kinematics.fk(q, T_flange_tcp)
    a = T[:3, 2]  # the approach (TCP z)
    tilt = float(np.degrees(np.arcsin(min(1.0, abs(a[2])))))
    if tilt > cfg.max_tilt_deg:
        return q, None, f"axis not used: the approach is {tilt:.0f} deg from horizontal (not a side grasp)"
    try:
        fit = axis_fit(cloud, T[:3, 3], cfg)
    except InvalidArgument as exc:
        return q, None, f"axis not used: {exc}"
    target = fit.centre
    if standoff is not None:
        a_xy = a[:2] / np.linalg.norm(a[:2])
        target = fit.centre - a_xy * (fit.radius + cfg.clearance - standoff)
    where = "onto the axis" if standoff is None else "to the palm's stand-off from the axis"
    return _move_tcp_xy(q, T, target, T_flange_tcp, cfg.max_shift, "axis", "it is",
                        f"{where} (radius {1000 * fit.radius:.0f} mm)")


def _top_down_pose(q: np.ndarray, T_flange_tcp: np.ndarray, max_deg: float, what: str
                   ) -> tuple[np.ndarray | None, str]:
    """(TCP pose of ``q``, "") for a finite ``q`` whose approach (TCP z) is within
    ``max_deg`` of straight down; else (None, why ``what`` is not used)."""
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        return None, "no finite prediction to refine"
    T = kinematics.fk(q, T_flange_tcp)
    off = float(np.degrees(np.arccos(np.clip(-T[2, 2], -1.0, 1.0))))
    if off > max_deg:
        return None, f"{what} not used: the approach is {off:.0f} deg from straight down"
    return T, ""


@dataclass(frozen=True)
class RimGraspConfig(RimConfig):
    """:class:`RimConfig` for the five-finger rim grasp: the whole visible rim around a
    TCP that sits near the rim, not at the centre."""

    search_radius: float = 0.16  # only points within this (xy) of the predicted TCP, m
    # the refined TCP at most this far (xy) from the prediction, m: the other refinements'
    # 25 mm plus the rim inset the network's labels did not have (eyegrasp/hands.py)
    max_shift: float = 0.037
    geometric: bool = True  # the arc seen around a TCP near the rim is partial
    min_arc_deg: float = 90.0
    max_tilt_deg: float = 30.0  # the approach at most this far from straight down


def refine_rim_grasp(q: np.ndarray, cloud: np.ndarray, T_flange_tcp: np.ndarray,
                     tcp_inside: float, cfg: RimGraspConfig = RimGraspConfig()
                     ) -> tuple[np.ndarray, float | None, str]:
    """(joints, shift in m or None, why): the five-finger rim grasp of a bowl ``q`` (palm
    down across the rim, fingers along TCP x pointing away from the bowl) moved to where
    the oracle puts it: the TCP ``tcp_inside`` inside the rim circle fitted to the cloud's
    top band (the geometric least-squares circle), along the fingers' horizontal
    direction ``d``: ``centre + d (r - tcp_inside)``; height and orientation kept. Or
    ``q`` unchanged with the reason it was not (a steep approach, too few rim points, a
    short arc, radius, residual, shift, IK)."""
    q = np.asarray(q, dtype=np.float64)
    T, why = _top_down_pose(q, T_flange_tcp, cfg.max_tilt_deg, "rim")
    if T is None:
        return q, None, why
    d = T[:2, 0]
    if np.linalg.norm(d) < 1e-6:
        return q, None, "rim not used: the fingers point straight down"
    d = d / np.linalg.norm(d)
    try:
        fit = rim_fit(cloud, T[:2, 3], cfg)
    except InvalidArgument as exc:
        return q, None, f"rim not used: {exc}"
    target = fit.centre + d * (fit.radius - tcp_inside)
    return _move_tcp_xy(q, T, target, T_flange_tcp, cfg.max_shift, "rim", "it is",
                        f"to the rim grasp (radius {1000 * fit.radius:.0f} mm)")


@dataclass(frozen=True)
class JawAxisConfig:
    """:func:`refine_jaw_axis`: which clouds and grasps it turns."""

    max_down_deg: float = 30.0  # the approach within this of straight down (top-down)
    band: float = 0.008  # the top face: points within this of the cloud's highest, m
    min_points: int = 30  # fewer in the band: not turned
    min_aspect: float = 1.15  # long / narrow axis (std devs) below this: round, not turned


def refine_jaw_axis(q: np.ndarray, cloud: np.ndarray, T_flange_tcp: np.ndarray,
                    cfg: JawAxisConfig = JawAxisConfig()) -> tuple[np.ndarray, float | None, str]:
    """(joints, turn in rad or None, why): a two-finger top-down grasp ``q`` turned about
    the vertical through its TCP so that the jaws close across the narrow horizontal
    axis of the cloud's top face (its points within ``cfg.band`` of the highest: the
    face the camera above sees whole, where it sees the sides in part), as the oracle grasps a box or a
    mug (services/sim/oracle.py: the jaws close along the TCP's y, the pads lie along its
    x, so x goes along the long axis). The closing axis is defined modulo 180 deg,
    which a regression of wrist 3 cannot represent (docs/results.md "Class other");
    of the two turns the smaller is taken (<= 90 deg). TCP position and approach
    kept, joints by the IK nearest ``q``; ``q`` unchanged, with the reason, for a
    grasp that is not top-down, a round footprint (aspect below ``cfg.min_aspect``:
    any turn is as good) or no IK solution."""
    q = np.asarray(q, dtype=np.float64)
    T, why = _top_down_pose(q, T_flange_tcp, cfg.max_down_deg, "jaw axis")
    if T is None:
        return q, None, why
    pts = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return q, None, "jaw axis not used: no points"
    # the top face: seen whole from the wrist camera above (the sides only in part)
    xy = pts[pts[:, 2] >= pts[:, 2].max() - cfg.band][:, :2]
    if len(xy) < cfg.min_points:
        return q, None, f"jaw axis not used: {len(xy)} points in the top band (< {cfg.min_points})"
    w, V = np.linalg.eigh(np.cov(xy.T))  # ascending: V[:, 1] the long axis
    aspect = float(np.sqrt(max(w[1], 0.0) / max(w[0], 1e-12)))
    if aspect < cfg.min_aspect:
        return q, None, f"jaw axis not used: the footprint is round (aspect {aspect:.2f})"
    long_xy = V[:, 1]
    x_xy = T[:2, 0]
    # the turn taking the pads' axis (TCP x, projected) onto +-long, in (-90, 90] deg
    turn = angle_xy(x_xy, long_xy)
    if turn > math.pi / 2:
        turn -= math.pi
    elif turn <= -math.pi / 2:
        turn += math.pi
    T_new = T.copy()
    T_new[:3, :3] = rot_z(turn) @ T[:3, :3]
    try:
        q_new = kinematics.ik_closest(T_new, q, T_flange_tcp)
    except InvalidArgument as exc:
        return q, None, f"jaw axis not used: {exc}"
    return q_new, turn, (f"jaws turned {math.degrees(turn):+.0f} deg to close across the "
                         f"footprint's narrow axis (aspect {aspect:.2f})")

