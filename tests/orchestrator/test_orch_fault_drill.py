"""Fault drill across processes: a service killed mid-trial -> that trial is recorded
failed with the reason, the arm is stopped, the supervisor restarts the service, the
series continues; the run folder is complete (no half-written files)."""

from __future__ import annotations

import csv
import re
import socket
from pathlib import Path

import pytest

from eyegrasp.config import load_config
from orchestrator.options import orchestrator_options
from orchestrator.series import RunFolder, SimCellRun, run_series, series_specs
from orchestrator.supervisor import group_alive
from orchestrator.trial import TrialOptions

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.process, pytest.mark.sim, pytest.mark.slow]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_config(tmp: Path) -> Path:
    text = (ROOT / "configs" / "sim_cell.toml").read_text()
    text = re.sub(r"127\.0\.0\.1:(50\d\d\d|74\d\d)", lambda m: f"127.0.0.1:{free_port()}", text)
    text = text.replace('name = "sim"', 'name = "drill"', 1)
    text = text.replace('run_dir = "runs"', f'run_dir = "{tmp / "runs"}"')
    p = tmp / "cell.toml"
    p.write_text(text)
    return p


class KillOnClose:
    """Wraps a cell: in trial ``victim_trial`` the gripper process is SIGKILLed just
    before the CLOSE command goes out (mid-trial, arm at the grasp pose)."""

    def __init__(self, cell, supervisor, victim: str) -> None:
        self._cell, self._sup, self._victim = cell, supervisor, victim
        self.armed = False
        self.killed_pid = 0

    def __getattr__(self, name: str):
        return getattr(self._cell, name)

    def gripper_close(self, force, *, timeout):
        if self.armed:
            self.armed = False
            self.killed_pid = self._sup.kill(self._victim)
            from orchestrator.supervisor import wait_pid_exit
            wait_pid_exit(self.killed_pid, 10)
        return self._cell.gripper_close(force, timeout=timeout)


def test_kill_gripper_mid_trial_then_the_series_continues(tmp_path: Path) -> None:
    cfg = load_config(sim_config(tmp_path))
    opts = orchestrator_options(cfg)
    names = ["sim", "arm", "gripper", "perception"]
    specs = series_specs(3, ["ball"], ["two_finger"], ["oracle"], 10, depth_noise=False)
    run_dir = tmp_path / "run"
    with SimCellRun(cfg, opts, run_dir, names, echo=False) as run:
        cell = KillOnClose(run.cell, run.supervisor, "gripper")

        def chaos(index: int) -> None:
            cell.armed = index == 1
        rep = run_series(specs, cell, TrialOptions(machine=opts.machine()),
                         RunFolder(run_dir, images=False), supervisor=run.supervisor,
                         recover_timeout=120, required=names, progress=False, chaos=chaos)
        status = run.supervisor.status()
        groups = [s["pgid"] for s in status.values()]
    assert not rep.aborted
    r0, r1, r2 = rep.results
    assert r1.final_state == "fault" and r1.failed_state == "close"
    assert "gripper.Close" in r1.reason and "UNAVAILABLE" in r1.reason
    assert r1.arm_stopped is True
    assert status["gripper"]["restarts"] == 1 and status["gripper"]["phase"] == "serving"
    assert r2.final_state in ("done", "failed"), r2.reason  # the series went on, cell healthy
    assert r2.failed_state != "close" and "UNAVAILABLE" not in r2.reason
    rows = list(csv.DictReader((run_dir / "trials.csv").open()))
    assert [row["final_state"] for row in rows] == [r0.final_state, "fault", r2.final_state]
    assert not list(run_dir.rglob("*.tmp"))
    assert not any(group_alive(g) for g in groups)
