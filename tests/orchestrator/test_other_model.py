"""The generic ``other`` models (models/README.md "The class other"): the shipped
registry has one per hand, trained on the parametric boxes, cans and mugs only, and a
trial asked to pick ``any`` object takes the model of the class the learned detector
reports, ``other`` included (Table 6's "pick any" rows, docs/results.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_the_registry_ships_an_other_model_per_hand_trained_on_boxes_cans_and_mugs() -> None:
    from services.predictor.checkpoint import read_checkpoint

    reg = json.loads((ROOT / "models" / "registry.json").read_text())
    other = {(m["kind"], m["hand"]): m for m in reg["models"] if m["object_class"] == "other"}
    assert {("min_pnet", "two_finger"), ("cnn", "five_finger")} <= set(other)
    # they are what the registry's preference picks for `other`: its first kind per hand
    assert reg["defaults"]["two_finger"][0] == "min_pnet" and reg["defaults"]["five_finger"][0] == "cnn"
    for (kind, hand), m in other.items():
        payload, sha = read_checkpoint(ROOT / "models" / m["checkpoint"])
        assert sha == m["sha256"]
        assert (payload["kind"], payload["object_class"], payload["hand"]) == (kind, "other", hand)
        assert payload["dataset_hash"] == m["dataset_hash"]


@pytest.mark.sim
def test_pick_any_of_a_held_out_can_is_grasped_by_the_other_model() -> None:
    """A held-out can alone on the table, the pipeline asked for ``any`` object: the
    learned detector reports ``other`` and the five-finger ``other`` CNN answers (never
    the oracle, never a model of another class)."""
    from eyegrasp.config import load_config
    from orchestrator.cell import TrialSpec
    from orchestrator.local import LocalCell
    from orchestrator.options import orchestrator_options
    from orchestrator.trial import TrialOptions, run_trial

    cfg = load_config(ROOT / "configs" / "sim_cell.toml")
    opts = orchestrator_options(cfg)
    topts = TrialOptions(machine=opts.machine(), reset_timeout=opts.reset_timeout,
                         judge_timeout=opts.judge_timeout)
    spec = TrialSpec(0, 3, "can", "five_finger", pick="any", instance=1004)
    assert spec.pick_class is None and spec.object_class == "other"
    local = LocalCell(cfg, ["sim", "perception", "predictor"], direct_sim=True,
                      options={"perception": {"publish": False}})
    with local as cell:
        r = run_trial(spec, cell, topts)
    assert r.detector == "learned", (r.final_state, r.reason)
    assert r.source.startswith("cnn/other/five_finger/"), (r.source, r.reason)
    assert r.grasp is not None
