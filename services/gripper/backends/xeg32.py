"""HIWIN XEG-32 driver: Modbus RTU (115200 8N1, slave 1) via pymodbus.

UNVERIFIED REGISTER MAP. shared/notes/hardware.md has one public source for the
XEG-32's Modbus interface: 0x0600 model, 0x0610 reset, 0x0620 stop, 0x0630 move
(distance, speed, flag), 0x0640 expert mode (incl. grip force), status input
register 0x0301. Register widths, units and status bits are not in that source; this
driver assumes the layout below (docs/gripper.md repeats it). Check it against
HIWIN's XEG manual before connecting a real gripper, and change only the constants
here (the fake device imports them, so the tests follow).

    0x0600 holding, 1 reg   model code (read; 32 expected, a mismatch is logged)
    0x0610 holding, 1 reg   reset: write 1 -> clear alarm, home (jaws open), ready
    0x0620 holding, 1 reg   stop: write 1
    0x0630 holding, 3 regs  move: [travel 0.01 mm from open (0..3200), speed mm/s (1..80),
                            flag 1 = start]
    0x0640 holding, 4 regs  expert move: [travel 0.01 mm, speed mm/s, force % (40..100),
                            flag 1 = start]
    0x0301 input, 3 regs    [status bits, travel 0.01 mm, alarm code]
                            bit0 ready (homed), bit1 moving, bit2 in position,
                            bit3 gripping (stopped on an object with force), bit4 alarm

Every motion uses the expert move with the force (Open with the default force, so an
inside grasp grips); the plain move 0x0630 is not used. An un-homed
gripper is reset (homed) on the first motion command, never at connect or from the
health probe. Force
fractions below the device minimum of 40 % are raised to 40 %. Holding = bit3.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, TypeVar

from eyegrasp.errors import Aborted, DeadlineExceeded, FailedPrecondition, Unavailable
from services.gripper.backends.modbus_link import ModbusLink
from services.gripper.core import Command, GripperBackend, GripperState, HandSpec
from services.gripper.options import GripperOptions

log = logging.getLogger("eyegrasp.gripper.xeg32")

REG_MODEL = 0x0600
REG_RESET = 0x0610
REG_STOP = 0x0620
REG_MOVE = 0x0630
REG_EXPERT = 0x0640
REG_STATUS = 0x0301
MODEL_CODE = 32
T = TypeVar("T")
DEFAULT_SLAVE = 1
DEFAULT_BAUD = 115200
TRAVEL_MAX = 3200  # 0.01 mm units: 32 mm stroke
SPEED_MAX = 80  # mm/s
FORCE_MIN, FORCE_MAX = 40, 100  # %
B_READY, B_MOVING, B_INPOS, B_GRIP, B_ALARM = 1, 2, 4, 8, 16


def force_percent(fraction: float) -> int:
    return min(FORCE_MAX, max(FORCE_MIN, round(100 * fraction)))


def speed_mm_s(fraction: float) -> int:
    return min(SPEED_MAX, max(1, round(SPEED_MAX * fraction)))


class Xeg32Backend(GripperBackend):
    name = "xeg32"

    def __init__(self, spec: HandSpec, link: ModbusLink, *, poll_period_s: float = 0.01,
                 motion_timeout_s: float = 5.0, home_timeout_s: float = 5.0,
                 position_tolerance: float = 0.02, **kw: float) -> None:
        super().__init__(spec, **kw)
        self.link = link
        self.poll_period_s = poll_period_s
        self.motion_timeout_s = motion_timeout_s
        self.home_timeout_s = home_timeout_s
        self.tolerance = position_tolerance
        self.model_code: int | None = None

    @classmethod
    def from_options(cls, spec: HandSpec, o: GripperOptions) -> Xeg32Backend:
        link = ModbusLink(o.device or "/dev/ttyUSB0", baud=o.baud or DEFAULT_BAUD,
                          slave_id=o.slave_id or DEFAULT_SLAVE, timeout=o.io_timeout_s)
        return cls(spec, link, poll_period_s=o.poll_period_s, motion_timeout_s=o.motion_timeout_s,
                   position_tolerance=o.position_tolerance, default_force=o.default_force,
                   default_speed=o.default_speed)

    def _io(self, fn: Callable[..., T], *a: Any) -> T:
        try:
            return fn(*a)
        except Unavailable:
            self._mark_lost()
            raise

    def _status(self) -> tuple[int, int, int]:
        bits, travel, alarm = self._io(self.link.read_input, REG_STATUS, 3)
        return bits, travel, alarm

    def _connect(self) -> None:
        self.link.open()
        try:
            self.model_code = self._io(self.link.read_holding, REG_MODEL, 1)[0]
            if self.model_code != MODEL_CODE:
                log.warning("%s: model register reads %d, expected %d (XEG-32); the register "
                            "map is unverified", self.link.where(), self.model_code, MODEL_CODE)
            self._status()  # homing moves the jaws: it waits for the first motion command
        except BaseException:
            self.link.close()
            raise

    def _home(self) -> None:
        self._io(self.link.write, REG_RESET, [1])
        deadline = time.monotonic() + self.home_timeout_s
        while not (bits := self._status()[0]) & B_READY:
            if time.monotonic() > deadline:
                raise Unavailable(f"{self.link.where()}: not ready within {self.home_timeout_s} s "
                                  f"after reset (status 0x{bits:02X})")
            time.sleep(self.poll_period_s)  # device poll period

    def _disconnect(self) -> None:
        self.link.close()

    def _to_state(self, bits: int, travel: int, alarm: int) -> GripperState:
        p = min(1.0, max(0.0, travel / TRAVEL_MAX))
        fault = f"alarm code {alarm}" if bits & B_ALARM else ""
        return GripperState(kind=self.spec.kind, model=self.spec.model, position=p,
                            aperture=self.spec.aperture(p), moving=bool(bits & B_MOVING),
                            holding=bool(bits & B_GRIP), current=0.0, fault=fault,
                            stamp=time.time())

    def _read_state(self) -> GripperState:
        return self._to_state(*self._status())

    def _execute(self, cmd: Command, timeout: float | None) -> GripperState:
        bits, _, alarm = self._status()
        if bits & B_ALARM:
            raise FailedPrecondition(f"gripper fault: {self.link.where()}: alarm code {alarm}; "
                                     "clear the cause, then reset")
        if not bits & B_READY:
            self._home()
        travel = round(cmd.position * TRAVEL_MAX)
        # Every motion is an expert move with force, so that opening onto an object held
        # from the inside grips it as closing does (the plain move 0x0630 has no force).
        self._io(self.link.write, REG_EXPERT,
                 [travel, speed_mm_s(cmd.speed), force_percent(cmd.force), 1])
        limit = self.motion_timeout_s if timeout is None else min(timeout, self.motion_timeout_s)
        deadline = time.monotonic() + limit
        while True:
            bits, now, alarm = self._status()
            self._observe(self._to_state(bits, now, alarm))
            if bits & B_ALARM:
                raise FailedPrecondition(f"gripper fault during the motion: alarm code {alarm}")
            done = not bits & B_MOVING and (
                bits & B_GRIP
                or (bits & B_INPOS and abs(now - travel) <= self.tolerance * TRAVEL_MAX))
            if done:
                return self._to_state(bits, now, alarm)
            if self._stop_requested():
                self._io(self.link.write, REG_STOP, [1])
                raise Aborted(f"{self.link.where()}: motion cancelled at travel {now / 100:.2f} mm")
            if time.monotonic() > deadline:
                self._io(self.link.write, REG_STOP, [1])
                raise DeadlineExceeded(f"{self.link.where()}: motion to {cmd.position:.3f} not "
                                       f"done within {limit:.2f} s")
            time.sleep(self.poll_period_s)  # device poll period
