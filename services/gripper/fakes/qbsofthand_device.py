"""A qbSoftHand on a pseudo-terminal: parses and answers real qbrobotics frames.

Firmware model (real time, wall clock): the motor follows the commanded reference
at ``ticks_per_s``; an object stops it at ``contact_ticks``. Motor current is
``i_free`` while moving freely, ~0 at rest, and while pushing on the object grows with
the position error like the firmware's position loop, ``min(k_mA * error, i_limit)``.

Answers: ping (4-byte serial number on v7.1+), get info (long ASCII reply with the
firmware version), get param list (long reply, the 50-byte slot table with the
position limits as parameter 11), activate / get activate, set inputs and the
acknowledged set-inputs of its API version (147 on v6, 148 on v7 where 147 is
activate-ack), get measurements (3 x int16), get currents (2 x int16 mA). A frame
with a wrong checksum is ignored (``rejected``), as the firmware does.

Fault injection: ``cut_power()`` (the motor driver drops out: activation reads 0),
``silence()``/``resume()`` (USB link dead / back), ``corrupt_next_replies(n)``.
"""

from __future__ import annotations

import struct
import threading
import time

from services.gripper.backends import qbproto as qb
from services.gripper.fakes.pty import PtyDevice


class FakeQbSoftHand:
    def __init__(self, *, device_id: int = 1, firmware: str = "7.2.1",
                 limits: tuple[int, int] = (0, 19000), ticks_per_s: float = 19000.0,
                 serial_number: int = 60_010_123, i_free_ma: int = 120,
                 k_ma_per_tick: float = 0.5, i_limit_ma: int = 750) -> None:
        self.device_id = device_id
        self.firmware = firmware
        self.version = qb.firmware_version(f"Firmware version: {firmware}")
        self.limits = limits
        self.ticks_per_s = ticks_per_s
        self.serial_number = serial_number
        self.i_free_ma = i_free_ma
        self.k = k_ma_per_tick
        self.i_limit_ma = i_limit_ma
        self.contact_ticks: int | None = None
        self.active = False
        self.power_cut = False
        self.silent = False
        self._corrupt = 0
        self.rejected = 0
        self.received: list[qb.Frame] = []
        self.set_inputs_count = 0
        self._lock = threading.Lock()
        self._pos = float(limits[0])
        self._ref = float(limits[0])
        self._t = time.monotonic()
        self._reader = qb.FrameReader(replies=False)
        self.pty = PtyDevice(self._on_bytes, name="fake-qbsofthand")

    @property
    def path(self) -> str:
        return self.pty.slave_path

    # -- fault injection ----------------------------------------------------------------
    def set_object_ticks(self, ticks: int | None) -> None:
        with self._lock:
            self._advance()
            self.contact_ticks = ticks

    def cut_power(self) -> None:
        with self._lock:
            self._advance()
            self.power_cut = True
            self.active = False

    def restore_power(self) -> None:
        with self._lock:
            self.power_cut = False

    def silence(self) -> None:
        self.silent = True

    def resume(self) -> None:
        self.silent = False

    def corrupt_next_replies(self, n: int = 1) -> None:
        self._corrupt = n

    def close(self) -> None:
        self.pty.close()

    # -- physics ------------------------------------------------------------------------
    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        if not self.active:
            return
        step = self.ticks_per_s * dt
        err = self._ref - self._pos
        move = max(-step, min(step, err))
        new = self._pos + move
        if self.contact_ticks is not None and move > 0 and self._pos <= self.contact_ticks < new:
            new = float(self.contact_ticks)
        self._pos = new

    def _current_ma(self) -> int:
        if not self.active:
            return 0
        err = self._ref - self._pos
        blocked = self.contact_ticks is not None and abs(self._pos - self.contact_ticks) < 1 \
            and err > 1
        if blocked:
            return int(min(self.k * err, self.i_limit_ma))
        return self.i_free_ma if abs(err) > 1 else 0

    # -- firmware -----------------------------------------------------------------------
    def _on_bytes(self, chunk: bytes) -> None:
        before = self._reader.bad_checksums
        frames = self._reader.feed(chunk)
        self.rejected += self._reader.bad_checksums - before
        for f in frames:
            if f.device_id != self.device_id:
                continue  # another device on the bus
            self.received.append(f)
            if self.silent:
                continue
            reply = self._handle(f)
            if reply is not None:
                if self._corrupt:
                    self._corrupt -= 1
                    reply = reply[:-1] + bytes([reply[-1] ^ 0xFF])
                self.pty.write(reply)

    def _reply(self, cmd: int, data: bytes = b"") -> bytes:
        return qb.encode(self.device_id, cmd, data)

    def _handle(self, f: qb.Frame) -> bytes | None:
        v7 = self.version[0] >= 7
        with self._lock:
            self._advance()
            c = f.cmd
            if c == qb.CMD_PING:
                sn = struct.pack(">I", self.serial_number) if self.version >= (7, 1, 0) else b""
                return self._reply(c, sn)
            if c == qb.CMD_GET_INFO:
                text = (f"Firmware version: v{self.firmware}\r\nDEVICE INFO\r\n"
                        f"ID: {self.device_id}\r\nPosition limits: {self.limits[0]} "
                        f"{self.limits[1]}\r\n")
                return qb.encode_long(self.device_id, c, text.encode("ascii"))
            if c == qb.CMD_GET_PARAM_LIST:
                if f.data != b"\x00\x00":
                    return self._reply(c, bytes([0]))  # set-parameter: refused (NACK)
                return qb.encode_long(self.device_id, c, self._param_table())
            if c == qb.CMD_ACTIVATE or (v7 and c == qb.CMD_ACTIVATE_ACK_V7):
                if len(f.data) != 1:
                    return None
                self.active = f.data[0] == qb.ACTIVE and not self.power_cut
                return self._reply(c, bytes([qb.ACK_OK])) if c != qb.CMD_ACTIVATE else None
            if c == qb.CMD_GET_ACTIVATE:
                return self._reply(c, bytes([qb.ACTIVE if self.active else 0]))
            ack_cmd = qb.CMD_SET_INPUTS_ACK_V7 if v7 else qb.CMD_SET_INPUTS_ACK_V6
            if c in (qb.CMD_SET_INPUTS, ack_cmd):
                if len(f.data) != 4:
                    return None
                ref, _ = qb.int16s(f.data)
                self.set_inputs_count += 1
                if self.active:
                    self._ref = float(max(self.limits[0], min(self.limits[1], ref)))
                return self._reply(c, bytes([qb.ACK_OK])) if c == ack_cmd else None
            if c == qb.CMD_GET_INPUTS:
                return self._reply(c, qb.pack_int16s([int(self._ref), 0]))
            if c == qb.CMD_GET_MEASUREMENTS:
                p = round(self._pos)
                return self._reply(c, qb.pack_int16s([p, p, p]))
            if c == qb.CMD_GET_CURRENTS:
                return self._reply(c, qb.pack_int16s([self._current_ma(), 0]))
            return None  # unknown command: the firmware stays silent

    def _param_table(self) -> bytes:
        inf, sup = self.limits
        slots = [
            qb.param_slot(qb.TYPE_UINT8, [self.device_id], "1 - ID:"),
            qb.param_slot(qb.TYPE_FLOAT, [0.05, 0.0, 0.02], "2 - Position PID [P, I, D]:"),
            qb.param_slot(qb.TYPE_FLOAT, [0.2, 0.002, 0.0], "3 - Current PID [P, I, D]:"),
            qb.param_slot(qb.TYPE_FLAG, [1], "4 - Startup Activation:"),
            qb.param_slot(qb.TYPE_FLAG, [0], "5 - Input mode:"),
            qb.param_slot(qb.TYPE_FLAG, [3], "6 - Control mode:"),
            qb.param_slot(qb.TYPE_UINT8, [1, 1, 1], "7 - Encoder resolutions:"),
            qb.param_slot(qb.TYPE_INT16, [0, 0, 0], "8 - Encoder offsets:"),
            qb.param_slot(qb.TYPE_FLOAT, [1.0, 1.0, 1.0], "9 - Encoder multipliers:"),
            qb.param_slot(qb.TYPE_FLAG, [1], "10 - Use position limits:"),
            qb.param_slot(qb.TYPE_INT32, [inf, sup, 0, 0], "11 - Position limits:"),
            qb.param_slot(qb.TYPE_INT32, [1000, -1000], "12 - Max steps:"),
            qb.param_slot(qb.TYPE_INT16, [self.i_limit_ma], "13 - Current limit:"),
        ]
        return bytes([len(slots)]) + b"".join(slots)
