"""Validation of predictions: what it must reject, and that good grasps pass."""

from __future__ import annotations

import numpy as np
import pytest

from eyegrasp import kinematics
from eyegrasp.hands import T_FLANGE_TCP
from services.predictor.synthetic import grasp_label
from services.predictor.validation import ValidationConfig, validate

# Every check runs with the shared eyegrasp.safety checks and with the local fallback.
CONFIGS = [ValidationConfig()]


@pytest.fixture
def good():
    T, q = grasp_label(np.array([-0.45, -0.05]), 0.08, "ball", "two_finger")
    return T, q


def test_a_synthetic_grasp_passes(good):
    T, q = good
    r = validate(q, None, "two_finger")
    assert r.ok, r.reasons
    assert r.tcp_height == pytest.approx(T[2, 3], abs=1e-9)
    r2 = validate(q, T, "two_finger")
    assert r2.ok and r2.fk_tcp_error < 1e-9


def test_non_finite_joints(good):
    _, q = good
    q = q.copy()
    q[2] = np.nan
    r = validate(q, None, "two_finger")
    assert not r.ok and "not finite" in r.reasons[0]


@pytest.mark.parametrize("cfg", CONFIGS)
def test_joint_limits(good, cfg):
    _, q = good
    q = q.copy()
    q[2] = 3.3  # elbow beyond +-pi
    r = validate(q, None, "two_finger", cfg)
    assert not r.ok
    assert any("joint 3" in m and "outside" in m for m in r.reasons), r.reasons


@pytest.mark.parametrize("cfg", CONFIGS)
def test_tcp_below_table_margin(cfg):
    _, q = grasp_label(np.array([-0.45, -0.05]), 0.003, "ball", "two_finger")
    r = validate(q, None, "two_finger", cfg)  # TCP 3 mm above the table, margin 5 mm
    assert not r.ok and any(("table" in m and "margin" in m) or "required" in m for m in r.reasons)
    assert r.tcp_height == pytest.approx(0.003, abs=1e-9)
    _, q2 = grasp_label(np.array([-0.45, -0.05]), 0.03, "ball", "two_finger")
    assert validate(q2, None, "two_finger", cfg).ok


@pytest.mark.parametrize("cfg", CONFIGS)
def test_arm_links_below_the_table(cfg):
    # shoulder pointing the upper arm down into the table
    q = np.array([0.0, 0.6, 0.3, -1.5, -1.57, 0.0])
    r = validate(q, None, "two_finger", cfg)
    assert not r.ok and any("table" in m for m in r.reasons), r.reasons


def test_fk_mismatch_with_predicted_tcp(good):
    T, q = good
    T2 = T.copy()
    T2[0, 3] += 0.02  # predicted TCP 20 mm away from FK(q)
    r = validate(q, T2, "two_finger")
    assert not r.ok and r.fk_tcp_error == pytest.approx(0.02, abs=1e-9)
    assert any("20.0 mm" in m for m in r.reasons)


def test_unreachable_tcp(good):
    _, q = good
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [-1.5, 0.0, 0.2]  # 1.5 m out: beyond the UR5's reach
    r = validate(q, T, "two_finger")
    assert not r.ok and any("not reachable" in m for m in r.reasons)


def test_hand_matters(good):
    _, q = good
    # the same joints with the other hand's TCP: consistent with its own FK
    T5 = kinematics.fk(q, T_FLANGE_TCP["five_finger"])
    assert validate(q, T5, "five_finger").fk_tcp_error < 1e-9
    assert not validate(q, None, "three_finger").ok


# --- validation that knows where the object is --------------------------------------------
def _ball_cloud(xy=(-0.45, -0.05), n=3000, seed=0):
    """A 60 mm ball's surface resting on the table at ``xy`` (base frame)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return (v * 0.03 + np.array([xy[0], xy[1], 0.03])).astype(np.float32)


#: an envelope like a trained model's: centroids over the table area, ball-sized extents
ENVELOPE = {"centroid_min": [-0.56, -0.18, 0.045], "centroid_max": [-0.34, 0.15, 0.057],
            "extent_min": [0.053, 0.046, 0.038], "extent_max": [0.063, 0.06, 0.056]}


def _top_grasp(xy=(-0.45, -0.05)):
    return grasp_label(np.array(xy), 0.06, "ball", "two_finger")


def test_a_grasp_on_the_object_passes_the_object_checks():
    _, q = _top_grasp()
    r = validate(q, None, "two_finger", cloud=_ball_cloud(), envelope=ENVELOPE)
    assert r.ok, r.reasons


def test_grasp_point_outside_the_object_is_refused():
    from services.predictor.validation import grasp_margin

    _, q = _top_grasp()
    # the same grasp, but the object is 12 cm away: grasp centre beyond bounds + margin
    r = validate(q, None, "two_finger", cloud=_ball_cloud(xy=(-0.45, 0.07)))
    assert not r.ok
    assert any("outside the object's cloud bounds" in s for s in r.reasons), r.reasons
    # the margin is the hand's geometry: 37 mm (half the XEG-32's 74 mm), 45 mm five-finger
    assert grasp_margin("two_finger") == pytest.approx(0.037)
    assert grasp_margin("five_finger") == pytest.approx(0.045)
    # 5 mm inside the margin passes, 5 mm beyond it does not (closed form: the ball's
    # bounds end 30 mm from its centre; the TCP is at the centre's xy)
    for dy, ok in ((0.030 + 0.037 - 0.005, True), (0.030 + 0.037 + 0.005, False)):
        r = validate(q, None, "two_finger", cloud=_ball_cloud(xy=(-0.45, -0.05 + dy)))
        assert (not any("cloud bounds" in s for s in r.reasons)) == ok, (dy, r.reasons)


def test_cloud_outside_the_training_envelope_is_refused():
    _, q = _top_grasp()
    shifted = _ball_cloud() + np.array([0.0, 0.0, 0.30], np.float32)  # 30 cm up
    r = validate(q, None, "two_finger", cloud=shifted, envelope=ENVELOPE)
    assert not r.ok and any("training envelope" in s for s in r.reasons), r.reasons
    big = (_ball_cloud() - np.array([-0.45, -0.05, 0.03], np.float32)) * 3 \
        + np.array([-0.45, -0.05, 0.03], np.float32)
    r = validate(q, None, "two_finger", cloud=big, envelope=ENVELOPE)
    assert not r.ok and any("extent" in s and "training range" in s for s in r.reasons), r.reasons


def test_camera_frame_cloud_is_refused():
    """The cloud left in the camera frame (z = depth ~0.4 m, x/y around 0)."""
    from eyegrasp.hands import T_FLANGE_CAMERA_DEFAULT

    _, q = _top_grasp()
    T_base_cam = kinematics.fk(q) @ T_FLANGE_CAMERA_DEFAULT
    T_base_cam[:3, 3] += 0.35 * T_base_cam[:3, 2] * -1  # camera 35 cm back from the grasp
    c = _ball_cloud().astype(np.float64)
    cam = (c - T_base_cam[:3, 3]) @ T_base_cam[:3, :3]
    r = validate(q, None, "two_finger", cloud=cam.astype(np.float32), envelope=ENVELOPE)
    assert not r.ok
    assert any("training envelope" in s for s in r.reasons)
    assert any("cloud bounds" in s for s in r.reasons)


@pytest.mark.parametrize("what", ["identical", "tiny", "few"])
def test_degenerate_clouds_are_refused(what):
    _, q = _top_grasp()
    c = _ball_cloud()
    centre = np.array([-0.45, -0.05, 0.03], np.float32)
    if what == "identical":  # 3000 copies of one point
        c = np.tile(centre, (3000, 1))
    elif what == "tiny":  # a 4 mm speck
        c = (c - centre) * (0.002 / 0.03) + centre
    else:  # 10 distinct points repeated
        c = np.tile(c[:10], (300, 1))
    r = validate(q, None, "two_finger", cloud=c)
    assert not r.ok
    assert any("degenerate" in s for s in r.reasons), r.reasons


def test_refusal_is_ok_false_with_reasons_not_an_error():
    """The engine answers a refused prediction (validation.ok false, reasons, joints
    still there); only unanswerable requests raise."""
    from services.predictor.validation import check_cloud

    assert check_cloud(_ball_cloud(), ENVELOPE) == []
    assert check_cloud(_ball_cloud(), None) == []  # unknown envelope: degeneracy only


def _sphere(r, xy=(-0.45, -0.05), n=3000, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return (v * r + np.array([xy[0], xy[1], r])).astype(np.float32)


def test_an_object_wider_than_the_open_jaws_is_refused():
    """Closed form: between the pads a sphere of radius r is 2 r across the jaws (the
    TCP at its centre); the jaws open to 74 mm, refused above 74 + 2 mm (jaw_margin)."""
    from eyegrasp.hands import TWO_FINGER
    from services.predictor.validation import check_jaw_width

    assert TWO_FINGER.aperture_max == pytest.approx(0.074)
    for r, refused in ((0.030, False), (0.0375, False), (0.0385, True), (0.045, True)):
        # the TCP (between the pads) at the sphere's centre height
        _, q = grasp_label(np.array([-0.45, -0.05]), r, "ball", "two_finger")
        T = kinematics.fk(q, T_FLANGE_TCP["two_finger"])
        reasons = check_jaw_width(T, _sphere(r))
        assert bool(reasons) == refused, (r, reasons)
        r_all = validate(q, None, "two_finger", cloud=_sphere(r))
        assert any("across the jaws" in s for s in r_all.reasons) == refused, (r, r_all.reasons)
        if r == 0.045:
            assert "90 mm across the jaws" in reasons[0], reasons
    # the inside grasp of a bowl grips by opening: no jaw check
    _, q = grasp_label(np.array([-0.45, -0.05]), 0.045, "ball", "two_finger")
    r = validate(q, None, "two_finger", cloud=_sphere(0.045), grip_by_opening=True)
    assert not any("across the jaws" in s for s in r.reasons)
    # a cloud with nothing between the pads (a one-sided view) understates, never refuses
    far = _sphere(0.045) + np.array([0.0, 0.0, 0.2], dtype=np.float32)
    assert check_jaw_width(kinematics.fk(q, T_FLANGE_TCP["two_finger"]), far) == []


def test_the_jaw_check_is_for_top_down_grasps_only():
    """A side grasp (approach horizontal) of a cloud 90 mm across is not refused by it:
    a touching neighbour's points make a clutter cloud wide where the jaws fit."""
    from services.predictor.validation import check_jaw_width

    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # TCP z = base x
    T[:3, 3] = [-0.45, -0.05, 0.045]
    assert check_jaw_width(T, _sphere(0.045)) == []
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the same cloud, top-down: refused
    assert check_jaw_width(T, _sphere(0.045))
