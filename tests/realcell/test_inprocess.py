"""The design card's integration test: a real-cell pick with an in-process fake arm.

Every service of configs/fake_cell.toml's kind runs in this test process on port 0
through its own ``build`` (the servicer, chassis and interceptor of the processes):
the arm service with the ``fake`` backend (whose fault injection stays reachable),
the gripper service with the ``fake`` backend holding a 6 cm object, perception
replaying the rehearsal frames (tests/realcell/frames) through the geometric detector,
and the predictor with the shipped models. The orchestrator's ``GrpcCell`` talks to
them over loopback gRPC with the operator credential, and the real series runs on it:
a pick judged by the real judge, then a protective stop of the fake arm mid-trial
that pauses the series.
"""

from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from eyegrasp.config import load_config
from orchestrator.machine import MachineOptions

from .cells import FRAMES, ROOT

pytestmark = [pytest.mark.slow]


def _config(tmp: Path) -> Path:
    text = (ROOT / "configs" / "fake_cell.toml").read_text()
    text = re.sub(r"127\.0\.0\.1:\d{4,5}\"", '127.0.0.1:0"', text)  # every service on port 0
    text = text.replace('name = "fake"', 'name = "fake-inproc"')
    text = text.replace('run_dir = "runs"', f'run_dir = "{tmp / "runs"}"')
    text = re.sub(r'(\[services\.perception\]\naddress = "[^"]+"\nbackend = )"fake"',
                  r'\1"recorded"', text)
    text += f'''
[services.perception.options]
detector = "geometric"
recorded_path = "{FRAMES}"
publish = false
chop_from_scene = false
chop_min = [-0.62, -0.22, 0.005]
chop_max = [-0.30, 0.22, 0.60]

[services.gripper.options]
hand = "five_finger"
fake_object_width = 0.06
'''
    # the poses, fence and judge options of the rehearsal cell (same frames, same table)
    rehearsal = (ROOT / "configs" / "rehearsal_cell.toml").read_text()
    text = text.replace("[orchestrator]\n", "") + "\n[orchestrator]\n" + \
        rehearsal.split("[orchestrator]\n", 1)[1]
    p = tmp / "fake_inproc.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def inprocess(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    os.environ.setdefault("MUJOCO_GL", "egl")
    import dataclasses

    from eyegrasp.service import make_context, serve
    from orchestrator.grpc_cell import GrpcCell
    from services.arm.options import ArmOptions
    from services.arm.server import start_local

    tmp = tmp_path_factory.mktemp("inproc")
    cfg = load_config(_config(tmp))
    arm = start_local(ArmOptions(tool="five_finger", time_scale=20.0,
                                 initial_q=(0.0, -1.9, 1.9, -1.571, -1.571, 0.0)))
    servers, ctxs, addresses = [], [], {"arm": arm.address}
    for name in ("gripper", "perception", "predictor"):
        mod = __import__(f"services.{name}.server", fromlist=["build"])
        ctx = make_context(name, cfg)
        server, port, _bundle = serve(ctx, mod.build)
        servers.append(server)
        ctxs.append(ctx)
        addresses[name] = f"127.0.0.1:{port}"
    services = {n: dataclasses.replace(cfg.services[n], address=a) for n, a in addresses.items()}
    cfg = dataclasses.replace(cfg, services={**cfg.services, **services})
    from eyegrasp.service import wait_for_serving

    for a in addresses.values():
        assert wait_for_serving(a, cell=cfg, timeout=60)
    cell = GrpcCell.from_config(cfg)
    try:
        yield cfg, cell, arm
    finally:
        cell.close()
        for s in servers:
            s.stop(0).wait(5)
        for c in ctxs:
            c.close()
        arm.stop()


def _series(cfg: Any, cell: Any, tmp: Path, trials: int, observer: Any = None) -> Any:
    from orchestrator.options import orchestrator_options
    from orchestrator.pick import real_poses, run_real_series
    from orchestrator.realcell import GuardedCell, real_cell_options

    opts, ropts = orchestrator_options(cfg), real_cell_options(cfg)
    poses = real_poses(opts, ropts, "five_finger")
    guarded = GuardedCell(cell, ropts, poses.T_flange_tcp)
    if observer is not None:
        guarded = observer(guarded)
    return run_real_series(trials, guarded, poses, "bowl", "five_finger", "default",
                           MachineOptions(), ropts, begin="auto", run_dir=tmp,
                           interactive=False, progress=lambda s: None)


def test_real_pick_with_an_in_process_fake_arm(inprocess: Any, tmp_path: Path) -> None:
    cfg, cell, arm = inprocess
    rep = _series(cfg, cell, tmp_path, 1)
    (r,) = rep.results
    assert r.final_state == "done", r.reason
    assert r.grasp_success and r.place_success and not r.judged
    assert r.source.startswith(("cnn/bowl/five_finger", "min_pnet/bowl/five_finger",
                                "obb/bowl/five_finger"))
    # the fake arm ends at the observe pose: the judge's fresh capture after the place
    assert np.allclose(arm.backend.state().q, [0.7399, -1.6746, 1.4877, -1.0865, -2.4982, 0.3658],
                       atol=2e-3)
    # the judge's fresh capture saw the bowl, elsewhere (frame 000001): 0.30 m away
    (cls, centroid, _score), = r.judge_detections
    assert cls == "bowl" and np.linalg.norm(centroid[:2] - [-0.555, -0.075]) > 0.25


def test_protective_stop_of_the_fake_arm_pauses_the_series(inprocess: Any,
                                                           tmp_path: Path) -> None:
    cfg, cell, arm = inprocess

    class TripAtGrasp:
        """Trips the fake arm's protective stop when the machine sends the grasp."""

        def __init__(self, inner: Any) -> None:
            self.inner, self.n = inner, 0

        def __getattr__(self, name: str) -> Any:
            return getattr(self.inner, name)

        def move_j(self, q: np.ndarray, *, timeout: float) -> Any:
            self.n += 1
            if self.n == 4:  # home, observe, pre-grasp, grasp
                arm.backend.protective_stop()
            return self.inner.move_j(q, timeout=timeout)

    try:
        rep = _series(cfg, cell, tmp_path, 3, observer=TripAtGrasp)
        assert len(rep.results) == 1, [r.reason for r in rep.results]
        r = rep.results[0]
        assert r.faulted and "protective stop" in r.reason, r.reason
        assert "PROTECTIVE STOP" in rep.paused
    finally:
        arm.backend.clear_protective_stop()


@pytest.mark.parametrize("started", [True, False], ids=["moving", "just-sent"])
def test_ctrl_c_stops_the_arm_before_anything_else(inprocess: Any, tmp_path: Path,
                                                   started: bool) -> None:
    """Ctrl-C arriving while the machine waits on a motion (the pre-grasp, in flight on
    the fake arm): the motion's call is cancelled, the arm's Stop is sent and confirmed,
    then the interrupt propagates (and only then would the command shut the services
    down). The fake arm runs 20 x real time, so a pre-grasp left to itself could finish
    before a loaded machine sends the Stop (a CI run saw it arrive at the target): the
    fake's slow-motion fault holds that one motion at 1/1000 of its speed until the Stop
    is confirmed. ``moving``: the interrupt comes once the fake reports the motion
    started; ``just-sent``: right after the MoveJ was sent, when the Stop can overtake it
    on its way to the arm (a CI run saw the MoveJ then start after the confirmed Stop and
    run to its target; the machine now cancels the MoveJ's call first, and the arm
    refuses a motion whose call ended before it started). The arm service's handling of
    that MoveJ is awaited (its ``Arm.move_j`` returned or raised, or it was never
    called) and no backend motion may begin after the confirmed Stop."""
    cfg, cell, arm = inprocess
    events: list[str] = []
    target: list[np.ndarray] = []
    core = arm.bundle.servicers[0][1].arm  # the service's Arm (its safety gate)
    handled = threading.Event()
    arm_move_j, backend_move_j = core.move_j, arm.backend.move_j

    def watched_move_j(*a: Any, **k: Any) -> Any:
        try:
            return arm_move_j(*a, **k)
        finally:
            if target and np.allclose(a[0], target[0]):
                handled.set()

    def watched_backend(cmd: Any) -> Any:
        if target and np.allclose(cmd.q, target[0]):
            events.append("backend motion")
        return backend_move_j(cmd)

    class CtrlC:
        def __init__(self, inner: Any) -> None:
            self.inner, self.n = inner, 0

        def __getattr__(self, name: str) -> Any:
            return getattr(self.inner, name)

        def move_j(self, q: np.ndarray, *, timeout: float) -> Any:
            self.n += 1
            if self.n != 3:
                return self.inner.move_j(q, timeout=timeout)
            target.append(np.asarray(q, float))
            arm.backend.slow_motion(1000.0)  # before the move is sent: in flight for sure
            call = self.inner.move_j(q, timeout=timeout)

            class Interrupted:
                name, started, finished = call.name, call.started, None

                def wait(self, t: float) -> bool:
                    # Ctrl-C while the motion is in flight: the MoveJ RPC must have
                    # started the fake's motion first (else a Stop can overtake it and
                    # the MoveJ then runs to its end: a CI run saw that race)
                    until = time.monotonic() + 10.0
                    while started and not arm.backend.state().moving \
                            and time.monotonic() < until:
                        time.sleep(0.005)
                    events.append("interrupt")
                    raise KeyboardInterrupt

                def result(self) -> Any:
                    return call.result()

                def cancel(self) -> None:
                    events.append("cancel")
                    call.cancel()
            return Interrupted()

        def stop_arm(self, *, timeout: float) -> Any:
            events.append("stop sent")
            call = self.inner.stop_arm(timeout=timeout)
            ok = call.wait(timeout)
            events.append(f"stop confirmed={ok}")
            arm.backend.slow_motion(1.0)  # the deceleration at the arm's own rate
            return call

    core.move_j, arm.backend.move_j = watched_move_j, watched_backend  # type: ignore[method-assign]
    try:
        with pytest.raises(KeyboardInterrupt):
            try:
                _series(cfg, cell, tmp_path, 1, observer=CtrlC)
            finally:
                events.append("propagated")
                arm.backend.slow_motion(1.0)
        # the interrupted MoveJ's handling at the arm (a cancelled call the server never
        # dispatches does not call it: then the wait ends at its bound)
        handled.wait(2.0)
    finally:
        core.move_j, arm.backend.move_j = arm_move_j, backend_move_j  # type: ignore[method-assign]
    motions = [e for e in events if e == "backend motion"]
    after_stop = events[events.index("stop confirmed=True"):]
    assert "backend motion" not in after_stop, events  # nothing started after the Stop
    assert [e for e in events if e != "backend motion"] == \
        ["interrupt", "cancel", "stop sent", "stop confirmed=True", "propagated"]
    if started:  # the motion had begun at the fake before the interrupt
        assert motions == ["backend motion"]
    # Stop is acknowledged when the deceleration is commanded (as a UR's stopj is); the
    # arm then comes to rest at 8 rad/s^2, well within 1 s (on a loaded machine the
    # acknowledgement can arrive before the fake's clock reaches standstill).
    st = arm.backend.state()
    until = time.monotonic() + 1.0
    while st.moving and time.monotonic() < until:
        time.sleep(0.01)
        st = arm.backend.state()
    assert not st.moving
    # stopped short of the pre-grasp (just-sent: or refused before it started)
    assert float(np.abs(st.q - target[0]).max()) > 1e-3
