"""Process supervision with real processes: a tiny health-only service (fast), then the
project's real services (marked process/slow)."""

from __future__ import annotations

import os
import signal
import socket
import sys
from pathlib import Path

import pytest

from orchestrator.supervisor import (
    Phase,
    ServiceSpec,
    Supervisor,
    SupervisorError,
    SupervisorOptions,
    group_alive,
    proc_stats,
)

HERE = Path(__file__).resolve().parent
DUMMY = str(HERE / "orch_dummy_service.py")

pytestmark = pytest.mark.process


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dummy(name: str, stage: int = 0, *extra: str) -> ServiceSpec:
    address = f"127.0.0.1:{free_port()}"
    return ServiceSpec(name, (sys.executable, DUMMY, "--address", address, *extra), address,
                       stage=stage)


FAST = SupervisorOptions(ready_timeout=30, grace=2, backoff_initial=0.05, backoff_max=0.2,
                         crash_limit=3, crash_window=30, echo=False)


def test_up_kill_restart_down_leaves_nothing(tmp_path: Path) -> None:
    specs = [dummy("a", 0), dummy("b", 1, "--grandchild"), dummy("c", 1)]
    sup = Supervisor(specs, tmp_path, FAST)
    sup.start()
    try:
        assert {n: s["phase"] for n, s in sup.status().items()} == dict.fromkeys("abc", "serving")
        groups = {n: s["pgid"] for n, s in sup.status().items()}
        old = sup.kill("b")
        assert sup.wait_restarted("b", 1, timeout=30)
        st = sup.status()["b"]
        assert st["pid"] != old and st["restarts"] == 1 and st["phase"] == "serving"
        assert not group_alive(groups["b"])  # the crashed one's grandchild was reaped
        groups["b2"] = st["pgid"]
        assert sup.status()["a"]["restarts"] == 0
    finally:
        sup.stop()
    for n, g in groups.items():
        assert not group_alive(g), f"process group of {n} survived"
    assert {s["phase"] for s in sup.status().values()} == {"stopped"}
    log = (tmp_path / "logs" / "b.log").read_text()
    assert log.count("dummy serving on") == 2 and "start #2" in log


def test_stage_order_is_health_gated(tmp_path: Path) -> None:
    order: list[tuple[str, str]] = []
    specs = [dummy("late", 2), dummy("early", 0), dummy("mid", 1)]

    def on_change(s: Supervisor) -> None:
        for n, st in s.status().items():
            if (n, st["phase"]) not in order:
                order.append((n, st["phase"]))
    with Supervisor(specs, tmp_path, FAST, on_change=on_change):
        pass
    firsts = [n for n, ph in order if ph == "starting"]
    assert firsts == ["early", "mid", "late"]
    assert order.index(("early", "serving")) < order.index(("mid", "starting"))
    assert order.index(("mid", "serving")) < order.index(("late", "starting"))


def test_sigkill_after_grace_when_sigterm_is_ignored(tmp_path: Path) -> None:
    sup = Supervisor([dummy("stubborn", 0, "--ignore-term", "--grandchild")], tmp_path, FAST)
    sup.start()
    pgid = sup.status()["stubborn"]["pgid"]
    sup.stop()
    assert not group_alive(pgid)
    assert "ignoring SIGTERM" in (tmp_path / "logs" / "stubborn.log").read_text()


def test_crash_loop_gives_up(tmp_path: Path) -> None:
    spec = dummy("ok", 0)
    bad = ServiceSpec("bad", (sys.executable, DUMMY, "--address", "127.0.0.1:1", "--exit", "3"),
                      f"127.0.0.1:{free_port()}", stage=1)
    sup = Supervisor([spec, bad], tmp_path, FAST)
    with pytest.raises(SupervisorError, match="bad did not become SERVING") as info:
        sup.start()
    assert "exited with code 3" in str(info.value) and "dummy exiting" in str(info.value)
    st = sup.status()["bad"]
    assert st["restarts"] == FAST.crash_limit
    assert not group_alive(sup.status()["ok"]["pgid"])  # start failure stopped everything


def test_refuses_an_address_in_use(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        spec = ServiceSpec("x", (sys.executable, DUMMY, "--address", f"127.0.0.1:{port}"),
                           f"127.0.0.1:{port}")
        with pytest.raises(SupervisorError, match="already in use"):
            Supervisor([spec], tmp_path, FAST).start()


def test_options_and_specs_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="grace"):
        SupervisorOptions(grace=0)
    with pytest.raises(ValueError, match="crash_limit"):
        SupervisorOptions(crash_limit=0)
    with pytest.raises(ValueError, match="duplicate"):
        Supervisor([dummy("a"), dummy("a")], tmp_path)


def test_proc_stats_of_self() -> None:
    st = proc_stats(os.getpid())
    assert st["rss_mib"] > 10 and st["fds"] >= 3 and st["threads"] >= 1
    assert proc_stats(2**22 + 12345).get("gone") == 1


def test_stop_is_idempotent_and_signals_restored(tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGTERM)
    sup = Supervisor([dummy("a")], tmp_path, FAST)
    sup.start()
    sup.stop()
    sup.stop()
    assert signal.getsignal(signal.SIGTERM) is before
    assert sup.status()["a"]["phase"] == Phase.STOPPED.value
