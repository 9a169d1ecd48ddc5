"""The open-hand volume of eyegrasp.hands.open_hand_shapes (what the predictor's
clearance check tests neighbouring objects against) covers the simulator's hand: every
collision geom of the open hand, the camera housing and the wrist-3 link, sampled on its
surface, lies inside the shapes grown by 1 mm, and the shapes are not much bigger than
the geoms (no box corner further than 20 mm from a sampled geom point)."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from eyegrasp import hands, kinematics


def _surface_points(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> np.ndarray:
    """Points on the surface of geom ``g`` (box corners and face centres; capsule and
    cylinder rings at both ends and the middle), world frame."""
    size = m.geom_size[g]
    R = d.geom_xmat[g].reshape(3, 3)
    c = d.geom_xpos[g]
    t = int(m.geom_type[g])
    local: list[np.ndarray] = []
    if t == int(mujoco.mjtGeom.mjGEOM_BOX):
        for sgn in itertools.product((-1.0, 0.0, 1.0), repeat=3):
            if any(sgn):
                local.append(np.array(sgn) * size)
    elif t in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        r, h = size[0], size[1]
        for z in (-h, 0.0, h):
            for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):
                local.append(np.array([r * np.cos(a), r * np.sin(a), z]))
        if t == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
            local += [np.array([0.0, 0.0, h + r]), np.array([0.0, 0.0, -h - r])]
    else:
        pytest.fail(f"geom type {t} not handled")
    return c + np.array(local) @ R.T


@pytest.mark.parametrize("hand", ["two_finger", "five_finger"])
def test_open_hand_shapes_cover_the_sim_hand(world, hand):
    world.reset(seed=0, object="ball", hand=hand)  # the hand starts open
    m, d = world.model, world.data
    T_f = kinematics.fk(d.qpos[world._arm_qadr].copy())
    R, p0 = T_f[:3, :3], T_f[:3, 3]
    hand_root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
    wanted = []
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        b = m.geom_bodyid[g]
        while b > 0 and b != hand_root:
            b = m.body_parentid[b]
        if m.geom_contype[g] and (b == hand_root or name in ("camera_housing", "link6_0")):
            wanted.append(g)
    assert len(wanted) >= (5 if hand == "two_finger" else 18)
    shapes = hands.open_hand_shapes(hand)
    pts_all = []
    for g in wanted:
        pts = (_surface_points(m, d, g) - p0) @ R  # flange frame
        pts_all.append(pts)
        inside = hands.points_in_shapes(pts, shapes, margin=0.001)
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        assert inside.all(), f"{name}: {np.round(pts[~inside], 4).tolist()} outside the shapes"
    # not much bigger: the shapes' box corners lie within 20 mm of a geom's surface point
    # (a box round the wrist cylinder: its corners 13 mm off it, and the samples are sparse)
    pts_all = np.concatenate(pts_all)
    for sh in shapes:
        if sh.kind == "box":
            corners = np.array([np.asarray(sh.centre) + np.array(s) * np.asarray(sh.half)
                                for s in itertools.product((-1.0, 1.0), repeat=3)])
            dist = np.linalg.norm(corners[:, None] - pts_all[None], axis=2).min(axis=1)
            assert dist.max() < 0.020, (sh.name, dist.max())


def test_points_in_shapes_box_and_capsule():
    box = hands.HandShape("b", "box", centre=(0.0, 0.0, 0.0), half=(0.01, 0.02, 0.03))
    cap = hands.HandShape("c", "capsule", a=(0.0, 0.0, 0.1), b=(0.0, 0.0, 0.2), radius=0.01)
    p = np.array([[0.0099, 0.0, 0.0], [0.0101, 0.0, 0.0], [0.0, 0.0, 0.2099], [0.0, 0.0, 0.2101],
                  [0.0099, 0.0, 0.15], [0.0, 0.0101, 0.15]])
    np.testing.assert_array_equal(hands.points_in_shapes(p, (box, cap)),
                                  [True, False, True, False, True, False])
    # a margin grows every shape by that much
    np.testing.assert_array_equal(hands.points_in_shapes(p, (box, cap), margin=0.0005),
                                  [True, True, True, True, True, True])
    with pytest.raises(ValueError):
        hands.open_hand_shapes("three_finger")
