"""Services as real processes: start, health, clean stop on SIGTERM and SIGINT."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from eyegrasp.service import channel, wait_for_serving
from eyegrasp.v1 import controller_pb2, controller_pb2_grpc

ROOT = Path(__file__).resolve().parents[2]
ECHO = Path(__file__).with_name("echo_service.py")
CONFIG = ROOT / "configs" / "fake_cell.toml"

pytestmark = pytest.mark.process


def start(*extra: str, env: dict[str, str] | None = None) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, str(ECHO), "--config", str(CONFIG), "--address", "127.0.0.1:0", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, **(env or {})}, start_new_session=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"listening on (127\.0\.0\.1:\d+)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"no listening line; stdout={line!r} stderr={proc.communicate()[1]!r}")
    return proc, m.group(1)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_service_serves_then_stops_cleanly(sig: signal.Signals) -> None:
    proc, address = start()
    try:
        assert wait_for_serving(address, timeout=10)
        stub = controller_pb2_grpc.ControllerServiceStub(channel(address))
        assert stub.Design(controller_pb2.DesignRequest(sample_time=0.5), timeout=5).design_id == "echo-0.5"
        with pytest.raises(grpc.RpcError) as e:
            stub.Design(controller_pb2.DesignRequest(sample_time=-1), timeout=5)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        assert f"received {sig.name}, stopping" in err
        # One log line per request, at INFO.
        assert re.search(r"ControllerService/Design OK [\d.]+ ms", err)
        assert re.search(r"ControllerService/Design INVALID_ARGUMENT [\d.]+ ms", err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_handler_stuck_after_the_grace_period_does_not_keep_the_process_alive() -> None:
    proc, address = start("--grace", "0.5")
    try:
        assert wait_for_serving(address, timeout=10)
        stub = controller_pb2_grpc.ControllerServiceStub(channel(address))
        with pytest.raises(grpc.RpcError) as e:
            stub.Simulate(controller_pb2.SimulateRequest(), timeout=0.5)
        assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)  # the handler would run for 120 s
        assert proc.returncode == 0, err
        assert "exiting with 1 handler thread(s) still running" in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_not_ready_backend_keeps_health_not_serving() -> None:
    proc, address = start(env={"ECHO_NOT_READY": "1"})
    try:
        with channel(address) as ch:
            grpc.channel_ready_future(ch).result(timeout=10)
            status = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(), timeout=5).status
        assert status == health_pb2.HealthCheckResponse.NOT_SERVING
    finally:
        proc.terminate()
        proc.communicate(timeout=15)
    assert proc.returncode == 0


def test_bad_config_exits_with_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[services.controller]\naddress = "127.0.0.1:0"\nbakend = "local"\n')
    res = subprocess.run([sys.executable, str(ECHO), "--config", str(bad)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2
    assert "unknown key(s) ['bakend']" in res.stderr
