"""`eyegrasp up/status/down` as a user runs them, with the project's real services
(fake backends): up -> all SERVING -> kill one -> restarted -> down -> nothing left."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator.supervisor import group_alive, wait_pid_exit

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.process, pytest.mark.slow]
SERVICES = [n for n in ("arm", "gripper", "perception")
            if (ROOT / "services" / n / "__main__.py").exists()]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_config(tmp: Path) -> Path:
    text = (ROOT / "configs" / "fake_cell.toml").read_text()
    text = re.sub(r"127\.0\.0\.1:(50\d\d\d|75\d\d)", lambda m: f"127.0.0.1:{free_port()}", text)
    text = text.replace('name = "fake"', 'name = "fakeproc"')
    text = text.replace('run_dir = "runs"', f'run_dir = "{tmp / "runs"}"')
    text = text.replace("[services.arm]\n", "[services.arm]\noptions = { time_scale = 50.0 }\n")
    p = tmp / "cell.toml"
    p.write_text(text)
    return p


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orchestrator", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def state(tmp: Path) -> dict:
    return json.loads((tmp / "runs" / "fakeproc.up.json").read_text())


@pytest.mark.skipif(len(SERVICES) < 2, reason="needs at least two services with __main__")
def test_up_kill_restart_down(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    only = ",".join(SERVICES)
    up = cli("up", "--detach", "--config", str(cfg), "--only", only)
    assert up.returncode == 0, up.stderr + up.stdout
    try:
        st = cli("status", "--config", str(cfg), "--json")
        assert st.returncode == 0, st.stdout
        rows = json.loads(st.stdout)["services"]
        assert {n: r["health"] for n, r in rows.items()} == dict.fromkeys(SERVICES, "SERVING")
        s0 = state(tmp_path)
        groups = {n: s["pgid"] for n, s in s0["services"].items()}
        victim = SERVICES[-1]
        os.kill(s0["services"][victim]["pid"], signal.SIGKILL)
        assert wait_pid_exit(s0["services"][victim]["pid"], 10)
        sup = s0["supervisor_pid"]
        # the supervisor restarts it: wait on the health Watch streams until all SERVING
        st = cli("status", "--config", str(cfg), "--wait", "100")
        assert st.returncode == 0, st.stdout
        s1 = state(tmp_path)
        assert s1["services"][victim]["restarts"] == 1
        assert s1["services"][victim]["pid"] != s0["services"][victim]["pid"]
        groups[victim + "#2"] = s1["services"][victim]["pgid"]
        assert cli("status", "--config", str(cfg)).returncode == 0
        logs = cli("logs", "--config", str(cfg), victim, "-n", "200")
        assert logs.stdout.count("start #") == 2
    finally:
        down = cli("down", "--config", str(cfg))
    assert down.returncode == 0, down.stderr
    assert wait_pid_exit(sup, 10)
    for n, g in groups.items():
        assert not group_alive(g), f"{n} survived `eyegrasp down`"
    assert not (tmp_path / "runs" / "fakeproc.up.json").exists()
    assert cli("status", "--config", str(cfg)).returncode == 1


@pytest.mark.skipif(not SERVICES, reason="needs a service with __main__")
def test_foreground_up_stops_everything_on_sigint(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator", "up", "--config", str(cfg),
                             "--only", SERVICES[0]], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:  # wait for the readiness line
            if "is up" in line:
                break
        s = state(tmp_path)
        pgid = s["services"][SERVICES[0]]["pgid"]
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0
    assert not group_alive(pgid)
    assert not (tmp_path / "runs" / "fakeproc.up.json").exists()
