"""Process tests: the client dies mid-MoveJ and the arm stops within 200 ms (fake and
fake-UR controller); ``python -m services.arm`` serves, and exits cleanly on SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from eyegrasp import channels
from eyegrasp.service import wait_for_serving
from eyegrasp.v1 import arm_pb2
from services.arm.options import HOME_Q, ArmOptions

from .rigs import MAKERS

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.process

CLIENT = textwrap.dedent(
    """
    import sys
    from eyegrasp import channels
    from eyegrasp.v1 import arm_pb2, arm_pb2_grpc
    stub = arm_pb2_grpc.ArmServiceStub(channels.channel(sys.argv[1]))
    q = [float(x) for x in sys.argv[2].split(",")]
    print("calling", flush=True)
    stub.MoveJ(arm_pb2.MoveJRequest(q=q, speed=0.8, acceleration=1.4), timeout=60)
    print("returned", flush=True)
    """
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.mark.parametrize("backend", ["fake", "ur"])
def test_killed_client_stops_the_arm_within_200ms(backend: str) -> None:
    rig = MAKERS[backend](ArmOptions(tool="two_finger", time_scale=1.0))
    proc = None
    try:
        assert wait_for_serving(f"127.0.0.1:{rig.port}", timeout=10)
        target = np.array(HOME_Q)
        target[0] -= 3.0  # ~4 s at 0.8 rad/s
        proc = subprocess.Popen(
            [sys.executable, "-c", CLIENT, f"127.0.0.1:{rig.port}", ",".join(map(str, target))],
            env=_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        stream = rig.stub.StreamState(arm_pb2.StreamArmStateRequest(), timeout=60)
        t_kill = t_still = None
        for st in stream:
            qd = max(map(abs, st.joints.velocity))
            if t_kill is None and st.program_running and abs(st.joints.velocity[0]) > 0.79:
                proc.kill()  # SIGKILL: no goodbye, the kernel closes the socket
                t_kill = time.monotonic()
            elif t_kill is not None and qd < 1e-6 and not st.program_running:
                t_still = time.monotonic()
                break
        stream.cancel()
        assert t_kill is not None and t_still is not None
        stopped_after = t_still - t_kill
        print(f"{backend}: arm still {stopped_after * 1000:.1f} ms after the client was killed")
        q = rig.q()
        assert abs(q[0] - target[0]) > 1.0  # it did not carry on to the target
        assert stopped_after < 0.200, f"arm stopped {stopped_after * 1000:.0f} ms after the kill"
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        if proc is not None:
            proc.wait(10)
        rig.close()


def test_python_m_services_arm_serves_and_exits_on_sigterm(tmp_path: Path) -> None:
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        textwrap.dedent(
            """
            [cell]
            name = "armtest"
            [services.arm]
            address = "127.0.0.1:0"
            backend = "fake"
            [services.arm.options]
            tool = "two_finger"
            time_scale = 20.0
            """
        )
    )
    port_file = tmp_path / "port"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.arm", "--config", str(cfg), "--address", "127.0.0.1:0"],
        env=_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        port = None
        assert proc.stdout is not None
        for line in proc.stdout:  # the chassis logs the bound address
            if "listening" in line or "serving" in line.lower():
                import re

                m = re.search(r"127\.0\.0\.1:(\d+)", line)
                if m:
                    port = int(m.group(1))
                    break
        assert port, "service did not report its port"
        port_file.write_text(str(port))
        assert wait_for_serving(f"127.0.0.1:{port}", timeout=20)

        from eyegrasp.v1 import arm_pb2_grpc

        with channels.channel(f"127.0.0.1:{port}") as ch:
            stub = arm_pb2_grpc.ArmServiceStub(ch)
            q = list(HOME_Q)
            q[0] += 0.3
            r = stub.MoveJ(arm_pb2.MoveJRequest(q=q), timeout=20)
            assert r.reached and r.state.backend == "fake"
        proc.send_signal(signal.SIGTERM)
        try:
            assert proc.wait(20) == 0
        except subprocess.TimeoutExpired:
            # where it is stuck: the chassis prints every thread's stack on SIGUSR1
            proc.send_signal(signal.SIGUSR1)
            try:
                out, _ = proc.communicate(timeout=2)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate(timeout=10)
            pytest.fail(f"the service did not exit within 20 s of SIGTERM; its output "
                        f"after the port line, with the threads' stacks:\n{out[-8000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
