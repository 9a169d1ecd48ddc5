"""Clearance from neighbouring objects (services/predictor/clearance.py): the open hand's
point test against hand-placed points, the approach it sweeps, the neighbour points it
keeps, and the turn of a grasp whose fingers would run into a neighbour, down to the
shipped five-finger bottle model through the Predictor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eyegrasp import hands, kinematics
from eyegrasp.hands import T_FLANGE_TCP
from services.predictor.clearance import (
    ClearanceConfig,
    approach_poses,
    clear_grasp,
    hand_hits,
    neighbour_points,
)
from services.predictor.core import SIDE_STANDOFF, Predictor
from tests.predictor.test_refine import BOTTLE_XY, REGISTRY, bottle_cloud

T5 = T_FLANGE_TCP["five_finger"]


def five_side_grasp(xy=BOTTLE_XY, z=0.085, approach_yaw=-2.4, side=1.0) -> np.ndarray:
    """Joints of the five-finger side-wrap of the synthetic bottle: the approach (TCP z)
    horizontal at ``approach_yaw``, the fingers (TCP x) horizontal, the TCP where the
    oracle puts it (axis - a (r + 3 mm - standoff))."""
    a = np.array([math.cos(approach_yaw), math.sin(approach_yaw), 0.0])
    x = side * np.cross([0.0, 0.0, 1.0], a)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(a, x), a])
    T[:3, 3] = np.r_[np.asarray(xy) - a[:2] * (0.03 + 0.003 - SIDE_STANDOFF["five_finger"]), z]
    return kinematics.ik_closest(T, np.array([0.3, -1.5, 1.6, -1.6, -1.57, 0.0]), T5)


def cylinder(xy, r=0.025, height=0.17, n=1500, seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * math.pi, n)
    return np.c_[xy[0] + r * np.cos(phi), xy[1] + r * np.sin(phi), rng.uniform(0, height, n)]


def test_a_point_in_the_palm_is_a_hit_and_one_beside_the_hand_is_not():
    q = five_side_grasp()
    T_tcp = kinematics.fk(q, T5)
    T_f = kinematics.fk(q)
    palm = T_f[:3, :3] @ np.array([0.0, 0.0, 0.0825]) + T_f[:3, 3]  # the palm's centre
    beside = T_f[:3, :3] @ np.array([0.0, 0.10, 0.0825]) + T_f[:3, 3]  # 100 mm off its side
    assert hand_hits(T_tcp[None], np.array([palm, beside]), "five_finger", T5) == 1
    # grown by a margin the point 57.5 mm off the palm's edge (42.5 mm half width) counts
    assert hand_hits(T_tcp[None], beside[None], "five_finger", T5, margin=0.058) == 1
    assert hand_hits(T_tcp[None], np.zeros((0, 3)), "five_finger", T5) == 0


def test_the_approach_runs_from_the_pre_grasp_to_the_grasp_and_up_the_lift():
    cfg = ClearanceConfig()
    T = kinematics.fk(five_side_grasp(), T5)
    P = approach_poses(T, cfg)
    assert len(P) == cfg.steps + cfg.lift_steps
    # a side grasp: the pre-grasp backed off along the approach and risen
    np.testing.assert_allclose(P[0][:3, 3], T[:3, 3] - cfg.backoff * T[:3, 2] + [0, 0, cfg.side_rise],
                               atol=1e-12)
    np.testing.assert_allclose(P[cfg.steps - 1], T, atol=1e-12)
    np.testing.assert_allclose(P[-1][:3, 3], T[:3, 3] + [0, 0, cfg.lift], atol=1e-12)
    assert all(np.allclose(p[:3, :3], T[:3, :3]) for p in P)
    down = np.diag([1.0, -1.0, -1.0, 1.0])  # top-down: no rise
    down[:3, 3] = [-0.45, 0.0, 0.05]
    np.testing.assert_allclose(approach_poses(down, cfg)[0][:3, 3], [-0.45, 0.0, 0.15], atol=1e-12)


def test_neighbour_points_drop_the_targets_own_far_and_nan_points():
    cloud = bottle_cloud()
    T = kinematics.fk(five_side_grasp(), T5)
    near = cylinder(BOTTLE_XY + np.array([0.08, 0.0]))
    own = cloud[:200].astype(np.float64) + 0.002  # 2 mm off the target's points
    far = np.array([[1.5, 1.5, 0.1]])
    nan = np.array([[np.nan, 0.0, 0.0]])
    kept = neighbour_points(np.vstack([near, own, far, nan]), cloud, T)
    assert len(kept) == len(near)  # the cylinder is 25 mm from the bottle's surface
    np.testing.assert_allclose(np.sort(kept, axis=0), np.sort(near, axis=0))
    assert len(neighbour_points(None, cloud, T)) == 0
    cfg = ClearanceConfig(max_points=100)
    assert len(neighbour_points(near, cloud, T, cfg)) == 100


def test_a_grasp_whose_fingers_meet_a_neighbour_is_turned_clear_of_it():
    q = five_side_grasp()
    T = kinematics.fk(q, T5)
    cloud = bottle_cloud()
    # a neighbour bottle where the open fingers reach (80 mm along TCP x from the TCP)
    nb = cylinder(T[:2, 3] + 0.08 * T[:2, 0])
    res = clear_grasp(q, nb, cloud, "five_finger", T5)
    assert res.hits_before > 100
    assert res.hits == 0 and res.turn != 0.0, res.note
    assert "turned" in res.note
    # independently: the open hand along the chosen approach meets none of its points
    T2 = kinematics.fk(res.joints, T5)
    assert hand_hits(approach_poses(T2), nb, "five_finger", T5, 0.005) == 0
    # a turn about the vertical through the TCP: same TCP, same height, approach turned
    np.testing.assert_allclose(T2[:3, 3], T[:3, 3], atol=1e-6)
    c = float(np.dot(T2[:2, 2], T[:2, 2]) / np.linalg.norm(T2[:2, 2]) / np.linalg.norm(T[:2, 2]))
    assert math.degrees(math.acos(np.clip(c, -1, 1))) == pytest.approx(abs(math.degrees(res.turn)), abs=1e-3)
    # the smallest turn that is clear: none of the smaller ones is
    cfg = ClearanceConfig()
    smaller = [t for t in cfg.turns if abs(t) < abs(res.turn)]
    for t in smaller:
        only = clear_grasp(q, nb, cloud, "five_finger", T5, cfg=ClearanceConfig(turns=(t,)))
        assert only.hits > 0


def test_a_clear_grasp_and_a_scene_without_neighbours_are_left_as_they_are():
    q = five_side_grasp()
    T = kinematics.fk(q, T5)
    cloud = bottle_cloud()
    behind = cylinder(T[:2, 3] - 0.25 * T[:2, 2] - 0.20 * T[:2, 0])  # well away from the hand's path
    for obstacles in (None, np.zeros((0, 3)), behind):
        res = clear_grasp(q, obstacles, cloud, "five_finger", T5)
        assert np.array_equal(res.joints, q) and res.turn == 0.0 and res.hits == 0
    # a refusal of every turned candidate leaves the grasp as it came
    nb = cylinder(T[:2, 3] + 0.08 * T[:2, 0])
    res = clear_grasp(q, nb, cloud, "five_finger", T5, accept=lambda qx: False)
    assert np.array_equal(res.joints, q) and res.turn == 0.0 and res.hits == res.hits_before > 0
    assert "no turn is clearer" in res.note


def test_a_turn_whose_pre_grasp_or_lift_the_arm_would_refuse_is_not_taken():
    from eyegrasp.safety import SafetyLimits
    from services.predictor.clearance import path_safe

    q = five_side_grasp()
    assert path_safe(q, "five_finger", T5) == ""
    # a grasp approaching upwards: its pre-grasp is 10 cm below, under the table
    up = np.eye(4)  # TCP z, the approach, straight up
    up[:3, 3] = [-0.45, 0.1, 0.06]
    q_up = kinematics.ik_closest(up, np.array([0.3, -1.5, 1.6, -1.6, -1.57, 0.0]), T5)
    why = path_safe(q_up, "five_finger", T5)
    assert why.startswith("pre-grasp"), why
    # with every turn's pre-grasp refused (a table 0.3 m higher) the grasp stays as it came
    T = kinematics.fk(q, T5)
    nb = cylinder(T[:2, 3] + 0.08 * T[:2, 0])
    res = clear_grasp(q, nb, bottle_cloud(), "five_finger", T5, limits=SafetyLimits(table_z=0.3))
    assert res.turn == 0.0 and np.array_equal(res.joints, q) and res.hits == res.hits_before > 0


def test_five_finger_side_grasps_are_not_turned_far_clockwise_of_the_radial():
    """approach_offset: the signed angle from the radial (base -> TCP) to the approach;
    a five-finger side grasp turned clockwise beyond five_side_min_offset is not taken."""
    from services.predictor.clearance import approach_offset

    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.1]
    T[:3, 2] = [0.0, -1.0, 0.0]  # approach clockwise of the radial (+x) by 90 deg
    assert math.degrees(approach_offset(T)) == pytest.approx(-90.0)
    T[:3, 2] = [1.0, 1.0, 0.0] / np.sqrt(2)
    assert math.degrees(approach_offset(T)) == pytest.approx(45.0)
    q = five_side_grasp()
    T0 = kinematics.fk(q, T5)
    nb = cylinder(T0[:2, 3] + 0.08 * T0[:2, 0])
    res = clear_grasp(q, nb, bottle_cloud(), "five_finger", T5)
    assert res.turn != 0.0
    assert approach_offset(kinematics.fk(res.joints, T5)) >= ClearanceConfig().five_side_min_offset
    # every turn beyond the limit: the grasp stays as it came
    strict = ClearanceConfig(five_side_min_offset=math.pi)
    res = clear_grasp(q, nb, bottle_cloud(), "five_finger", T5, cfg=strict)
    assert res.turn == 0.0 and np.array_equal(res.joints, q)


def test_the_predictor_turns_the_shipped_bottle_grasp_clear_of_a_neighbour():
    """The shipped five-finger bottle CNN on a synthetic bottle: with a neighbour where
    its fingers reach the grasp is turned (then refined onto the axis and validated);
    without obstacles, or with clearance off, the grasp is the one it was."""
    on = Predictor.from_registry(REGISTRY)
    off = Predictor.from_registry(REGISTRY, clearance=False)
    cloud = bottle_cloud(arc=(-0.9 - math.pi / 2, -0.9 + math.pi / 2))
    plain = on.predict(cloud, "bottle", "five_finger", "cnn")
    T = plain.tcp
    nb = cylinder(T[:2, 3] + 0.08 * T[:2, 0]).astype(np.float32)
    assert hand_hits(approach_poses(T), nb, "five_finger", T5) > 0
    from services.predictor.core import Request

    turned = on.predict_batch([Request(cloud, "bottle", "five_finger", "cnn", obstacles=nb)])[0]
    assert "clearance: turned" in turned.refinement, turned.refinement
    assert turned.validation.ok, turned.validation.reasons
    assert hand_hits(approach_poses(turned.tcp), nb, "five_finger", T5) == 0
    # still the side grasp of this bottle: refined onto its axis at the palm's stand-off
    assert "stand-off" in turned.refinement
    a = turned.tcp[:2, 2] / np.linalg.norm(turned.tcp[:2, 2])
    axis = turned.tcp[:2, 3] + a * (0.03 + 0.003 - SIDE_STANDOFF["five_finger"])
    assert np.linalg.norm(axis - BOTTLE_XY) < 0.002
    same = off.predict_batch([Request(cloud, "bottle", "five_finger", "cnn", obstacles=nb)])[0]
    np.testing.assert_array_equal(same.joints, plain.joints)
    assert "clearance" not in same.refinement and "clearance" not in plain.refinement
    with pytest.raises(Exception, match="obstacles must have shape"):
        on.predict_batch([Request(cloud, "bottle", "five_finger", "cnn", obstacles=nb[:, :2])])


def test_hand_shapes_are_in_the_flange_frame_of_each_hand():
    # the two-finger fingers straddle the TCP's closing axis (flange y) at the pads
    tcp2 = T_FLANGE_TCP["two_finger"][:3, 3]
    s = hands.TWO_FINGER
    pad = tcp2 + np.array([0.0, s.aperture_max / 2 + 0.006, 0.0])
    gap = tcp2  # between the open jaws: the object's place
    mask = hands.points_in_shapes(np.array([pad, gap]), hands.open_hand_shapes("two_finger"))
    np.testing.assert_array_equal(mask, [True, False])


def _rot_angle(A: np.ndarray, B: np.ndarray) -> float:
    """The angle of the rotation from A's axes to B's, rad (independent of near_avoided)."""
    from scipy.spatial.transform import Rotation

    return float(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude())


def test_near_avoided_is_within_the_distance_and_the_rotation_angle():
    from eyegrasp.transforms import rot_z
    from services.predictor.clearance import near_avoided

    cfg = ClearanceConfig()
    A = kinematics.fk(five_side_grasp(), T5)
    assert near_avoided(A, A[None], cfg) and not near_avoided(A, None, cfg)
    for deg, expect in ((20.0, True), (24.0, True), (26.0, False), (40.0, False)):
        T = A.copy()
        T[:3, :3] = rot_z(math.radians(deg)) @ A[:3, :3]  # turned about the vertical
        assert _rot_angle(A, T) == pytest.approx(math.radians(deg), abs=1e-9)
        assert near_avoided(T, A[None], cfg) is expect, deg
    for d, expect in ((0.029, True), (0.031, False)):
        T = A.copy()
        T[:3, 3] += d * np.array([0.6, 0.0, 0.8])
        assert near_avoided(T, np.stack([np.eye(4), A]), cfg) is expect, d


def test_check_avoid_refuses_what_is_not_a_few_rigid_poses():
    from eyegrasp.errors import InvalidArgument
    from services.predictor.clearance import check_avoid

    A = kinematics.fk(five_side_grasp(), T5)
    check_avoid(A[None])
    bad_nan, bad_scale = A.copy(), A.copy()
    bad_nan[0, 3] = np.nan
    bad_scale[:3, :3] *= 2.0
    for bad in (bad_nan[None], bad_scale[None], A[:3], np.stack([A] * 9)):
        with pytest.raises(InvalidArgument):
            check_avoid(bad)


def test_a_grasp_that_was_blocked_is_turned_away_from_even_without_neighbours():
    """The grasp named in ``avoid`` ranks after every other: with no neighbour points
    the smallest turn not near it is taken (+-20 deg are within 25 deg of it, +40 deg is
    not); a grasp not near any avoided one is left as it came."""
    q = five_side_grasp()
    T = kinematics.fk(q, T5)
    cloud = bottle_cloud()
    res = clear_grasp(q, None, cloud, "five_finger", T5, avoid=T[None])
    assert res.turn == pytest.approx(0.7) and "away from the blocked grasp" in res.note
    T2 = kinematics.fk(res.joints, T5)
    assert _rot_angle(T, T2) == pytest.approx(0.7, abs=1e-6)
    np.testing.assert_allclose(T2[:3, 3], T[:3, 3], atol=1e-6)  # turned about the TCP's vertical
    # an avoided pose 10 cm away changes nothing
    far = T.copy()
    far[:3, 3] += [0.1, 0.0, 0.0]
    same = clear_grasp(q, None, cloud, "five_finger", T5, avoid=far[None])
    assert np.array_equal(same.joints, q) and same.turn == 0.0
    # no turn valid: the grasp as it came, said so
    none = clear_grasp(q, None, cloud, "five_finger", T5, avoid=T[None], accept=lambda qx: False)
    assert np.array_equal(none.joints, q) and "blocked before" in none.note


def test_the_predictor_turns_the_shipped_bottle_grasp_away_from_where_it_was_blocked():
    """A request that names the network's own grasp in ``avoid`` gets a turned grasp
    (>= 25 deg away from it, refined onto the axis, validated); bad ``avoid`` is refused."""
    from eyegrasp.errors import InvalidArgument
    from services.predictor.clearance import near_avoided
    from services.predictor.core import Request

    on = Predictor.from_registry(REGISTRY)
    cloud = bottle_cloud(arc=(-0.9 - math.pi / 2, -0.9 + math.pi / 2))
    plain = on.predict(cloud, "bottle", "five_finger", "cnn")
    away = on.predict_batch([Request(cloud, "bottle", "five_finger", "cnn", avoid=plain.tcp[None])])[0]
    assert "away from the blocked grasp" in away.refinement, away.refinement
    assert away.validation.ok, away.validation.reasons
    assert not near_avoided(away.tcp, plain.tcp[None])
    assert _rot_angle(plain.tcp, away.tcp) > ClearanceConfig().avoid_angle
    a = away.tcp[:2, 2] / np.linalg.norm(away.tcp[:2, 2])
    axis = away.tcp[:2, 3] + a * (0.03 + 0.003 - SIDE_STANDOFF["five_finger"])
    assert np.linalg.norm(axis - BOTTLE_XY) < 0.002  # still on this bottle's axis
    with pytest.raises(InvalidArgument, match="avoid"):
        on.predict_batch([Request(cloud, "bottle", "five_finger", "cnn", avoid=plain.tcp[None, :3])])
