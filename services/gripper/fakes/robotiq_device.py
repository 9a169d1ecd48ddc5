"""A Robotiq 2F-85 behind pymodbus' RTU server on a pty (the register map of its manual).

Firmware model (wall clock): activation (rACT 0 -> 1) takes ``activation_s`` with
gSTA 1, then gSTA 3; with rGTO set the fingers move to rPR at a speed set by rSP
(20..150 mm/s scaled into counts/s), stop on an object at ``contact_count`` with
gOBJ 2 (contact while closing) and a current that grows with rFR, or reach rPR with
gOBJ 3. gGTO without activation raises the minor fault 0x07. ``inject_fault(code)``
sets gFLT (e.g. 0x0E overcurrent) and stops the fingers; ``clear_fault()`` clears it
and, like the real gripper, leaves it needing re-activation (gSTA 0).
"""

from __future__ import annotations

import time

from services.gripper.backends import robotiq as rq
from services.gripper.fakes.modbus_device import FakeModbusDevice, RegisterModel


class Robotiq2F85Model(RegisterModel):
    space = (rq.OUTPUT, rq.STATUS - rq.OUTPUT + 3)

    def __init__(self, *, full_stroke_s: float = 0.567, activation_s: float = 0.5) -> None:
        super().__init__()
        self.full_stroke_s = full_stroke_s
        self.activation_s = activation_s
        self.act = self.gto = 0
        self.pr = self.sp = self.fr = 0
        self.pos = 0.0
        self.sta = 0
        self.obj = rq.OBJ_AT_POSITION
        self.flt = 0
        self.contact_count: int | None = None
        self.inside_count: int | None = None  # opening stops here (inside grasp)
        self._act_started = 0.0
        self._t = time.monotonic()
        self.go_commands = 0

    # -- physics ----------------------------------------------------------------------------
    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        if self.sta == 1 and now - self._act_started >= self.activation_s:
            self.sta = rq.GSTA_ACTIVE
        if self.sta != rq.GSTA_ACTIVE or not self.gto or self.flt:
            return
        rate = 255.0 / self.full_stroke_s * (0.13 + 0.87 * self.sp / 255.0)
        err = self.pr - self.pos
        if abs(err) < 1e-9:
            if self.obj == rq.OBJ_MOVING:
                self.obj = rq.OBJ_AT_POSITION
            return
        if (self.obj == rq.OBJ_CONTACT_CLOSING and err > 0) or \
                (self.obj == rq.OBJ_CONTACT_OPENING and err < 0):
            return  # still pressing on the object
        step = max(-rate * dt, min(rate * dt, err))
        new = self.pos + step
        c = self.contact_count
        if c is not None and step > 0 and self.pos <= c < new:
            self.pos, self.obj = float(c), rq.OBJ_CONTACT_CLOSING
            return
        ci = self.inside_count
        if ci is not None and step < 0 and new < ci <= self.pos:
            self.pos, self.obj = float(ci), rq.OBJ_CONTACT_OPENING
            return
        self.pos = new
        self.obj = rq.OBJ_AT_POSITION if abs(self.pr - new) < 1e-9 else rq.OBJ_MOVING

    def _current(self) -> int:
        if self.obj in (rq.OBJ_CONTACT_CLOSING, rq.OBJ_CONTACT_OPENING):
            return 10 + round(50 * self.fr / 255)
        return 10 if self.obj == rq.OBJ_MOVING else 0

    # -- register hooks ------------------------------------------------------------------------
    def on_write(self, address: int, values: list[int], regs: list[int], start: int) -> int | None:
        if address != rq.OUTPUT or len(values) != 3:
            return 2  # ILLEGAL DATA ADDRESS: only the 3-register output block is writable
        self._advance()
        action = values[0] >> 8
        act, gto = action & rq.RACT, (action & rq.RGTO) >> 3
        pr, sp, fr = values[1] & 0xFF, values[2] >> 8, values[2] & 0xFF
        if not act:
            self.act = self.gto = 0
            self.sta = 0
            return None
        if not self.act:
            self.act, self.sta, self._act_started = 1, 1, time.monotonic()
        if gto and self.sta != rq.GSTA_ACTIVE:
            self.flt = self.flt or 0x07
            return None
        if self.flt in (0x05, 0x07):
            self.flt = 0
        if gto:
            self.go_commands += 1
            if pr != self.pr or not self.gto:
                self.obj = rq.OBJ_MOVING
        self.gto, self.pr, self.sp, self.fr = gto, pr, sp, fr
        return None

    def on_read(self, address: int, count: int, regs: list[int], start: int) -> int | None:
        self._advance()
        status = self.act | (self.gto << 3) | (self.sta << 4) | (self.obj << 6)
        i = rq.STATUS - start
        # bytes: status, reserved | fault, rPR echo | position, current
        regs[i] = status << 8
        regs[i + 1] = (self.flt << 8) | self.pr
        regs[i + 2] = (round(self.pos) << 8) | self._current()
        return None


class FakeRobotiq2F85(FakeModbusDevice):
    def __init__(self, *, slave_id: int = rq.DEFAULT_SLAVE, transport: str = "serial",
                 **model_kw: float) -> None:
        super().__init__(Robotiq2F85Model(**model_kw), slave_id, transport=transport)
        self.m: Robotiq2F85Model = self.model  # type: ignore[assignment]

    def set_object_count(self, count: int | None) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.contact_count = count

    def set_inside_count(self, count: int | None) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.inside_count = count

    def inject_fault(self, code: int = 0x0E) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.flt = code

    def clear_fault(self) -> None:
        with self.m.lock:
            self.m.flt = 0
            self.m.act = self.m.gto = 0
            self.m.sta = 0  # needs re-activation, as the real gripper after a major fault
