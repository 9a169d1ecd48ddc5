"""``ur`` backend: a real UR5 on a CB3 (or e-Series) controller, without ur-rtde.

- **Motion**: URScript programs over the secondary interface (port 30002), the
  paper's socket approach. Each program marks its start and end in RTDE output
  integer registers 0 and 1 (:mod:`services.arm.urscript`), so "done" means
  "register 1 holds this program's id, runtime_state is STOPPED and the joints stand
  still"; a stop program (``stopj``) with a newer id ends a motion as "stopped".
- **State**: RTDE (port 30004), protocol version 2, one output recipe at 125 Hz
  (actual_q, actual_qd, actual_TCP_pose, robot_mode, safety_mode, runtime_state,
  speed_scaling, target_speed_fraction, timestamp, output_int_register_0/1) read by
  a thread; :meth:`wait_state` hands out every package. The speed slider is an RTDE
  input recipe (speed_slider_mask, speed_slider_fraction).
- **Dashboard** (port 29999): power on, brake release, unlock protective stop.

A controller that stops sending RTDE packages for ``stale_after`` s, or closes a
socket, is UNAVAILABLE until :meth:`connect` succeeds again (the service's health
probe retries). docs/arm.md explains why not ur-rtde.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from eyegrasp import kinematics as kin
from eyegrasp.errors import DeadlineExceeded, FailedPrecondition, Unavailable
from services.arm import rtde, urscript
from services.arm.core import (
    ArmBackend,
    ArmStatus,
    MotionOutcome,
    MoveJCommand,
    MoveLCommand,
    RobotMode,
    RuntimeState,
    SafetyMode,
)
from services.arm.motion import trapezoid, trapezoid_for_duration
from services.arm.options import ArmOptions

log = logging.getLogger("eyegrasp.arm.ur")

RECIPE = [
    "timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "robot_mode", "safety_mode",
    "runtime_state", "speed_scaling", "target_speed_fraction",
    f"output_int_register_{urscript.START_REGISTER}", f"output_int_register_{urscript.DONE_REGISTER}",
]
INPUT_RECIPE = ["speed_slider_mask", "speed_slider_fraction"]
STILL = 1e-4  # rad/s: joints stand still


@dataclass(frozen=True)
class _Sample:
    status: ArmStatus
    started: int
    done: int


class _Dashboard:
    """Line protocol on port 29999 (one request, one reply line)."""

    GREETING = "Connected: Universal Robots Dashboard Server"

    def __init__(self, host: str, port: int, timeout: float) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.file = self.sock.makefile("rb")
        greeting = self._line()
        if not greeting.startswith(self.GREETING):
            raise Unavailable(f"port {port} is not a UR dashboard server (greeting {greeting!r})")
        self.lock = threading.Lock()

    def _line(self) -> str:
        raw = self.file.readline()
        if not raw:
            raise ConnectionError("dashboard closed the connection")
        return raw.decode(errors="replace").strip()

    def request(self, cmd: str) -> str:
        with self.lock:
            self.sock.sendall((cmd + "\n").encode())
            return self._line()

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


class URArm(ArmBackend):
    name = "ur"

    def __init__(self, options: ArmOptions, *, stale_after: float = 1.0) -> None:
        super().__init__()
        self.options = options
        self.T_flange_tcp = options.T_flange_tcp
        self.stale_after = stale_after
        self._cond = threading.Condition()
        self._sample: _Sample | None = None
        #: the last 4 s of packages: motion tracking looks at every one of them
        self._history: deque[_Sample] = deque(maxlen=500)
        self._last_rx = 0.0
        self._seq = 0
        self._connected = False
        self._conn_lock = threading.Lock()
        self._rtde: socket.socket | None = None
        self._secondary: socket.socket | None = None
        self._dash: _Dashboard | None = None
        self._threads: list[threading.Thread] = []
        self._send_lock = threading.Lock()
        self._pid = int(time.time()) % 100000 * 100  # distinct ids across restarts
        self._input_recipe = 0
        self.controller_version: tuple[int, ...] = ()
        self.messages: list[str] = []

    # --- connection -------------------------------------------------------------------
    def connect(self) -> None:
        with self._conn_lock:
            if self._connected and time.monotonic() - self._last_rx < self.stale_after:
                return
            self._teardown()
            o = self.options
            try:
                self._dash = _Dashboard(o.ur_host, o.ur_dashboard_port, o.ur_connect_timeout_s)
                self._secondary = socket.create_connection(
                    (o.ur_host, o.ur_secondary_port), timeout=o.ur_connect_timeout_s)
                self._secondary.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._rtde = socket.create_connection((o.ur_host, o.ur_rtde_port),
                                                      timeout=o.ur_connect_timeout_s)
                self._rtde.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._handshake(self._rtde)
            except (OSError, ConnectionError) as e:
                self._teardown()
                raise Unavailable(
                    f"UR controller at {o.ur_host} (dashboard {o.ur_dashboard_port}, secondary "
                    f"{o.ur_secondary_port}, RTDE {o.ur_rtde_port}) is unreachable: {e}"
                ) from None
            self._connected = True
            self._last_rx = time.monotonic()
            for fn, sock, name in ((self._rtde_reader, self._rtde, "ur-rtde"),
                                   (self._secondary_reader, self._secondary, "ur-secondary")):
                t = threading.Thread(target=fn, args=(sock,), name=name, daemon=True)
                t.start()
                self._threads.append(t)
        self._wait_first_sample()
        if self.options.ur_power_on:
            self._power_on()

    def _handshake(self, s: socket.socket) -> None:
        def ask(ptype: int, payload: bytes = b"") -> bytes:
            s.sendall(rtde.pack(ptype, payload))
            while True:
                rtype, reply = rtde.recv_package(s)
                if rtype == rtde.TEXT_MESSAGE:
                    self.messages.append(rtde.decode_text_message(reply)[0])
                    continue
                if rtype != ptype:
                    raise rtde.ProtocolError(f"RTDE: asked {chr(ptype)!r}, got {chr(rtype)!r}")
                return reply

        if ask(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", rtde.PROTOCOL_VERSION)) != b"\x01":
            raise rtde.ProtocolError("controller refused RTDE protocol version 2")
        self.controller_version = struct.unpack(">IIII", ask(rtde.GET_URCONTROL_VERSION))
        reply = ask(rtde.SETUP_OUTPUTS, struct.pack(">d", self.options.state_rate_hz)
                    + ",".join(RECIPE).encode())
        self._out_id = reply[0]
        types = reply[1:].decode().split(",")
        missing = [n for n, t in zip(RECIPE, types, strict=True) if t == "NOT_FOUND"]
        if self._out_id == 0 or missing:
            raise rtde.ProtocolError(f"controller does not offer RTDE outputs {missing}")
        self._out_types = types
        self._out_fmt = rtde.recipe_format(types)
        reply = ask(rtde.SETUP_INPUTS, ",".join(INPUT_RECIPE).encode())
        in_types = reply[1:].decode().split(",")
        if reply[0] == 0 or "IN_USE" in in_types:
            log.warning("RTDE speed slider inputs unavailable (%s): SetSpeedScaling disabled",
                        in_types)
            self._input_recipe = 0
        else:
            self._input_recipe = reply[0]
            self._in_types = in_types
        if ask(rtde.START) != b"\x01":
            raise rtde.ProtocolError("controller refused to start RTDE")
        s.settimeout(None)

    def _wait_first_sample(self) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self._sample is not None or not self._connected,
                                       timeout=self.options.ur_connect_timeout_s):
                raise Unavailable("UR controller sends no RTDE data")
        if not self._connected:
            raise Unavailable("UR controller closed the RTDE connection")

    def _power_on(self) -> None:
        st = self.state()
        if st.robot_mode == RobotMode.RUNNING:
            return
        assert self._dash is not None
        if st.robot_mode < RobotMode.IDLE:
            log.info("dashboard: %s", self._dash.request("power on"))
            self._wait(lambda s: s.robot_mode >= RobotMode.IDLE, 30.0, "power on")
        log.info("dashboard: %s", self._dash.request("brake release"))
        self._wait(lambda s: s.robot_mode == RobotMode.RUNNING, 30.0, "brake release")

    def _teardown(self) -> None:
        self._connected = False
        for s in (self._rtde, self._secondary):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                s.close()
        if self._dash is not None:
            self._dash.close()
        self._rtde = self._secondary = self._dash = None
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        with self._cond:
            self._sample = None
            self._cond.notify_all()

    def _lost(self, why: str) -> None:
        if self._connected:
            log.warning("UR controller connection lost: %s", why)
        self._connected = False
        with self._cond:
            self._cond.notify_all()

    # --- readers ----------------------------------------------------------------------
    def _rtde_reader(self, s: socket.socket) -> None:
        try:
            while True:
                ptype, payload = rtde.recv_package(s)
                if ptype == rtde.TEXT_MESSAGE:
                    msg, src, level = rtde.decode_text_message(payload)
                    self.messages.append(msg)
                    log.warning("RTDE message from %s (level %d): %s", src, level, msg)
                    continue
                if ptype != rtde.DATA_PACKAGE or payload[0] != self._out_id:
                    continue
                _, v = rtde.decode_data(payload, self._out_types, self._out_fmt)
                d = dict(zip(RECIPE, v, strict=True))
                q = np.array(d["actual_q"])
                with self._cond:
                    self._seq += 1
                    st = ArmStatus(
                        q=q, qd=np.array(d["actual_qd"]), T_base_tcp=kin.fk(q, self.T_flange_tcp),
                        robot_mode=d["robot_mode"], safety_mode=d["safety_mode"],
                        program_running=d["runtime_state"] == RuntimeState.PLAYING,
                        speed_scaling=d["target_speed_fraction"], runtime_state=d["runtime_state"],
                        stamp=d["timestamp"], seq=self._seq, backend=self.name,
                    )
                    self._sample = _Sample(st, d[RECIPE[-2]], d[RECIPE[-1]])
                    self._history.append(self._sample)
                    self._last_rx = time.monotonic()
                    self._cond.notify_all()
        except (OSError, ConnectionError, rtde.ProtocolError, struct.error) as e:
            self._lost(f"RTDE: {e}")

    def _secondary_reader(self, s: socket.socket) -> None:
        """Frames the primary/secondary stream (int32 length + uint8 type) and keeps the
        controller's messages; robot state packages are not used (RTDE is)."""
        try:
            while True:
                head = rtde.recv_exact(s, 5)
                n, ptype = struct.unpack(">iB", head)
                if n < 5 or n > 1 << 20:
                    raise rtde.ProtocolError(f"secondary interface: bad package length {n}")
                body = rtde.recv_exact(s, n - 5)
                if ptype == 20 and len(body) > 9 and body[9] == 3:  # version message
                    log.debug("secondary interface: version message received")
        except (OSError, ConnectionError, rtde.ProtocolError, struct.error) as e:
            self._lost(f"secondary interface: {e}")

    # --- state ------------------------------------------------------------------------
    def _latest(self) -> _Sample:
        with self._cond:
            smp = self._sample
            fresh = time.monotonic() - self._last_rx < self.stale_after
        if not self._connected or smp is None or not fresh:
            if self._connected and not fresh:
                self._lost(f"no RTDE data for {self.stale_after} s")
            raise Unavailable(
                f"UR controller at {self.options.ur_host} is not connected (no RTDE data)")
        return smp

    def state(self) -> ArmStatus:
        return self._latest().status

    def wait_state(self, after_seq: int, timeout: float) -> ArmStatus:
        with self._cond:
            self._cond.wait_for(
                lambda: not self._connected or (self._sample is not None and self._sample.status.seq > after_seq),
                timeout=timeout,
            )
        return self.state()

    def _wait(self, pred, timeout: float, what: str) -> _Sample:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout
        seq = -1
        while True:
            smp = self._latest()
            if smp.status.seq != seq and pred(smp.status if what != "motion" else smp):
                return smp
            seq = smp.status.seq
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeadlineExceeded(f"UR controller: {what} did not complete in {timeout:.1f} s")
            self.wait_state(seq, min(left, 0.5))

    # --- commands -----------------------------------------------------------------------
    def _send(self, script: str) -> None:
        if not self._connected or self._secondary is None:
            raise Unavailable("UR controller is not connected")
        try:
            with self._send_lock:
                self._secondary.sendall(script.encode())
        except OSError as e:
            self._lost(str(e))
            raise Unavailable(f"sending the program to the UR controller failed: {e}") from None

    def _next_pid(self) -> int:
        self._pid += 1
        return self._pid

    def _run_motion(self, script: str, pid: int, q_target: np.ndarray, expected: float) -> MotionOutcome:
        self._latest()
        self._send(script)
        t_start: float | None = None
        t_done: float | None = None
        timeout = 3.0 * expected / max(self.state().speed_scaling, 1e-3) + 5.0
        deadline = time.monotonic() + timeout
        seq = self._latest().status.seq - 1
        while True:
            self._latest()  # raises Unavailable when the controller is gone
            with self._cond:
                new = [x for x in self._history if x.status.seq > seq]
            for smp in new:
                st = smp.status
                seq = st.seq
                # the motion starts when the arm first moves (or the program is done)
                # after this program started: the controller's planning time is not
                # part of the motion
                if t_start is None and smp.started == pid and (
                    float(np.abs(st.qd).max()) >= STILL or smp.done == pid
                ):
                    t_start = st.stamp
                if t_start is not None and t_done is None and (
                    float(np.abs(st.qd).max()) < STILL or smp.done == pid
                ):
                    t_done = st.stamp  # the joints stand still again: the motion ended
                if st.safety_mode == SafetyMode.PROTECTIVE_STOP:
                    return self._outcome(st, q_target, t_start, "protective stop")
                still = float(np.abs(st.qd).max()) < STILL
                if st.runtime_state == RuntimeState.STOPPED and still:
                    if smp.done == pid:
                        return self._outcome(st, q_target, t_start, "", t_done)
                    if smp.done > pid:
                        return self._outcome(st, q_target, t_start, "stopped")
                    if smp.started == pid and smp.done < pid:
                        # ours started and stopped without writing its end marker: a
                        # runtime error in the controller (limits, singularity, ...)
                        return self._outcome(st, q_target, t_start, "program ended early")
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeadlineExceeded(
                    f"UR controller did not finish program {pid} within {timeout:.1f} s "
                    f"(messages {self.messages[-3:]})")
            self.wait_state(seq, min(left, 0.5))

    def _outcome(self, st: ArmStatus, q_target: np.ndarray, t_start: float | None,
                 reason: str, t_end: float | None = None) -> MotionOutcome:
        reached = reason == "" and float(np.abs(st.q - q_target).max()) <= self.options.goal_tolerance
        if reason == "" and not reached:
            reason = "target not reached"
        end = st.stamp if t_end is None else t_end
        duration = end - t_start if t_start is not None else 0.0
        return MotionOutcome(st, reached, duration, reason)

    def move_j(self, cmd: MoveJCommand) -> MotionOutcome:
        pid = self._next_pid()
        prof = (trapezoid_for_duration(cmd.path.length, cmd.time) if cmd.time > 0
                else trapezoid(cmd.path.length, cmd.speed, cmd.acceleration))
        script = urscript.movej_program(pid, cmd.q, cmd.acceleration, cmd.speed, cmd.time,
                                        self.T_flange_tcp)
        return self._run_motion(script, pid, cmd.q, prof.duration)

    def move_l(self, cmd: MoveLCommand) -> MotionOutcome:
        pid = self._next_pid()
        prof = (trapezoid_for_duration(cmd.path.length, cmd.time) if cmd.time > 0
                else trapezoid(cmd.path.length, cmd.speed, cmd.acceleration))
        script = urscript.movel_program(pid, cmd.T_base_tcp, cmd.acceleration, cmd.speed, cmd.time,
                                        cmd.T_flange_tcp)
        return self._run_motion(script, pid, cmd.q, prof.duration)

    def stop(self, deceleration: float) -> ArmStatus:
        self._latest()
        self._send(urscript.stop_program(self._next_pid(), deceleration))
        return self.state()

    def set_speed_scaling(self, scaling: float) -> ArmStatus:
        if not self._input_recipe:
            raise FailedPrecondition("the controller's RTDE speed slider inputs are in use elsewhere")
        self._latest()
        pkg = rtde.encode_data(self._input_recipe, self._in_types, [1, float(scaling)])
        try:
            assert self._rtde is not None
            self._rtde.sendall(pkg)
        except (OSError, AssertionError) as e:
            self._lost(str(e))
            raise Unavailable(f"RTDE send failed: {e}") from None
        smp = self._wait(lambda s: abs(s.speed_scaling - scaling) < 1e-9, 2.0, "speed slider")
        return smp.status

    def clear_protective_stop(self) -> ArmStatus:
        st = self.state()
        if st.safety_mode != SafetyMode.PROTECTIVE_STOP:
            raise FailedPrecondition("no protective stop to clear")
        assert self._dash is not None
        with contextlib.suppress(OSError, ConnectionError):
            log.info("dashboard: %s", self._dash.request("close safety popup"))
        try:
            reply = self._dash.request("unlock protective stop")
        except (OSError, ConnectionError) as e:
            self._lost(f"dashboard: {e}")
            raise Unavailable(f"UR dashboard connection lost: {e}") from None
        if not reply.startswith("Protective stop releasing"):
            raise FailedPrecondition(f"the controller refused to unlock the protective stop: {reply}")
        smp = self._wait(lambda s: s.safety_mode == SafetyMode.NORMAL, 5.0, "unlock protective stop")
        return replace(smp.status)

    def close(self) -> None:
        super().close()
        with self._conn_lock:
            self._teardown()
