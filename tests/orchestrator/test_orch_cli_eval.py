"""`eyegrasp eval --soak N` end to end through processes: the run folder, the soak
report of every process, and nothing left running afterwards."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_orch_fault_drill import sim_config

from orchestrator.supervisor import group_alive

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.process, pytest.mark.sim, pytest.mark.slow]


def test_eval_soak_writes_the_run_folder_and_cleans_up(tmp_path: Path) -> None:
    cfg = sim_config(tmp_path)
    run_dir = tmp_path / "soak"
    proc = subprocess.run(
        [sys.executable, "-m", "orchestrator", "eval", "--config", str(cfg), "--soak", "3",
         "--objects", "ball", "--hands", "two_finger", "--run-dir", str(run_dir),
         "--no-images", "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    assert "| process | RSS before MiB |" in proc.stdout
    rows = list(csv.DictReader((run_dir / "trials.csv").open()))
    assert len(rows) == 3 and {r["model"] for r in rows} == {"oracle"}
    soak = json.loads((run_dir / "soak.json").read_text())
    assert set(soak["before"]) == {"sim", "arm", "gripper", "perception", "orchestrator"}
    for name, st in soak["after"].items():
        assert st["rss_mib"] > 0 and st["fds"] > 0, name
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["trials"] == 3 and (run_dir / "success.png").exists()
    logs = sorted(p.name for p in (run_dir / "logs").iterdir())
    assert logs == ["arm.log", "gripper.log", "perception.log", "sim.log"]
    pids = [int(st["pid"]) for n, st in soak["after"].items() if n != "orchestrator"]
    assert not any(group_alive(p) for p in pids)  # each service led its own group
    assert not (tmp_path / "runs" / "drill.up.json").exists()
