"""Instances and clutter in trial specs: --instances / --distractors of eval, demo, collect."""

from __future__ import annotations

import collections

import pytest

from orchestrator.cell import INSTANCE_SPLITS, MAX_DISTRACTORS, TrialSpec, instance_for
from orchestrator.collect import plan
from orchestrator.series import series_specs
from orchestrator.trial import CSV_FIELDS


def test_instances_follow_the_seed_so_paired_runs_see_the_same_objects():
    a = series_specs(40, ["bottle", "bowl"], ["two_finger"], ["min_pnet"], 0, per_cell=True,
                     instances="heldout")
    b = series_specs(40, ["bottle", "bowl"], ["five_finger"], ["cnn"], 0, per_cell=True,
                     instances="heldout")
    assert [(s.seed, s.object, s.instance) for s in a] == [(s.seed, s.object, s.instance) for s in b]
    held = set(INSTANCE_SPLITS["heldout"])
    assert all(s.instance in held for s in a)
    # 40 trials of an object cover all 20 held-out instances twice
    per = collections.Counter(s.instance for s in a if s.object == "bottle")
    assert set(per) == held and set(per.values()) == {2}


def test_reference_is_the_catalogue_object_and_unseen_objects_have_no_instances():
    specs = series_specs(3, ["ball", "doll"], ["two_finger"], ["oracle"], 7, per_cell=True,
                         instances="train")
    assert {s.instance for s in specs if s.object == "doll"} == {0}
    assert all(1 <= s.instance <= 40 for s in specs if s.object == "ball")
    ref = series_specs(3, ["ball"], ["two_finger"], ["oracle"], 7, per_cell=True)
    assert {s.instance for s in ref} == {0} and ref[0].sim_object == "ball"
    s = TrialSpec(0, 5, "bowl", "two_finger", instance=1003)
    assert s.sim_object == "bowl@1003" and s.object_class == "bowl"


def test_collect_covers_every_training_instance_of_every_cell():
    specs = plan(6 * 80, ["bottle", "bowl", "ball"], ["two_finger", "five_finger"], 1000,
                 instances="train", distractors=(0, 1, 2))
    by_cell = collections.defaultdict(set)
    for s in specs:
        by_cell[(s.object, s.hand)].add(s.instance)
    assert len(by_cell) == 6
    assert all(v == set(INSTANCE_SPLITS["train"]) for v in by_cell.values())
    assert collections.Counter(s.distractors for s in specs) == {0: 160, 1: 160, 2: 160}


@pytest.mark.parametrize("bad", [dict(instance=3, object="doll"), dict(instance=-1),
                                 dict(distractors=MAX_DISTRACTORS + 1), dict(distractors=-1)])
def test_bad_instances_and_clutter_are_refused(bad):
    kw = dict(index=0, seed=0, object="ball", hand="two_finger") | bad
    with pytest.raises(ValueError):
        TrialSpec(**kw)


def test_unknown_split_is_refused():
    with pytest.raises(ValueError, match="split"):
        instance_for("ball", "validation", 3)


def test_the_trial_csv_names_instance_and_clutter():
    assert {"instance", "distractors"} <= set(CSV_FIELDS)
    assert CSV_FIELDS.index("instance") == CSV_FIELDS.index("object") + 1


def test_boxes_cans_and_mugs_are_other_targets_as_instances_only():
    """The class ``other``'s training targets: parametric instances, no catalogue object."""
    specs = plan(3 * 40, ["box", "can", "mug"], ["two_finger"], 300000, instances="train")
    assert {s.object_class for s in specs} == {"other"}
    assert all(1 <= s.instance <= 40 for s in specs)
    assert {s.sim_object.split("@")[0] for s in specs} == {"box", "can", "mug"}
    with pytest.raises(ValueError, match="instances only"):
        TrialSpec(0, 0, "can", "two_finger")
    with pytest.raises(ValueError, match="instances only"):
        series_specs(2, ["mug"], ["two_finger"], ["oracle"], 0, per_cell=True)
