"""Every service of the cell as a real process: it starts with ``python -m
services.<name>``, binds loopback, answers health (SERVING once its backend is
ready), survives a property-based fuzz of every RPC with clean status codes, and
stops with exit code 0 on SIGTERM, leaving no child behind.

The cell is ``configs/fake_cell.toml`` (fake backends) except the simulator itself,
which is always MuJoCo.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from eyegrasp.service import channel, wait_for_serving
from eyegrasp.testing import fuzz_service
from eyegrasp.v1 import (
    arm_pb2,
    controller_pb2,
    gripper_pb2,
    perception_pb2,
    predictor_pb2,
    sim_pb2,
)

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "fake_cell.toml"

SERVICES = {
    "sim": (sim_pb2, "SimService"),
    "arm": (arm_pb2, "ArmService"),
    "gripper": (gripper_pb2, "GripperService"),
    "perception": (perception_pb2, "PerceptionService"),
    "predictor": (predictor_pb2, "PredictorService"),
    "controller": (controller_pb2, "ControllerService"),
}
# Slow RPCs whose valid random requests legitimately take long (a long simulation).
SKIP = {"controller": {"ToleranceSweep"}}

pytestmark = [pytest.mark.process, pytest.mark.slow]


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_service_process_health_fuzz_and_clean_stop(name: str) -> None:
    pb2, service = SERVICES[name]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(
        [sys.executable, "-m", f"services.{name}", "--config", str(CONFIG), "--address", "127.0.0.1:0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        start_new_session=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"listening on (127\.0\.0\.1:\d+)", line)
        assert m, f"{name}: no listening line: {line!r}\n{proc.stderr.read() if proc.stderr else ''}"
        address = m.group(1)
        assert wait_for_serving(address, timeout=60), f"{name} never reported SERVING"
        with channel(address) as ch:
            seen = fuzz_service(ch, pb2.DESCRIPTOR.services_by_name[service], max_examples=12,
                                timeout=20, skip=SKIP.get(name, ()))
        assert seen, f"{name}: no RPC was exercised"
        assert proc.poll() is None, f"{name} died during the fuzz"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{err[-3000:]}"
        with pytest.raises(ProcessLookupError):
            os.killpg(proc.pid, 0)  # nothing left in the service's process group
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
