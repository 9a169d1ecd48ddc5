"""Parametric object instances (services/sim/instances.py) and the clutter of a Reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eyegrasp import hands
from eyegrasp.errors import InvalidArgument
from eyegrasp.v1 import common_pb2
from services.sim import mjcf
from services.sim.core import ObjectRequest
from services.sim.instances import (
    GENERATORS,
    HELDOUT_INSTANCES,
    SPLITS,
    TRAIN_INSTANCES,
    is_known,
    make_instance,
    parse_instance,
    resolve_object,
)
from services.sim.objects import Geom, ObjectModel
from services.sim.scene import MAX_DISTRACTORS, footprint_radius

pytestmark = pytest.mark.sim


def _piece(o: ObjectModel, i: int) -> Geom:
    return o.geoms[i]


def test_an_instance_is_a_function_of_class_and_number():
    a, b = make_instance("bottle", 7), make_instance("bottle", 7)
    assert a == b
    assert make_instance("bottle", 8).geoms != a.geoms
    assert a.catalogue == "bottle@7" and a.object_class == common_pb2.OBJECT_CLASS_BOTTLE
    assert resolve_object("bowl@1003") == make_instance("bowl", 1003)
    assert resolve_object("ball").catalogue == "ball"


def test_the_split_is_fixed_and_disjoint():
    assert len(TRAIN_INSTANCES) >= 30 and len(HELDOUT_INSTANCES) >= 20
    assert not set(TRAIN_INSTANCES) & set(HELDOUT_INSTANCES)
    assert 0 not in TRAIN_INSTANCES + HELDOUT_INSTANCES
    assert SPLITS["reference"] == (0,)


def test_the_orchestrator_names_the_same_split():
    from orchestrator.cell import INSTANCE_SPLITS
    from orchestrator.cell import MAX_DISTRACTORS as ORCH_MAX

    assert INSTANCE_SPLITS == SPLITS
    assert ORCH_MAX == MAX_DISTRACTORS


@pytest.mark.parametrize("k", TRAIN_INSTANCES + HELDOUT_INSTANCES)
def test_instances_stay_in_the_ranges_the_hands_can_hold(k):
    ap_lo, ap_hi = hands.TWO_FINGER.aperture_min, hands.TWO_FINGER.aperture_max
    b = make_instance("bottle", k)
    body = _piece(b, 0)
    assert body.type == "cylinder"
    assert ap_lo + 0.008 <= 2 * body.size[0] <= ap_hi - 0.004  # the jaws close on the body
    assert b.size[2] == pytest.approx(sum(2 * g.size[1] for g in b.geoms))  # stacked pieces
    assert 0.15 <= b.mass <= 0.40
    w = make_instance("bowl", k)
    assert 0.060 <= w.radius <= 0.080 and 0.050 <= w.height <= 0.070
    floor = _piece(w, 1)
    assert floor.pos[2] + floor.size[1] == pytest.approx(0.013)  # the inside grasp's floor
    assert 0.036 <= floor.size[0] <= 0.042
    ball = make_instance("ball", k)
    assert ap_lo + 0.01 <= 2 * ball.radius <= ap_hi - 0.002
    assert ball.size[2] == pytest.approx(ball.height)


def test_instances_vary_across_the_split():
    radii = [make_instance("bottle", k).radius for k in TRAIN_INSTANCES]
    assert max(radii) - min(radii) > 0.005  # not one object forty times
    heights = [make_instance("bowl", k).height for k in TRAIN_INSTANCES]
    assert max(heights) - min(heights) > 0.01


@pytest.mark.parametrize("bad", ["bottle@", "bottle@x", "bottle@0", "bottle@-3", "spray@2",
                                 "bottle@1000000"])
def test_malformed_instance_names_are_refused(bad):
    with pytest.raises(InvalidArgument):
        parse_instance(bad)
    assert not is_known(bad)
    with pytest.raises(InvalidArgument):
        resolve_object(bad)


def test_footprint_radius_from_the_pieces():
    o = ObjectModel("t", 0, 0.1, (Geom("cylinder", (0.03, 0.05), (0.01, 0.0, 0.05)),),
                    (0.08, 0.06, 0.1))
    assert footprint_radius(o) == pytest.approx(0.04)  # offset 1 cm + radius 3 cm
    box = ObjectModel("b", 0, 0.1, (Geom("box", (0.03, 0.04, 0.05), (0.0, 0.0, 0.05)),),
                      (0.06, 0.08, 0.1))
    # the footprint's half diagonal bounds the box at any yaw
    assert footprint_radius(box) == pytest.approx(0.05)


def test_reset_with_an_instance_and_clutter(world):
    s = world.reset(seed=4, object="bottle@1004", hand="two_finger", distractors=MAX_DISTRACTORS)
    assert s.objects[0].name == "target" and s.objects[0].catalogue == "bottle@1004"
    assert len(s.objects) == 1 + MAX_DISTRACTORS
    assert all(o.object_class != common_pb2.OBJECT_CLASS_BOTTLE for o in s.objects[1:])
    with pytest.raises(InvalidArgument, match="distractors"):
        world.reset(seed=4, object="bottle", distractors=MAX_DISTRACTORS + 1)
    with pytest.raises(InvalidArgument, match="instance"):
        world.reset(seed=4, object="bottle@zz")


@pytest.mark.parametrize("target", ["bottle@1001", "bowl@1002", "ball@1003", "can@1004"])
def test_clutter_never_holds_the_target_class_and_objects_rest_apart(world, target):
    cls = resolve_object(target).object_class
    for seed in range(8):
        s = world.reset(seed=seed, object=target, hand="five_finger", distractors=4)
        others = s.objects[1:]
        assert len(others) == 4
        assert all(o.object_class != cls for o in others)
        t = s.objects[0]
        # nothing rests on the target: it stands where it was put, upright
        assert t.T_base_object[2, 2] > math.cos(math.radians(5))
        assert abs(t.T_base_object[2, 3] - mjcf.TABLE_HEIGHT) < 0.005
        lo, hi = mjcf.WORKSPACE_MIN[:2] - 0.01, mjcf.WORKSPACE_MAX[:2] + 0.01
        xy = np.array([o.T_base_object[:2, 3] for o in s.objects])
        assert np.all(xy >= lo) and np.all(xy <= hi)


def test_every_generator_compiles_in_a_scene(world):
    for kind in GENERATORS:
        for k in (1, 1001):
            name = f"{kind}@{k}"
            if kind in ("box", "can", "mug"):  # as the object of an explicit scene too
                world.reset(seed=1, spec=[ObjectRequest(name)], hand="two_finger")
            else:
                world.reset(seed=1, object=name, hand="two_finger")
            world.step(0.2)  # raises SimulationError on any MuJoCo warning
            o = world.object_states()[0]
            assert o.T_base_object[2, 2] > math.cos(math.radians(3)), name  # stands upright
