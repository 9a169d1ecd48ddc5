"""ArmService servicer: proto <-> numpy around :class:`services.arm.core.Arm`. No logic.

- A motion call that is cancelled, or whose deadline passes, stops the arm
  (``context.add_callback`` fires when the RPC ends; a normal return disarms it).
- Health follows the backend: SERVING while it answers, NOT_SERVING as soon as a call
  or the background probe (every ``probe_period_s``) finds it unreachable; the probe
  reconnects, so a controller that comes back is SERVING again without a restart.
- StreamState yields every controller state (125 Hz on a CB3), or decimated to
  ``rate_hz``; the same states go to Zenoh under ``eyegrasp/<cell>/arm/state`` when
  ``publish_state`` is set (congestion control DROP: latest state wins).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import grpc

from eyegrasp import convert
from eyegrasp.errors import FailedPrecondition, InvalidArgument, Unavailable
from eyegrasp.health import HealthProbe
from eyegrasp.service import Bundle, Health, ServiceContext, service_name
from eyegrasp.v1 import arm_pb2, arm_pb2_grpc
from eyegrasp.zenoh_session import arm_state_key
from services.arm.backends import make_backend
from services.arm.core import Arm, ArmBackend, ArmStatus, MotionOutcome
from services.arm.options import ArmOptions

log = logging.getLogger("eyegrasp.arm")

#: Slowest state feed offered (Hz); slower monitors can subscribe on Zenoh.
MIN_STREAM_RATE_HZ = 1.0
R = TypeVar("R")


def state_to_proto(st: ArmStatus) -> arm_pb2.ArmState:
    msg = arm_pb2.ArmState(
        header=convert.header("base", st.stamp, st.seq),
        joints=convert.joints_to_proto(st.q, st.qd, st.effort, stamp=st.stamp),
        tcp=convert.pose_to_proto(st.T_base_tcp),
        robot_mode=int(st.robot_mode),
        safety_mode=int(st.safety_mode),
        program_running=bool(st.program_running),
        speed_scaling=float(st.speed_scaling),
        runtime_state=int(st.runtime_state),
        backend=st.backend,
    )
    msg.joints.header.seq = st.seq
    return msg


def outcome_to_proto(o: MotionOutcome) -> arm_pb2.MotionResult:
    return arm_pb2.MotionResult(
        state=state_to_proto(o.state), reached=o.reached, duration=o.duration, reason=o.reason
    )


class HealthMonitor(HealthProbe):
    """Probes the backend every ``period`` s (reconnecting when it is down)."""

    def __init__(self, backend: ArmBackend, health: Health, period: float) -> None:
        self.backend = backend
        super().__init__(self._probe, health, period, what="arm controller", name="arm-health",
                         log=log, join_timeout=period + 5.0)

    def _probe(self) -> bool:
        try:
            self.backend.connect()
            self.backend.state()
        except FailedPrecondition:
            pass  # reachable, not ready to move (e.g. sim world not built): serving
        return True


class StatePublisher:
    """Publishes every controller state on Zenoh (one publisher, declared once)."""

    def __init__(self, backend: ArmBackend, session: Any, key: str, retry_period: float) -> None:
        import zenoh

        self.backend = backend
        self.key = key
        self.publisher = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP
        )
        self.retry_period = retry_period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="arm-zenoh", daemon=True)
        self.published = 0

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        seq = -1
        while not self._stop.is_set():
            try:
                st = self.backend.wait_state(seq, timeout=0.5)
            except Unavailable:
                self._stop.wait(self.retry_period)
                continue
            except Exception:
                log.exception("arm state publisher: reading the state failed")
                self._stop.wait(self.retry_period)
                continue
            if st.seq == seq:
                continue
            seq = st.seq
            self.publisher.put(state_to_proto(st).SerializeToString())
            self.published += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.publisher.undeclare()


class ArmServicer(arm_pb2_grpc.ArmServiceServicer):
    def __init__(self, arm: Arm, health: Health) -> None:
        self.arm = arm
        self.health = health

    def _call(self, fn: Callable[[], R]) -> R:
        try:
            out = fn()
        except Unavailable:
            self.health.set_serving(False)
            raise
        self.health.set_serving(True)
        return out

    def _motion(self, context: grpc.ServicerContext,
                fn: Callable[[Callable[[], bool]], MotionOutcome]) -> arm_pb2.MotionResult:
        """Run ``fn(start)``: the motion of a call that stops the arm if the call ends
        (cancelled, deadline) before the motion does. ``start`` is asked by the arm just
        before the motion starts: a call that ended while it was being validated is
        refused then (its ``abort`` would have found nothing moving)."""
        finished = threading.Event()

        def on_rpc_end() -> None:
            if finished.is_set():
                return
            log.warning("motion call ended before the motion (cancelled or deadline): stopping")
            try:
                self.arm.abort()
            except Exception:
                log.exception("stopping the arm after a cancelled call failed")

        if not context.add_callback(on_rpc_end):
            raise InvalidArgument("the call was already cancelled; nothing moved")
        try:
            outcome = self._call(lambda: fn(context.is_active))
        finally:
            finished.set()
        if not context.is_active():  # ended while moving: the stop was issued
            log.info("motion ended after its call went away: %s", outcome.reason or "reached")
        return outcome_to_proto(outcome)

    def MoveJ(self, request: arm_pb2.MoveJRequest, context: grpc.ServicerContext) -> arm_pb2.MotionResult:
        q = list(request.q)
        return self._motion(
            context, lambda start: self.arm.move_j(q, request.speed, request.acceleration,
                                                   request.time,
                                                   deadline=context.time_remaining(), start=start)
        )

    def MoveL(self, request: arm_pb2.MoveLRequest, context: grpc.ServicerContext) -> arm_pb2.MotionResult:
        if not request.HasField("pose"):
            raise InvalidArgument("MoveL needs a pose (T_base_tcp)")
        try:
            T = convert.pose_from_proto(request.pose)
        except (ValueError, TypeError) as e:
            raise InvalidArgument(f"MoveL pose is invalid: {e}") from e
        return self._motion(
            context, lambda start: self.arm.move_l(T, request.speed, request.acceleration,
                                                   request.time,
                                                   deadline=context.time_remaining(), start=start)
        )

    def Stop(self, request: arm_pb2.StopRequest, context: grpc.ServicerContext) -> arm_pb2.ArmState:
        return state_to_proto(self._call(lambda: self.arm.stop(request.deceleration)))

    def GetState(self, request: arm_pb2.GetArmStateRequest, context: grpc.ServicerContext) -> arm_pb2.ArmState:
        return state_to_proto(self._call(self.arm.state))

    def SetSpeedScaling(
        self, request: arm_pb2.SetSpeedScalingRequest, context: grpc.ServicerContext
    ) -> arm_pb2.ArmState:
        return state_to_proto(self._call(lambda: self.arm.set_speed_scaling(request.scaling)))

    def ClearProtectiveStop(
        self, request: arm_pb2.ClearProtectiveStopRequest, context: grpc.ServicerContext
    ) -> arm_pb2.ArmState:
        return state_to_proto(self._call(self.arm.clear_protective_stop))

    def StreamState(
        self, request: arm_pb2.StreamArmStateRequest, context: grpc.ServicerContext
    ) -> Iterator[arm_pb2.ArmState]:
        rate = request.rate_hz
        if not math.isfinite(rate) or rate < 0 or 0 < rate < MIN_STREAM_RATE_HZ:
            raise InvalidArgument(
                f"rate_hz must be 0 (the controller rate) or >= {MIN_STREAM_RATE_HZ} Hz, got {rate}"
            )
        backend = self.arm.backend
        period = 1.0 / rate if rate > 0 else 0.0
        next_emit = time.monotonic()
        seq = -1
        while context.is_active():
            st = self._call(lambda s=seq: backend.wait_state(s, timeout=0.5))  # type: ignore[misc]
            if st.seq == seq:
                continue
            seq = st.seq
            if period:
                now = time.monotonic()
                if now < next_emit:
                    continue
                next_emit = max(next_emit + period, now - period)
            yield state_to_proto(st)


def build_bundle(
    arm: Arm, health: Health, options: ArmOptions, *, zenoh_session: Any = None, zenoh_key: str = ""
) -> tuple[Bundle, ArmServicer]:
    """Bundle for an :class:`Arm`: servicer, health probe, optional Zenoh publisher."""
    servicer = ArmServicer(arm, health)
    monitor = HealthMonitor(arm.backend, health, options.probe_period_s)
    monitor.check_now()
    monitor.start()
    def stop_if_moving() -> None:
        """At shutdown the in-flight motion calls are cancelled (and stop the arm);
        stop once more in case a motion was started by a call that already ended."""
        try:
            if arm.state().moving:
                log.info("shutting down with the arm moving: stopping it")
                arm.abort()
        except Exception as e:  # controller already gone: nothing to stop
            log.info("shutdown: could not check or stop the arm: %s", e)

    on_stop: list[Callable[[], None]] = [monitor.stop, stop_if_moving]
    if zenoh_session is not None and options.publish_state:
        pub = StatePublisher(arm.backend, zenoh_session, zenoh_key, options.probe_period_s)
        pub.start()
        on_stop.append(pub.stop)
    on_stop.append(arm.backend.close)
    bundle = Bundle(
        servicers=[(arm_pb2_grpc.add_ArmServiceServicer_to_server, servicer)],
        service_names=[service_name(arm_pb2, "ArmService")],
        on_stop=on_stop,
    )
    return bundle, servicer


def build(ctx: ServiceContext) -> Bundle:
    """``python -m services.arm``: backend from the cell config, options strict."""
    options = ctx.options(ArmOptions)
    fake_controller = None
    if options.ur_fake_controller and ctx.config.backend == "ur":  # the rehearsal cell
        from services.arm.rehearsal import start_fake_controller

        fake_controller = start_fake_controller(options)
    backend = make_backend(ctx.config.backend, options, ctx)
    if fake_controller is not None:
        backend.time_scale = options.ur_fake_time_scale
    arm = Arm(backend, options)
    session = key = None
    if options.publish_state:
        session = ctx.zenoh()
        key = arm_state_key(ctx.cell.name)
    bundle, _ = build_bundle(arm, ctx.health, options, zenoh_session=session, zenoh_key=key or "")
    if fake_controller is not None:
        bundle.on_stop.append(fake_controller.close)
    log.info("arm backend %s, tool %s, state %s", backend.name, options.tool,
             f"published on {key}" if key else "not published on Zenoh")
    return bundle


@dataclass
class LocalArm:
    """An ArmService on 127.0.0.1 in this process (for other services' tests)."""

    server: grpc.Server
    port: int
    backend: ArmBackend
    health: Health
    bundle: Bundle

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.server.stop(0).wait(5)
        for fn in self.bundle.on_stop:
            fn()


def start_local(options: ArmOptions | None = None, backend: ArmBackend | None = None) -> LocalArm:
    """Start an ArmService on 127.0.0.1:0 in front of ``backend`` (default: a fake arm
    with ``options``); ``stop()`` it in teardown. The fake's fault injection stays
    reachable through ``.backend``."""
    from eyegrasp.service import create_server

    options = options or ArmOptions()
    if backend is None:
        from services.arm.backends.fake import FakeArm

        backend = FakeArm(options)
    health = Health()
    bundle, _ = build_bundle(Arm(backend, options), health, options)
    server, port, health = create_server("127.0.0.1:0", bundle, health_reporter=health)
    return LocalArm(server, port, backend, health, bundle)
