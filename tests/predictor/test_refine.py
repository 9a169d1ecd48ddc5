"""The rim refinement of inside grasps (services/predictor/refine.py): Kasa's circle fit
against exact circles, the rim of a synthetic bowl cloud, the refined joints against
forward kinematics, and the refusals that leave the network's grasp as it was."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from eyegrasp import kinematics
from eyegrasp.errors import InvalidArgument
from eyegrasp.hands import T_FLANGE_TCP
from services.predictor.core import Predictor
from services.predictor.refine import fit_circle, refine_inside_grasp, rim_fit

T_FT = T_FLANGE_TCP["two_finger"]
CENTRE = np.array([-0.45, -0.05])
REGISTRY = Path(__file__).resolve().parents[2] / "models" / "registry.json"


def bowl_cloud(centre=CENTRE, r_top=0.07, r_bottom=0.039, height=0.058, noise=0.001,
               arc=(0.0, 2 * math.pi), seed=0) -> np.ndarray:
    """Points of a bowl as the wrist camera sees it: rim ring, inner wall, floor."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(*arc, 600)
    rim = np.c_[r_top * np.cos(phi), r_top * np.sin(phi), np.full(600, height)]
    s = rng.uniform(0, 1, 1500)
    phw = rng.uniform(0, 2 * math.pi, 1500)
    r = r_bottom + s * (r_top - r_bottom)
    wall = np.c_[r * np.cos(phw), r * np.sin(phw), 0.013 + s * (height - 0.013)]
    rf = r_bottom * np.sqrt(rng.uniform(0, 1, 900))
    phf = rng.uniform(0, 2 * math.pi, 900)
    floor = np.c_[rf * np.cos(phf), rf * np.sin(phf), np.full(900, 0.013)]
    pts = np.vstack([rim, wall, floor]) + rng.normal(scale=noise, size=(3000, 3))
    pts[:, :2] += centre
    return pts.astype(np.float32)


def inside_grasp(xy, z=0.0275, yaw=0.3) -> np.ndarray:
    """Joints of a top-down inside grasp with the TCP at (xy, z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])  # TCP z down
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [xy[0], xy[1], z]
    return kinematics.ik_closest(T, np.array([0.0, -1.8, 1.8, -1.6, -1.57, 0.0]), T_FT)


def test_circle_fit_is_exact_on_a_circle_arc() -> None:
    # a 100 deg arc only: the algebraic fit is exact for noise-free points
    phi = np.linspace(0.2, 0.2 + math.radians(100), 40)
    xy = np.c_[0.3 + 0.065 * np.cos(phi), -0.1 + 0.065 * np.sin(phi)]
    fit = fit_circle(xy)
    assert np.allclose(fit.centre, [0.3, -0.1], atol=1e-9)
    assert fit.radius == pytest.approx(0.065, abs=1e-9)
    assert fit.rms < 1e-9
    with pytest.raises(InvalidArgument):
        fit_circle(xy[:2])


def test_rim_fit_finds_the_bowl_axis_in_a_noisy_cloud() -> None:
    for seed, arc in ((0, (0.0, 2 * math.pi)), (1, (0.5, 0.5 + math.pi))):  # whole rim, half
        fit = rim_fit(bowl_cloud(arc=arc, seed=seed), CENTRE + np.array([0.01, -0.008]))
        assert np.linalg.norm(fit.centre - CENTRE) < 0.002
        assert fit.radius == pytest.approx(0.07, abs=0.002)


def test_rim_fit_refuses_what_is_not_a_rim() -> None:
    rng = np.random.default_rng(2)
    d = rng.normal(size=(3000, 3))
    ball = np.r_[CENTRE, 0.03] + 0.03 * d / np.linalg.norm(d, axis=1, keepdims=True)
    with pytest.raises(InvalidArgument, match="rim radius"):
        rim_fit(ball, CENTRE)  # the top band of a ball is a small cap
    with pytest.raises(InvalidArgument, match="points near the grasp"):
        rim_fit(bowl_cloud(), CENTRE + np.array([0.5, 0.0]))


def test_refined_grasp_moves_onto_the_rim_centre_and_keeps_height_and_orientation() -> None:
    cloud = bowl_cloud()
    q = inside_grasp(CENTRE + np.array([0.012, -0.007]))
    T0 = kinematics.fk(q, T_FT)
    q2, shift, why = refine_inside_grasp(q, cloud, T_FT)
    T2 = kinematics.fk(q2, T_FT)
    assert why.startswith("moved"), why
    assert shift == pytest.approx(math.hypot(0.012, 0.007), abs=0.002)
    assert np.linalg.norm(T2[:2, 3] - CENTRE) < 0.002
    assert T2[2, 3] == pytest.approx(T0[2, 3], abs=1e-6)
    assert np.allclose(T2[:3, :3], T0[:3, :3], atol=1e-6)
    assert np.max(np.abs(kinematics.wrap_to_pi(q2 - q))) < 0.1  # the same IK branch


def test_refinement_refuses_a_rim_far_from_the_prediction() -> None:
    q = inside_grasp(CENTRE + np.array([0.04, 0.0]))
    q2, shift, why = refine_inside_grasp(q, bowl_cloud(), T_FT)
    assert shift is None and "from the prediction" in why
    assert np.array_equal(q2, q)
    _q3, shift, why = refine_inside_grasp(np.full(6, np.nan), bowl_cloud(), T_FT)
    assert shift is None and "no finite prediction" in why


def test_the_predictor_refines_inside_grasps_only_when_asked() -> None:
    """The shipped two-finger bowl model on a synthetic bowl cloud: its grip mode is
    'by opening'; with refine_inside the returned grasp is on the rim's centre."""
    on = Predictor.from_registry(REGISTRY)
    off = Predictor.from_registry(REGISTRY, refine_inside=False)
    cloud = bowl_cloud(centre=np.array([-0.48, -0.12]))
    r_on = on.predict(cloud, "bowl", "two_finger", "min_pnet")
    r_off = off.predict(cloud, "bowl", "two_finger", "min_pnet")
    assert r_on.grip_by_opening and r_off.grip_by_opening
    assert r_off.refinement == ""
    assert r_on.refinement.startswith("moved"), r_on.refinement  # 11.7 mm at commit time
    assert np.linalg.norm(r_on.tcp[:2, 3] - [-0.48, -0.12]) < 0.003
    assert r_on.tcp[2, 3] == pytest.approx(r_off.tcp[2, 3], abs=1e-6)
    assert r_on.validation.ok


# --- the axis refinement of a bottle's side grasp (refine_side) ---------------------------

BOTTLE_XY = np.array([-0.46, 0.04])


def bottle_cloud(centre=BOTTLE_XY, r=0.03, height=0.17, noise=0.001, arc=(2.2, 2.2 + math.pi),
                 seed=0) -> np.ndarray:
    """The half of an upright cylinder (a bottle's body) the wrist camera sees, and its top."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(*arc, 2600)
    side = np.c_[r * np.cos(phi), r * np.sin(phi), rng.uniform(0.0, height, 2600)]
    rt = r * np.sqrt(rng.uniform(0, 1, 400))
    pt = rng.uniform(0, 2 * math.pi, 400)
    top = np.c_[rt * np.cos(pt), rt * np.sin(pt), np.full(400, height)]
    pts = np.vstack([side, top]) + rng.normal(scale=noise, size=(3000, 3))
    pts[:, :2] += centre
    return pts.astype(np.float32)


def side_grasp(xy, z=0.09, approach_yaw=-2.4) -> np.ndarray:
    """Joints of a horizontal side grasp with the TCP at (xy, z): the approach (TCP z)
    horizontal at ``approach_yaw``, the TCP y axis vertical."""
    a = np.array([math.cos(approach_yaw), math.sin(approach_yaw), 0.0])
    y = np.array([0.0, 0.0, 1.0])
    R = np.column_stack([np.cross(y, a), y, a])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [xy[0], xy[1], z]
    return kinematics.ik_closest(T, np.array([0.3, -1.5, 1.6, -1.6, -1.57, 0.0]), T_FT)


def test_the_geometric_circle_fit_is_unbiased_where_kasa_is_not() -> None:
    """A 60 deg arc of a 30 mm circle with 1 mm noise: Kasa's algebraic fit shrinks the
    circle towards the points (mean radius 19.2 mm), the geometric fit does not (30.0 mm;
    one fit's sd 1.7 mm, so the mean of 20 has 0.4 mm: the 3 mm tolerance is 8 of them)."""
    from services.predictor.refine import fit_circle_geometric

    rk, rg = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        phi = rng.uniform(0.0, math.radians(60), 300)
        xy = np.c_[0.03 * np.cos(phi), 0.03 * np.sin(phi)] + rng.normal(scale=0.001, size=(300, 2))
        rk.append(fit_circle(xy).radius)
        rg.append(fit_circle_geometric(xy).radius)
    assert np.mean(rk) < 0.025  # Kasa: biased low by more than 5 mm
    assert abs(np.mean(rg) - 0.03) < 0.003


def test_axis_fit_finds_the_axis_of_a_half_seen_cylinder() -> None:
    from services.predictor.refine import axis_fit

    for seed in (0, 1, 2):
        cloud = bottle_cloud(seed=seed, arc=(2.2 + seed, 2.2 + seed + 2.6))
        fit = axis_fit(cloud, np.r_[BOTTLE_XY + np.array([0.009, -0.006]), 0.09])
        assert np.linalg.norm(fit.centre - BOTTLE_XY) < 0.0015  # 1 mm noise, 150 deg arc
        assert fit.radius == pytest.approx(0.03, abs=0.0015)


def test_the_side_grasp_moves_onto_the_axis_and_keeps_height_and_orientation() -> None:
    from services.predictor.refine import refine_side_grasp

    q = side_grasp(BOTTLE_XY + np.array([0.008, -0.006]))
    T0 = kinematics.fk(q, T_FT)
    q2, shift, why = refine_side_grasp(q, bottle_cloud(), T_FT)
    T2 = kinematics.fk(q2, T_FT)
    assert why.startswith("moved") and "onto the axis" in why, why
    assert shift == pytest.approx(0.010, abs=0.0015)
    assert np.linalg.norm(T2[:2, 3] - BOTTLE_XY) < 0.0015
    assert T2[2, 3] == pytest.approx(T0[2, 3], abs=1e-6)
    assert np.allclose(T2[:3, :3], T0[:3, :3], atol=1e-6)
    assert np.max(np.abs(kinematics.wrap_to_pi(q2 - q))) < 0.1


def test_the_side_refinement_refuses_what_is_not_a_bottle_near_the_grasp() -> None:
    from services.predictor.refine import refine_side_grasp

    far = side_grasp(BOTTLE_XY + np.array([0.035, 0.0]))  # 35 mm off: > max_shift
    q2, shift, why = refine_side_grasp(far, bottle_cloud(), T_FT)
    assert shift is None and "from the prediction" in why and np.array_equal(q2, far)
    wide = bottle_cloud(r=0.07)  # a 140 mm drum, not a bottle
    _q, shift, why = refine_side_grasp(side_grasp(BOTTLE_XY), wide, T_FT)
    assert shift is None and "axis radius" in why
    above = side_grasp(BOTTLE_XY, z=0.30)  # no points at that height
    _q, shift, why = refine_side_grasp(above, bottle_cloud(), T_FT)
    assert shift is None and "points at the grasp height" in why


def test_the_five_finger_side_grasp_keeps_the_palm_off_the_surface() -> None:
    """The five-finger TCP goes where the oracle puts it: the palm face 3 mm off the
    bottle, i.e. axis - a (r + 3 mm - standoff), a the horizontal approach."""
    from services.predictor.core import SIDE_STANDOFF
    from services.predictor.refine import refine_side_grasp

    t5 = T_FLANGE_TCP["five_finger"]
    standoff = SIDE_STANDOFF["five_finger"]
    assert standoff == pytest.approx(0.030)  # 45 mm TCP stand-off - half the 30 mm palm
    yaw = -2.4
    a = np.array([math.cos(yaw), math.sin(yaw)])
    want = BOTTLE_XY - a * (0.03 + 0.003 - standoff)
    y = np.array([0.0, 0.0, 1.0])
    ax = np.r_[a, 0.0]
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y, ax), y, ax])
    T[:3, 3] = np.r_[want + np.array([0.007, 0.005]), 0.09]
    q = kinematics.ik_closest(T, np.array([0.3, -1.5, 1.6, -1.6, -1.57, 0.0]), t5)
    q2, shift, why = refine_side_grasp(q, bottle_cloud(), t5, standoff)
    assert shift == pytest.approx(math.hypot(0.007, 0.005), abs=0.0015)
    assert "stand-off" in why, why
    assert np.linalg.norm(kinematics.fk(q2, t5)[:2, 3] - want) < 0.0015


def test_the_side_refinement_refuses_short_arcs_and_steep_approaches() -> None:
    from services.predictor.refine import refine_side_grasp

    narrow = bottle_cloud(arc=(2.2, 2.2 + math.radians(60)))  # 60 deg of the side seen
    _q, shift, why = refine_side_grasp(side_grasp(BOTTLE_XY), narrow, T_FT)
    assert shift is None and "deg of the circle" in why, why
    down = np.eye(4)  # a top-down grasp at the bottle's side height: not a side grasp
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    down[:3, 3] = [*BOTTLE_XY, 0.09]
    q = kinematics.ik_closest(down, np.array([0.0, -1.8, 1.8, -1.6, -1.57, 0.0]), T_FT)
    q2, shift, why = refine_side_grasp(q, bottle_cloud(), T_FT)
    assert shift is None and "not a side grasp" in why and np.array_equal(q2, q)


def test_the_predictor_refines_bottle_side_grasps_unless_told_not_to() -> None:
    """The shipped bottle models on a synthetic bottle cloud: on by default, the grasp
    moved (onto the axis, two fingers; to the palm's stand-off, five) at the network's
    height; refine_side=False: the plain regression."""
    on = Predictor.from_registry(REGISTRY)
    off = Predictor.from_registry(REGISTRY, refine_side=False)
    cloud = bottle_cloud(arc=(-0.9 - math.pi / 2, -0.9 + math.pi / 2))  # the side facing the camera
    r_on = on.predict(cloud, "bottle", "two_finger", "min_pnet")
    r_off = off.predict(cloud, "bottle", "two_finger", "min_pnet")
    assert not r_on.grip_by_opening and r_off.refinement == ""
    assert r_on.refinement.startswith("moved"), r_on.refinement  # 15.6 mm at commit time
    assert np.linalg.norm(r_on.tcp[:2, 3] - BOTTLE_XY) < 0.0015
    assert r_on.tcp[2, 3] == pytest.approx(r_off.tcp[2, 3], abs=1e-6)
    assert r_on.validation.ok, r_on.validation.reasons
    r5 = on.predict(cloud, "bottle", "five_finger", "cnn")
    assert r5.refinement.startswith("moved") and "stand-off" in r5.refinement, r5.refinement
    # a ball is never moved by the bottle refinement
    assert on.predict(cloud, "ball", "two_finger", "min_pnet").refinement == ""


def _rim_grasp(xy: np.ndarray, d: np.ndarray, z: float) -> np.ndarray:
    """Joints of a five-finger rim grasp: palm down (TCP z = -z), fingers along d."""
    t5 = T_FLANGE_TCP["five_finger"]
    x = np.r_[d / np.linalg.norm(d), 0.0]
    zz = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(zz, x), zz])
    T[:3, 3] = np.r_[xy, z]
    return kinematics.ik_closest(T, np.array([0.3, -1.5, 1.6, -1.6, -1.57, 0.0]), t5)


def test_the_five_finger_rim_grasp_goes_where_the_oracle_holds_the_rim() -> None:
    """centre + d (r - tcp_inside), d the fingers' horizontal direction: the TCP
    ``FIVE_FINGER.rim_tcp_inside`` (34.1 mm: knuckles 14 mm outside the rim, the hand
    12 mm further in) inside the rim circle; height and orientation kept."""
    from eyegrasp.hands import FIVE_FINGER
    from services.predictor.refine import refine_rim_grasp

    t5 = T_FLANGE_TCP["five_finger"]
    inside = FIVE_FINGER.rim_tcp_inside
    assert inside == pytest.approx(0.0361 - 0.014 + 0.012, abs=1e-9)
    d = np.array([math.cos(-2.0), math.sin(-2.0)])
    want = CENTRE + d * (0.07 - inside)
    q = _rim_grasp(want + d * 0.011 + np.array([-d[1], d[0]]) * 0.004, d, 0.09)
    q2, shift, why = refine_rim_grasp(q, bowl_cloud(arc=(0.0, 1.2 * math.pi)), t5, inside)
    assert shift is not None, why
    T0, T2 = kinematics.fk(q, t5), kinematics.fk(q2, t5)
    assert np.linalg.norm(T2[:2, 3] - want) < 0.002  # the rim (noise 1 mm, 216 deg seen)
    assert shift == pytest.approx(math.hypot(0.011, 0.004), abs=0.002)
    assert T2[2, 3] == pytest.approx(T0[2, 3], abs=1e-6)
    np.testing.assert_allclose(T2[:3, :3], T0[:3, :3], atol=1e-6)


def test_the_rim_grasp_refinement_refuses_what_is_not_a_rim_grasp_of_a_bowl() -> None:
    from eyegrasp.hands import FIVE_FINGER
    from services.predictor.refine import refine_rim_grasp

    t5 = T_FLANGE_TCP["five_finger"]
    inside = FIVE_FINGER.rim_tcp_inside
    d = np.array([1.0, 0.0])
    q = _rim_grasp(CENTRE + d * (0.07 - inside), d, 0.09)
    c = bowl_cloud()
    ang = np.arctan2(c[:, 1] - CENTRE[1], c[:, 0] - CENTRE[0])
    _q, shift, why = refine_rim_grasp(q, c[np.abs(ang) < 0.3], t5, inside)  # 34 deg seen
    assert shift is None and "deg" in why, why
    far = _rim_grasp(CENTRE + d * (0.07 - inside) + np.array([0.0, 0.045]), d, 0.09)
    _q, shift, why = refine_rim_grasp(far, bowl_cloud(), t5, inside)
    assert shift is None and "from the prediction" in why
    _q, shift, why = refine_rim_grasp(q, bowl_cloud(r_top=0.15), t5, inside)
    assert shift is None and "rim radius" in why
    side = kinematics.ik_closest(kinematics.fk(q, t5) @ np.array(
        [[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]]), q, t5)  # approach level
    _q, shift, why = refine_rim_grasp(side, bowl_cloud(), t5, inside)
    assert shift is None and "from straight down" in why


# --- the jaw axis of two-finger top-down grasps of `other` objects (refine_jaw_axis) ---


def box_cloud(yaw: float, sx=0.085, sy=0.045, h=0.06, centre=CENTRE, noise=0.0005, seed=1) -> np.ndarray:
    """A box as the wrist camera sees it: the whole top face, two side faces."""
    rng = np.random.default_rng(seed)
    top = np.c_[rng.uniform(-sx / 2, sx / 2, 1500), rng.uniform(-sy / 2, sy / 2, 1500), np.full(1500, h)]
    side_a = np.c_[np.full(700, sx / 2), rng.uniform(-sy / 2, sy / 2, 700), rng.uniform(0, h, 700)]
    side_b = np.c_[rng.uniform(-sx / 2, sx / 2, 800), np.full(800, -sy / 2), rng.uniform(0, h, 800)]
    pts = np.vstack([top, side_a, side_b]) + rng.normal(scale=noise, size=(3000, 3))
    c, s = math.cos(yaw), math.sin(yaw)
    pts[:, :2] = pts[:, :2] @ np.array([[c, s], [-s, c]]) + centre
    return pts.astype(np.float32)


@pytest.mark.parametrize("box_yaw, grasp_yaw", [(0.4, 0.4 + 1.1), (0.4, 0.4 - 1.2), (-0.9, 0.3), (1.3, 1.3)])
def test_the_jaws_are_turned_to_close_across_the_boxs_narrow_axis(box_yaw, grasp_yaw) -> None:
    """The pads (TCP x) end along the box's long axis, modulo 180 deg, by the smaller
    turn; TCP position and approach kept (forward kinematics of the refined joints)."""
    from services.predictor.refine import refine_jaw_axis

    q = inside_grasp(CENTRE + 0.004, z=0.035, yaw=grasp_yaw)
    T0 = kinematics.fk(q, T_FT)
    q2, turn, why = refine_jaw_axis(q, box_cloud(box_yaw), T_FT)
    assert turn is not None, why
    T = kinematics.fk(q2, T_FT)
    long_axis = np.array([math.cos(box_yaw), math.sin(box_yaw)])
    off = math.degrees(math.acos(min(1.0, abs(float(T[:2, 0] @ long_axis)) / np.linalg.norm(T[:2, 0]))))
    assert off < 1.5, (off, why)  # 1,500 noisy top-face points: the PCA axis to ~1 deg
    np.testing.assert_allclose(T[:3, 3], T0[:3, 3], atol=1e-6)
    np.testing.assert_allclose(T[:3, 2], T0[:3, 2], atol=1e-6)
    assert abs(turn) <= math.pi / 2 + 1e-9
    # the turn is the misalignment folded into (-90, 90] deg
    mis = (box_yaw - grasp_yaw + math.pi / 2) % math.pi - math.pi / 2
    assert turn == pytest.approx(mis, abs=math.radians(1.5))


def test_round_tops_side_grasps_and_bad_input_are_left_alone() -> None:
    from services.predictor.refine import refine_jaw_axis

    q = inside_grasp(CENTRE, z=0.035, yaw=0.7)
    square = box_cloud(0.3, sx=0.06, sy=0.06)
    q2, turn, why = refine_jaw_axis(q, square, T_FT)
    assert turn is None and "round" in why and np.array_equal(q2, q)
    cyl = bowl_cloud(r_top=0.035, r_bottom=0.035)  # a can's rim ring on top
    _q, turn, why = refine_jaw_axis(q, cyl, T_FT)
    assert turn is None and "round" in why
    # a side grasp (approach horizontal) is not a top-down grasp
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [-0.5, -0.05, 0.06]
    side = kinematics.ik_closest(T, np.array([0.0, -1.8, 1.8, -1.6, -1.57, 0.0]), T_FT)
    _q, turn, why = refine_jaw_axis(side, box_cloud(0.2), T_FT)
    assert turn is None and "from straight down" in why
    _q, turn, why = refine_jaw_axis(np.full(6, np.nan), box_cloud(0.2), T_FT)
    assert turn is None and "no finite" in why
    _q, turn, why = refine_jaw_axis(q, box_cloud(0.2)[:10], T_FT)
    assert turn is None and "top band" in why
