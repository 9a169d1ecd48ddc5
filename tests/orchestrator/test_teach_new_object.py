"""docs/new_object.md and Table 6's mesh objects (issue 14): the generated meshes of
``assets/meshes/`` parse, have the documented sizes and classes, are watertight and
up to date with ``scripts/make_meshes.py``; and a trial of an ``other``-class user
object whose (class, hand) has no model in the registry (the shipped one less its
generic ``other`` models) ends with a "no model" failure of the pick, not a fault."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from orchestrator.objects_file import load_objects_file

ROOT = Path(__file__).resolve().parents[2]
MESHES = ROOT / "assets" / "meshes"

#: name -> (class, mass kg, extents after up + scale: x, y, z in mm), as documented in
#: assets/meshes/README.md and docs/new_object.md
DOCUMENTED = {
    "jar": ("bottle", 0.35, (70.0, 70.0, 110.0)),
    "salad_bowl": ("bowl", 0.30, (150.0, 150.0, 60.0)),
    "lemon": ("ball", 0.12, (75.0, 60.0, 57.0)),
    "toy_block": ("other", 0.08, (50.0, 50.0, 50.0)),
}


def _make_meshes():
    spec = importlib.util.spec_from_file_location("make_meshes", ROOT / "scripts" / "make_meshes.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _objects() -> dict:
    objs = load_objects_file(MESHES / "objects.toml")
    assert sorted(objs) == ["jar", "lemon", "salad_bowl"]  # Table 6: three mesh objects
    toy = load_objects_file(MESHES / "toy_block.toml")
    assert sorted(toy) == ["toy_block"]
    return {**objs, **toy}


def _mm(u) -> np.ndarray:
    """The mesh's vertices as the sim places them: turned up, scaled, in mm."""
    from services.sim.objects import _read_mesh, _up_rotation

    v, f = _read_mesh(Path(u.mesh))
    return (v @ _up_rotation(u.up).T) * u.scale * 1000.0, f


def test_the_objects_files_parse_with_the_documented_classes_sizes_and_masses() -> None:
    import trimesh

    objs = _objects()
    assert set(objs) == set(DOCUMENTED)
    for name, (cls, mass, ext) in DOCUMENTED.items():
        u = objs[name]
        assert u.object_class == cls, name
        assert u.mass == pytest.approx(mass), name
        assert u.scale == 0.001, name  # the files are in millimetres
        v, f = _mm(u)
        np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0), ext, atol=0.6, err_msg=name)
        m = trimesh.Trimesh(v, f, process=True)
        assert m.is_watertight and m.volume > 0, name
        assert Path(u.mesh).stat().st_size < 300_000, name
    # the lemon fits the two-finger hand (42-74 mm) across both narrow axes
    lem = DOCUMENTED["lemon"][2]
    assert 42 < min(lem[:2]) < 74 and 42 < lem[2] < 74
    # the jar's side grasp (45 % of the height): its body, below the lid, is 68 mm
    # across, within the two-finger hand's 74 mm opening
    v, _ = _mm(objs["jar"])
    v = v - np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2,
                      v[:, 2].min()])
    body = v[v[:, 2] < 95.0]
    assert 2 * np.hypot(body[:, 0], body[:, 1]).max() == pytest.approx(68.0, abs=0.1)


def test_the_salad_bowl_is_hollow_with_the_documented_floor() -> None:
    """Rim 150 mm, 5 mm wall, inner floor 74 mm across with its top 13 mm above the
    table (where the oracle's inside grasp puts the fingertips 6 mm above): every
    horizontal cut between the floor and the rim is a ring, nothing inside it."""
    import trimesh

    v, f = _mm(_objects()["salad_bowl"])
    v = v - np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2,
                      v[:, 2].min()])
    m = trimesh.Trimesh(v, f, process=True)
    flare = np.arctan2(69.0 - 37.0, 60.0 - 13.0)  # the inner wall, from vertical
    assert 60.0 <= 2 * 37.0 <= 75.0
    for z in (13.5, 19.0, 30.0, 45.0, 59.5):
        cut = m.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
        r = np.hypot(cut.vertices[:, 0], cut.vertices[:, 1])
        inner = 37.0 + (z - 13.0) * np.tan(flare)
        assert r.min() == pytest.approx(inner, abs=0.3), z  # the hollow reaches the wall
        # the wall: 6 mm across horizontally = 5 mm across the wall
        assert r.max() - r.min() == pytest.approx(5.0 / np.cos(flare), abs=0.3), z
    below = m.section(plane_origin=[0.0, 0.0, 12.5], plane_normal=[0.0, 0.0, 1.0])
    assert below.bounds[1][0] - below.bounds[0][0] > 80.0  # the base is solid, one disc
    assert np.hypot(below.vertices[:, 0], below.vertices[:, 1]).min() > 40.0  # no inner ring


def test_the_committed_meshes_are_what_the_generator_writes() -> None:
    files = _make_meshes().build()
    assert sorted(files) == ["jar.obj", "lemon.obj", "salad_bowl.obj", "toy_block.obj"]
    for fname, data in files.items():
        assert (MESHES / fname).read_bytes() == data, f"{fname}: rerun scripts/make_meshes.py"
    assert _make_meshes().build() == files  # deterministic


@pytest.mark.sim
@pytest.mark.parametrize("model", ["default", "obb"])  # "no model for ..." / "no obb for ..."
def test_an_other_object_without_a_model_fails_the_pick_with_no_model(model: str, tmp_path: Path) -> None:
    """A registry with no (other, two_finger) model (the shipped one without its generic
    ``other`` models, models/README.md): the trial reaches the predictor (ground-truth
    perception) and ends 'failed' with 'no model: ...'. (A series -- eyegrasp eval --
    switches such trials to the oracle before it starts; this is the trial itself, as
    eyegrasp clear and the machine run it.)"""
    import json

    from eyegrasp.config import load_config
    from orchestrator.cell import TrialSpec
    from orchestrator.local import LocalCell
    from orchestrator.options import orchestrator_options
    from orchestrator.trial import TrialOptions, run_trial

    cfg = load_config(ROOT / "configs" / "sim_cell.toml")
    opts = orchestrator_options(cfg)
    topts = TrialOptions(machine=opts.machine(), reset_timeout=opts.reset_timeout,
                         judge_timeout=opts.judge_timeout)
    user = _objects()["toy_block"]
    spec = TrialSpec(0, 3, "toy_block", "two_finger", model=model, user=user)
    reg = json.loads((ROOT / "models" / "registry.json").read_text())
    reg["models"] = [dict(m, checkpoint=str(ROOT / "models" / m["checkpoint"]))
                     for m in reg["models"] if m["object_class"] != "other"]
    (tmp_path / "registry.json").write_text(json.dumps(reg))
    local = LocalCell(cfg, ["sim", "perception", "predictor"], direct_sim=True,
                      options={"perception": {"publish": False, "detector": "ground_truth"},
                               "predictor": {"registry": str(tmp_path / "registry.json")}})
    with local as cell:
        r = run_trial(spec, cell, topts)
    assert r.final_state == "failed", (r.final_state, r.failed_state, r.reason)
    assert r.reason.startswith("no model:"), r.reason
    assert "other" in r.reason
    assert not r.grasp_success and not r.place_success
    assert r.cloud is not None and len(r.cloud) > 0  # it was perceived: the model is missing
