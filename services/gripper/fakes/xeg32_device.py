"""A HIWIN XEG-32 behind pymodbus' RTU server on a pty, with the driver's (UNVERIFIED)
register map: see services/gripper/backends/xeg32.py.

Firmware model (wall clock): starts un-homed; reset homes it (jaws open) after
``home_s`` and sets ready; a move/expert move with flag 1 travels at the commanded
mm/s, stops on an object at ``contact_travel`` with the gripping bit (expert move,
i.e. with force), or sets in-position at the target. Speeds/forces outside the
device ranges are refused with Modbus exception 3 (illegal data value).
``inject_alarm(code)`` stops it with the alarm bit; ``clear_alarm()`` drops the
alarm and, like a reset-needing device, clears ready.
"""

from __future__ import annotations

import time

from services.gripper.backends import xeg32 as x
from services.gripper.fakes.modbus_device import FakeModbusDevice, RegisterModel

ILLEGAL_ADDRESS, ILLEGAL_VALUE = 2, 3


class Xeg32Model(RegisterModel):
    space = (x.REG_STATUS, x.REG_EXPERT + 4 - x.REG_STATUS)

    def __init__(self, *, speed_scale: float = 1.0, home_s: float = 0.2) -> None:
        super().__init__()
        self.speed_scale = speed_scale  # >1 runs the jaws faster than real (tests)
        self.home_s = home_s
        self.ready = False
        self.homing_since: float | None = None
        self.travel = 0.0
        self.target = 0.0
        self.speed = 0.0  # 0.01 mm/s
        self.moving = False
        self.gripping = False
        self.inpos = True
        self.expert = False
        self.alarm = 0
        self.contact_travel: int | None = None
        self.inside_travel: int | None = None  # opening stops here (inside grasp)
        self.move_commands = 0
        self._t = time.monotonic()

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        if self.homing_since is not None and now - self.homing_since >= self.home_s:
            self.homing_since, self.ready, self.travel, self.inpos = None, True, 0.0, True
        if not self.moving or self.alarm:
            return
        err = self.target - self.travel
        step = max(-self.speed * dt, min(self.speed * dt, err))
        new = self.travel + step
        c = self.contact_travel
        ci = self.inside_travel
        if (c is not None and step > 0 and self.travel <= c < new) or \
                (ci is not None and step < 0 and new < ci <= self.travel):
            self.travel, self.moving = float(c if step > 0 else ci), False  # type: ignore[arg-type]
            self.gripping, self.inpos = self.expert, not self.expert
            return
        self.travel = new
        if abs(self.target - new) < 1e-9:
            self.moving, self.inpos = False, True

    def on_write(self, address: int, values: list[int], regs: list[int], start: int) -> int | None:
        self._advance()
        if address == x.REG_RESET and values == [1]:
            self.alarm, self.moving, self.gripping = 0, False, False
            self.ready, self.homing_since = False, time.monotonic()
            return None
        if address == x.REG_STOP and values == [1]:
            self.moving = False
            return None
        if address in (x.REG_MOVE, x.REG_EXPERT):
            want = 3 if address == x.REG_MOVE else 4
            if len(values) != want:
                return ILLEGAL_ADDRESS
            travel, speed, flag = values[0], values[1], values[-1]
            force = values[2] if address == x.REG_EXPERT else x.FORCE_MIN
            if not (0 <= travel <= x.TRAVEL_MAX and 1 <= speed <= x.SPEED_MAX
                    and x.FORCE_MIN <= force <= x.FORCE_MAX and flag == 1):
                return ILLEGAL_VALUE
            if not self.ready or self.alarm:
                return None  # ignored until homed / reset
            self.move_commands += 1
            self.target, self.speed = float(travel), speed * 100.0 * self.speed_scale
            self.expert = address == x.REG_EXPERT
            self.moving = abs(self.target - self.travel) > 1e-9
            self.gripping = False
            self.inpos = not self.moving
            return None
        return ILLEGAL_ADDRESS

    def on_read(self, address: int, count: int, regs: list[int], start: int) -> int | None:
        self._advance()
        bits = ((x.B_READY if self.ready else 0) | (x.B_MOVING if self.moving else 0)
                | (x.B_INPOS if self.inpos and not self.moving else 0)
                | (x.B_GRIP if self.gripping else 0) | (x.B_ALARM if self.alarm else 0))
        i = x.REG_STATUS - start
        regs[i], regs[i + 1], regs[i + 2] = bits, round(self.travel), self.alarm
        regs[x.REG_MODEL - start] = x.MODEL_CODE
        return None


class FakeXeg32(FakeModbusDevice):
    def __init__(self, *, slave_id: int = x.DEFAULT_SLAVE, **model_kw: float) -> None:
        super().__init__(Xeg32Model(**model_kw), slave_id)
        self.m: Xeg32Model = self.model  # type: ignore[assignment]

    def set_object_travel(self, travel: int | None) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.contact_travel = travel

    def set_inside_travel(self, travel: int | None) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.inside_travel = travel

    def inject_alarm(self, code: int = 3) -> None:
        with self.m.lock:
            self.m._advance()
            self.m.alarm, self.m.moving = code, False

    def clear_alarm(self) -> None:
        with self.m.lock:
            self.m.alarm, self.m.ready = 0, False
