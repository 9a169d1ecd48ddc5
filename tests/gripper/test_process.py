"""``python -m services.gripper`` as a real process: serves, answers, stops on SIGTERM."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import grpc
import pytest

from eyegrasp.service import wait_for_serving
from eyegrasp.v1 import gripper_pb2, gripper_pb2_grpc

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.process
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_service_process_fake_backend(sig: signal.Signals) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.gripper", "--config", "configs/fake_cell.toml",
         "--address", "127.0.0.1:0"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline()
        m = re.search(r"listening on ([\d.]+:\d+)", line)
        assert m, f"no listening line: {line!r} / {proc.stderr.read() if proc.poll() else ''}"
        address = m.group(1)
        assert wait_for_serving(address, timeout=20)
        with grpc.insecure_channel(address) as ch:
            stub = gripper_pb2_grpc.GripperServiceStub(ch)
            st = stub.Close(gripper_pb2.CloseRequest(force=0.5), timeout=10)
            assert st.backend == "fake" and st.position == 1.0
            with pytest.raises(grpc.RpcError) as ei:
                stub.MoveTo(gripper_pb2.MoveToRequest(position=7), timeout=10)
            assert ei.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
