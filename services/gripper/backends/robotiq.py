"""Robotiq 2F-85 driver: Modbus RTU registers (115200 8N1, slave 9) via pymodbus.

Robot output (write 3 registers at 0x03E8, 6 bytes, high byte first)::

    byte 0 ACTION REQUEST  bit0 rACT (activate), bit3 rGTO (go to), bit4 rATR, bit5 rARD
    byte 1, 2 reserved
    byte 3 rPR position request  0 = open .. 255 = closed
    byte 4 rSP speed             0 .. 255
    byte 5 rFR force             0 .. 255

Gripper input (read 3 registers at 0x07D0)::

    byte 0 GRIPPER STATUS  bit0 gACT, bit3 gGTO, bits 4-5 gSTA (3 = activation done),
                           bits 6-7 gOBJ (0 moving, 1 contact opening, 2 contact closing,
                           3 at requested position)
    byte 1 reserved
    byte 2 FAULT           low nibble gFLT, high nibble kFLT
    byte 3 gPR position request echo, byte 4 gPO position, byte 5 gCU current (~10 mA/count)

These are the frames of Robotiq's manual (e.g. close at full speed and force:
``09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29``); tests/gripper pins them byte for
byte. Holding = gOBJ 1 or 2. Activation (which cycles the fingers) is done on the first
motion command when gSTA != 3, never at connect or from the health probe. Aperture = 85 mm * (1 - gPO / 255) (linear; the real
fingers meet near gPO 227-230, so a calibrated map is a per-unit refinement).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

from eyegrasp.errors import Aborted, DeadlineExceeded, FailedPrecondition, Unavailable
from services.gripper.backends.modbus_link import ModbusLink
from services.gripper.core import Command, GripperBackend, GripperState, HandSpec
from services.gripper.options import GripperOptions

OUTPUT = 0x03E8
STATUS = 0x07D0
T = TypeVar("T")
DEFAULT_SLAVE = 9
DEFAULT_BAUD = 115200
RACT, RGTO = 0x01, 0x08
GSTA_ACTIVE = 3
OBJ_MOVING, OBJ_CONTACT_OPENING, OBJ_CONTACT_CLOSING, OBJ_AT_POSITION = range(4)

FAULTS = {
    0x05: "action delayed: activation (re-activation) must complete first",
    0x07: "the activation bit must be set before the action",
    0x08: "maximum operating temperature exceeded (>= 85 C): let it cool",
    0x09: "no communication during at least 1 second",
    0x0A: "under minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault: contact Robotiq support",
    0x0D: "activation fault: check that no interference or other error occurred",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}
# Minor faults that do not stop motion on their own (they clear when the action starts).
_MINOR = {0x05, 0x07}


def command_registers(act: bool, go: bool, position: int, speed: int, force: int) -> list[int]:
    """The 3 output registers (high byte first)."""
    for name, v in (("position", position), ("speed", speed), ("force", force)):
        if not 0 <= v <= 255:
            raise ValueError(f"{name} must be 0..255, got {v}")
    action = (RACT if act else 0) | (RGTO if go else 0)
    return [action << 8, position, (speed << 8) | force]


def decode_status(regs: list[int]) -> dict[str, int]:
    if len(regs) != 3:
        raise ValueError(f"expected 3 status registers, got {len(regs)}")
    b = [regs[0] >> 8, regs[0] & 0xFF, regs[1] >> 8, regs[1] & 0xFF, regs[2] >> 8, regs[2] & 0xFF]
    st = b[0]
    return {"gACT": st & 1, "gGTO": (st >> 3) & 1, "gSTA": (st >> 4) & 3, "gOBJ": (st >> 6) & 3,
            "gFLT": b[2] & 0x0F, "kFLT": b[2] >> 4, "gPR": b[3], "gPO": b[4], "gCU": b[5]}


def fault_text(s: dict[str, int]) -> str:
    g = s["gFLT"]
    if g == 0 or g in _MINOR:
        return ""
    return f"gFLT 0x{g:02X}: {FAULTS.get(g, 'unknown fault')}"


class Robotiq2F85Backend(GripperBackend):
    name = "robotiq2f85"

    def __init__(self, spec: HandSpec, link: ModbusLink, *, poll_period_s: float = 0.01,
                 motion_timeout_s: float = 5.0, activation_timeout_s: float = 5.0,
                 **kw: float) -> None:
        super().__init__(spec, **kw)
        self.link = link
        self.poll_period_s = poll_period_s
        self.motion_timeout_s = motion_timeout_s
        self.activation_timeout_s = activation_timeout_s

    @classmethod
    def from_options(cls, spec: HandSpec, o: GripperOptions) -> Robotiq2F85Backend:
        link = ModbusLink(o.device or "/dev/ttyUSB0", baud=o.baud or DEFAULT_BAUD,
                          slave_id=o.slave_id or DEFAULT_SLAVE, timeout=o.io_timeout_s)
        return cls(spec, link, poll_period_s=o.poll_period_s, motion_timeout_s=o.motion_timeout_s,
                   default_force=o.default_force, default_speed=o.default_speed)

    # -- link -----------------------------------------------------------------------------
    def _io(self, fn: Callable[..., T], *a: Any) -> T:
        try:
            return fn(*a)
        except Unavailable:
            self._mark_lost()
            raise

    def _status(self) -> dict[str, int]:
        return decode_status(self._io(self.link.read_holding, STATUS, 3))

    def _connect(self) -> None:
        # Only check that it answers: activation moves the fingers (a full open/close
        # cycle), so it happens on the first motion command, never from a health probe.
        self.link.open()
        try:
            self._status()
        except BaseException:
            self.link.close()
            raise

    def _activate(self) -> None:
        """Reset (rACT 0) then activate (rACT 1) and wait for gSTA = 3 (the fingers cycle)."""
        self._io(self.link.write, OUTPUT, command_registers(False, False, 0, 0, 0))
        self._io(self.link.write, OUTPUT, command_registers(True, False, 0, 0, 0))
        deadline = time.monotonic() + self.activation_timeout_s
        while (s := self._status())["gSTA"] != GSTA_ACTIVE:
            if time.monotonic() > deadline:
                raise Unavailable(f"{self.link.where()}: activation not complete within "
                                  f"{self.activation_timeout_s} s (gSTA={s['gSTA']}, "
                                  f"gFLT=0x{s['gFLT']:02X})")
            time.sleep(self.poll_period_s)  # device poll period

    def _disconnect(self) -> None:
        self.link.close()

    # -- state ------------------------------------------------------------------------------
    def _to_state(self, s: dict[str, int]) -> GripperState:
        p = s["gPO"] / 255.0
        moving = s["gGTO"] == 1 and s["gOBJ"] == OBJ_MOVING
        return GripperState(
            kind=self.spec.kind, model=self.spec.model, position=p,
            aperture=self.spec.aperture(p), moving=moving,
            holding=s["gOBJ"] in (OBJ_CONTACT_OPENING, OBJ_CONTACT_CLOSING),
            current=s["gCU"] * 0.010, fault=fault_text(s), stamp=time.time(),
        )

    def _read_state(self) -> GripperState:
        return self._to_state(self._status())

    def _halt(self, s: dict[str, int], cmd: Command) -> None:
        """Stop where the fingers are: request the current position."""
        self._io(self.link.write, OUTPUT, command_registers(
            True, True, s["gPO"], round(cmd.speed * 255), round(cmd.force * 255)))

    def _execute(self, cmd: Command, timeout: float | None) -> GripperState:
        s = self._status()
        if fault := fault_text(s):
            raise FailedPrecondition(f"gripper fault: {self.link.where()}: {fault}")
        if s["gSTA"] != GSTA_ACTIVE:
            self._activate()
        pos = round(cmd.position * 255)
        regs = command_registers(True, True, pos, round(cmd.speed * 255), round(cmd.force * 255))
        self._io(self.link.write, OUTPUT, regs)
        limit = self.motion_timeout_s if timeout is None else min(timeout, self.motion_timeout_s)
        deadline = time.monotonic() + limit
        while True:
            s = self._status()
            self._observe(self._to_state(s))
            if fault := fault_text(s):
                raise FailedPrecondition(f"gripper fault during the motion: {fault}")
            # Done once the request echo shows our target and the object status settled.
            if s["gPR"] == pos and s["gOBJ"] != OBJ_MOVING:
                return self._to_state(s)
            if self._stop_requested():
                self._halt(s, cmd)
                raise Aborted(f"{self.link.where()}: motion cancelled at gPO={s['gPO']}")
            if time.monotonic() > deadline:
                self._halt(s, cmd)
                raise DeadlineExceeded(f"{self.link.where()}: motion to {cmd.position:.3f} not "
                                       f"done within {limit:.2f} s (gPO={s['gPO']})")
            time.sleep(self.poll_period_s)  # device poll period
