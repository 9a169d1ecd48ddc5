"""The oracle's place of tall objects (issue 14): a low release, backing out along a side
grasp's approach before rising, and more side-wrap approaches for the five-finger hand."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim import mjcf
from services.sim.evaluate_oracle import trial
from services.sim.oracle import PLACE_DROP, PLACE_DROP_TOP, RELEASE_BACKOFF, RETREAT_RISE, plan_grasp


def _planned(world, obj: str, hand: str, seed: int):
    scene = world.reset(seed=seed, object=obj, hand=hand)
    world.movej(scene.observe_q, speed=1.4, acceleration=2.0)
    return plan_grasp(world, "target", hand)


@pytest.mark.parametrize("hand", ["two_finger", "five_finger"])
def test_side_grasp_releases_low_and_backs_out_before_rising(world, hand):
    p = _planned(world, "spray_bottle", hand, 0)
    assert p.strategy in ("side", "side-wrap")
    # the object arrives PLACE_DROP above the height it was picked from (both on the table)
    assert p.T_place[2, 3] - p.T_grasp[2, 3] == pytest.approx(PLACE_DROP, abs=1e-9)
    approach = p.T_place[:3, 2]
    assert abs(approach[2]) < 0.5
    np.testing.assert_allclose(p.T_release_back[:3, 3], p.T_place[:3, 3] - RELEASE_BACKOFF * approach,
                               atol=1e-9)
    np.testing.assert_allclose(p.T_retreat[:2, 3], p.T_release_back[:2, 3], atol=1e-9)
    assert p.T_retreat[2, 3] == pytest.approx(p.T_place_above[2, 3] + RETREAT_RISE, abs=1e-9)


def test_top_down_grasp_rises_straight_up(world):
    p = _planned(world, "ball", "five_finger", 0)
    assert p.strategy == "top-down" and p.T_release_back is None
    assert p.T_place[2, 3] - p.T_grasp[2, 3] == pytest.approx(PLACE_DROP_TOP, abs=1e-9)
    assert p.T_retreat[2, 3] > p.T_place[2, 3] + 0.1


@pytest.mark.parametrize("hand,seed", [("two_finger", 0), ("two_finger", 1), ("five_finger", 4),
                                       ("five_finger", 5)])
def test_spray_bottle_stands_in_the_place_area(world, hand, seed):
    """Scenes that failed before: the open jaws rising along the bottle caught its
    trigger head (two-finger 0, five-finger 5: "still in the hand"), the bottle dropped
    from 2 cm toppled (two-finger 1), no radial side-wrap was reachable (five-finger 4)."""
    row = trial(world, "spray_bottle", hand, seed)
    assert row["place_success"], row["reason"]
    b = world._obj_body["target"]
    assert world.data.xmat[b].reshape(3, 3)[2, 2] > 0.98  # upright
    assert world.data.xipos[b][2] < mjcf.TABLE_HEIGHT + 0.12  # on the table


def test_fallback_candidates_are_planned_only_when_the_first_tier_has_none(world, monkeypatch):
    """Where no first-tier grasp is reachable (a neighbour in the way, the edge of the
    reach) the planner tries the fallback tier (more turns about the bottle's axis, two
    more heights); with neither, the refusal names the strategy."""
    from eyegrasp.errors import FailedPrecondition
    from services.sim import oracle

    first = _planned(world, "bottle", "five_finger", 2)  # the first tier plans this scene
    real = oracle._candidates
    tiers: list[int] = []

    def no_first_tier(w, name, hand, tier=0):
        tiers.append(tier)
        strategy, cands, force, by_opening = real(w, name, hand, tier)
        return strategy, (cands if tier else []), force, by_opening

    monkeypatch.setattr(oracle, "_candidates", no_first_tier)
    p = plan_grasp(world, "target", "five_finger")
    assert tiers == [0, 1]
    fallback = real(world, "target", "five_finger", 1)[1]
    assert first.strategy == "side-wrap"
    assert not any(np.allclose(first.T_grasp, T, atol=1e-9) for T, _ in fallback)
    assert any(np.allclose(p.T_grasp, T, atol=1e-9) for T, _ in fallback)
    # the fallback's grasps: more turns and heights than the first tier's
    assert len(fallback) > len(real(world, "target", "five_finger", 0)[1])

    monkeypatch.setattr(oracle, "_candidates", lambda w, name, hand, tier=0: (
        "side-wrap", [], 0.9, False))
    with pytest.raises(FailedPrecondition, match="no reachable side-wrap grasp"):
        plan_grasp(world, "target", "five_finger")


def test_strategies_without_a_fallback_tier_have_no_fallback_candidates(world):
    from services.sim import oracle

    world.reset(seed=0, object="bowl", hand="two_finger")
    assert oracle._candidates(world, "target", "two_finger", 1)[1] == []
    assert oracle._candidates(world, "target", "two_finger", 0)[1]


def test_side_approaches_first_tier_and_fallback():
    """The first tier is the grasp height only, radial and turned +-0.35, +-0.7, +-1.05
    rad about the axis, in that order (what the tables' oracle rows were planned with);
    the fallback: 0.7 and 1.35 x the height above the table, each with +-1.4 rad too."""
    from services.sim import oracle

    T = np.eye(4)
    T[:3, 3] = [0.4, -0.3, mjcf.TABLE_HEIGHT]
    radial = np.array([0.8, -0.6, 0.0])
    z = mjcf.TABLE_HEIGHT + 0.05
    first = oracle._side_approaches(T, radial, z, 0)
    turns = (0.0, 0.35, -0.35, 0.7, -0.7, 1.05, -1.05)
    assert len(first) == len(turns)
    for (p, a), t in zip(first, turns, strict=True):
        np.testing.assert_allclose(p, [0.4, -0.3, z], atol=1e-12)
        c, s = np.cos(t), np.sin(t)
        np.testing.assert_allclose(a, [c * 0.8 + s * 0.6, s * 0.8 - c * 0.6, 0.0], atol=1e-12)
    fb = oracle._side_approaches(T, radial, z, 1)
    assert len(fb) == 2 * 9
    heights = sorted({round(float(p[2] - mjcf.TABLE_HEIGHT), 9) for p, _ in fb})
    assert heights == [pytest.approx(0.035), pytest.approx(0.0675)]
    assert max(abs(np.arctan2(np.cross(radial, a)[2], radial @ a)) for _, a in fb) == \
        pytest.approx(1.4, abs=1e-9)


def test_in_clutter_a_grasp_clear_of_the_neighbours_wins_over_a_cheaper_blocked_one(world, monkeypatch):
    """Scene five-finger seed 20, a bottle with three distractors: the candidate of least
    joint travel touches a neighbour on its way in or up; the plan is one whose open
    hand is clear of every neighbour from the pre-grasp to the lift."""
    from services.sim import oracle

    scene = world.reset(seed=20, object="bottle", hand="five_finger", distractors=3)
    world.movej(scene.observe_q, speed=1.4, acceleration=2.0)
    p = plan_grasp(world, "target", "five_finger")
    assert oracle._path_clear(world, p.pregrasp_q, p.grasp_q, 8, 1.0, neighbours_of="target")
    assert oracle._path_clear(world, p.grasp_q, p.lift_q, 8, 1.0, neighbours_of="target")
    # the old rule (least joint travel, neighbours not looked at) plans a blocked one
    real = oracle._path_clear

    def blind(w, qa, qb, n=16, upto=1.0, neighbours_of=None):
        return True if neighbours_of is not None else real(w, qa, qb, n, upto)

    monkeypatch.setattr(oracle, "_path_clear", blind)
    cheap = plan_grasp(world, "target", "five_finger")
    assert not (real(world, cheap.pregrasp_q, cheap.grasp_q, 8, 1.0, neighbours_of="target")
                and real(world, cheap.grasp_q, cheap.lift_q, 8, 1.0, neighbours_of="target"))
    assert not np.allclose(cheap.T_grasp, p.T_grasp)


@pytest.mark.parametrize("tier", [0, 1])
def test_five_finger_side_wraps_stay_within_the_clockwise_limit(world, tier):
    """No five-finger side-wrap of a bottle is planned with its approach more than
    ``FiveFingerSpec.side_min_offset`` (-43 deg) clockwise of the radial (seen from
    above); the counter-clockwise turns and the radial one all are. The two-finger side
    grasps keep every turn."""
    from eyegrasp import hands
    from services.sim import oracle

    world.reset(seed=3, object="bottle", hand="five_finger")
    _, cands, _, _ = oracle._candidates(world, "target", "five_finger", tier)
    b = world._obj_body["target"]
    centre = world.data.xpos[b]
    radial = np.array([centre[0], centre[1], 0.0]) / np.linalg.norm(centre[:2])
    offsets = sorted({round(float(np.degrees(np.arctan2(radial[0] * a[1] - radial[1] * a[0], radial @ a))), 3)
                      for _T, a in cands})
    limit = np.degrees(hands.FIVE_FINGER.side_min_offset)
    assert min(offsets) >= limit - 1e-6 and 0.0 in offsets
    expect = {0.0, 20.05, -20.05, 40.11, -40.11, 60.16}
    expect |= {80.21} if tier else set()
    assert {round(o, 2) for o in offsets} == expect, offsets
