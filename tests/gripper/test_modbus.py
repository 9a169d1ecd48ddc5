"""Robotiq 2F-85 and XEG-32 over Modbus RTU: wire bytes, register decoding, refusals.

CRCs here are computed by an independent CRC-16/MODBUS below, and the Robotiq frames
are the examples printed in Robotiq's 2F-85 manual.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from eyegrasp.errors import FailedPrecondition, Unavailable
from services.gripper.backends import robotiq as rq
from services.gripper.backends import xeg32 as x
from services.gripper.backends.modbus_link import ModbusLink
from services.gripper.backends.robotiq_urcap import RobotiqUrcapBackend
from services.gripper.core import hand_spec
from services.gripper.fakes.robotiq_device import FakeRobotiq2F85
from services.gripper.fakes.urcap_device import FakeUrcap
from services.gripper.fakes.xeg32_device import FakeXeg32


def crc16(data: bytes) -> bytes:
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes([crc & 0xFF, crc >> 8])


def rtu(hexstr: str) -> bytes:
    pdu = bytes.fromhex(hexstr)
    return pdu + crc16(pdu)


def test_crc_helper_matches_the_manual() -> None:
    assert rtu("09 10 03 E8 00 03 06 09 00 00 FF FF FF").hex() == "091003e8000306090000ffffff4229"


@pytest.fixture
def robotiq():
    dev = FakeRobotiq2F85(full_stroke_s=0.1, activation_s=0.02)
    b = rq.Robotiq2F85Backend(hand_spec("robotiq2f85"),
                              ModbusLink(dev.path, baud=115200, slave_id=9, timeout=0.2),
                              poll_period_s=0.003)
    yield dev, b
    b.close_connection()
    dev.close()


def test_robotiq_activation_and_close_bytes_are_the_manuals(robotiq) -> None:
    dev, b = robotiq
    b.connect()
    # connecting only reads the status (Robotiq manual example frame): nothing moves
    assert dev.frames_in == [bytes.fromhex("090307d00003040e")]
    st = b.close(force=1.0, speed=1.0)
    writes = [f for f in dev.frames_in if f[1] == 0x10]
    # the first command activates: reset (rACT 0), activate (rACT 1), then close at
    # full speed and force - the manual's frames, byte for byte
    assert writes[:3] == [bytes.fromhex("091003e80003060000000000007330"),
                          bytes.fromhex("091003e800030601000000000072e1"),
                          bytes.fromhex("091003e8000306090000ffffff4229")]
    assert st.position == 1.0 and not st.holding
    b.move_to(0.5, speed=0.5, force=0.25)
    writes = [f for f in dev.frames_in if f[1] == 0x10]
    assert writes[-1] == rtu("09 10 03 E8 00 03 06 09 00 00 80 80 40")


def test_robotiq_status_decoding() -> None:
    # gACT 1, gGTO 1, gSTA 3, gOBJ 2 -> 0b10111001 = 0xB9; fault 0x0E; gPR 0xFF, gPO 0x80,
    # gCU 0x2A
    s = rq.decode_status([0xB900, 0x0EFF, 0x802A])
    assert s == {"gACT": 1, "gGTO": 1, "gSTA": 3, "gOBJ": 2, "gFLT": 0x0E, "kFLT": 0,
                 "gPR": 0xFF, "gPO": 0x80, "gCU": 0x2A}
    assert "overcurrent" in rq.fault_text(s)
    assert rq.fault_text({**s, "gFLT": 0x07}) == ""  # minor: clears with the next action
    with pytest.raises(ValueError):
        rq.command_registers(True, True, 256, 0, 0)


def test_robotiq_fault_needs_reactivation(robotiq) -> None:
    dev, b = robotiq
    b.connect()
    dev.inject_fault(0x08)
    assert "temperature" in b.state().fault
    with pytest.raises(FailedPrecondition, match="temperature"):
        b.close()
    dev.clear_fault()  # the gripper now reads gSTA 0
    assert b.close(speed=1.0).position == 1.0  # the driver re-activated it
    assert b.state().fault == ""


def test_wrong_slave_is_unavailable() -> None:
    dev = FakeRobotiq2F85()
    b = rq.Robotiq2F85Backend(hand_spec("robotiq2f85"),
                              ModbusLink(dev.path, baud=115200, slave_id=7, timeout=0.05))
    try:
        with pytest.raises(Unavailable, match="slave 7"):
            b.connect()
    finally:
        dev.close()


@pytest.fixture
def xeg():
    dev = FakeXeg32(speed_scale=4.0, home_s=0.01)
    b = x.Xeg32Backend(hand_spec("xeg32"), ModbusLink(dev.path, baud=115200, slave_id=1,
                                                      timeout=0.2), poll_period_s=0.003)
    yield dev, b
    b.close_connection()
    dev.close()


def test_xeg_homes_at_connect_and_sends_the_mapped_registers(xeg) -> None:
    dev, b = xeg
    b.connect()
    assert b.model_code == x.MODEL_CODE
    assert dev.m.writes == []  # connecting does not move it
    b.move_to(0.0)
    assert dev.m.writes[0] == (x.REG_RESET, [1])  # it started un-homed: homed first
    b.close(force=0.1, speed=0.5)  # force below the device minimum -> 40 %
    b.open(speed=1.0)
    writes = [f for f in dev.frames_in if f[1] == 0x10]
    # expert move: FC16 at 0x0640, 4 registers [3200 (32.00 mm), 40 mm/s, 40 %, start]
    assert rtu("01 10 06 40 00 04 08 0C 80 00 28 00 28 00 01") in writes
    # open: also an expert move (default force 50 %, so inside grasps grip):
    # FC16 at 0x0640, [0, 80 mm/s, 50 %, start]
    assert writes[-1] == rtu("01 10 06 40 00 04 08 00 00 00 50 00 32 00 01")
    assert x.force_percent(0.75) == 75 and x.speed_mm_s(0.001) == 1


def test_xeg_device_refuses_out_of_range_values(xeg) -> None:
    dev, b = xeg
    b.connect()
    with pytest.raises(FailedPrecondition, match="exception code 3"):
        b.link.write(x.REG_EXPERT, [5000, 10, 50, 1])  # travel beyond the 32 mm stroke
    assert dev.m.move_commands == 0


def test_xeg_alarm(xeg) -> None:
    dev, b = xeg
    b.connect()
    dev.inject_alarm(7)
    assert b.state().fault == "alarm code 7"
    with pytest.raises(FailedPrecondition, match="alarm code 7"):
        b.move_to(0.5)
    dev.clear_alarm()
    assert abs(b.move_to(0.5, speed=1.0).position - 0.5) < 0.02


def test_urcap_lines() -> None:
    dev = FakeUrcap(full_stroke_s=0.1, activation_s=0.02)
    b = RobotiqUrcapBackend(hand_spec("robotiq2f85"), "127.0.0.1", dev.port, poll_period_s=0.003)
    try:
        b.connect()
        assert dev.lines == ["GET STA"]  # connecting moves nothing
        b.close(force=1.0, speed=1.0)
        assert [ln for ln in dev.lines if ln.startswith("SET")][:2] == ["SET ACT 0", "SET ACT 1"]
        assert "SET POS 255 SPE 255 FOR 255 GTO 1" in dev.lines
        assert dev.handle("SET POS 300") == "?" and dev.handle("GET XYZ") == "?"
    finally:
        b.close_connection()
        dev.stop()


def test_urcap_refused_connection_is_unavailable() -> None:
    dev = FakeUrcap()
    port = dev.port
    dev.stop()
    b = RobotiqUrcapBackend(hand_spec("robotiq2f85"), "127.0.0.1", port, io_timeout_s=0.1)
    with pytest.raises(Unavailable, match="cannot connect"):
        b.connect()


def test_robotiq_deadline(robotiq) -> None:
    from eyegrasp.errors import DeadlineExceeded

    _, b = robotiq
    b.connect()
    with pytest.raises(DeadlineExceeded, match="not done within"):
        b.close(speed=0.01, timeout=0.03)


def test_robotiq_rtu_over_tcp_gateway() -> None:
    """device = "tcp://host:port": the same RTU frames through a serial-to-Ethernet gateway."""
    from services.gripper.backends import make_backend
    from services.gripper.options import GripperOptions

    dev = FakeRobotiq2F85(transport="tcp", full_stroke_s=0.1, activation_s=0.02)
    b = make_backend("robotiq2f85", GripperOptions(hand="two_finger", device=dev.path,
                                                   io_timeout_s=0.2, poll_period_s=0.003))
    try:
        assert b.close(force=1.0, speed=1.0).position == 1.0
        assert rtu("09 10 03 E8 00 03 06 09 00 00 FF FF FF") in dev.frames_in
        dev.cut()
        with pytest.raises(Unavailable):
            b.state()
        dev.mend()
        assert b.open(speed=1.0).position == 0.0
    finally:
        b.close_connection()
        dev.close()


_byte = st.integers(0, 255)


@given(act=st.booleans(), go=st.booleans(), pos=_byte, spe=_byte, force=_byte)
def test_robotiq_command_registers_carry_the_manual_byte_layout(act, go, pos, spe, force) -> None:
    regs = rq.command_registers(act, go, pos, spe, force)
    raw = b"".join(r.to_bytes(2, "big") for r in regs)  # the 6 bytes on the wire
    assert raw == bytes([(1 if act else 0) | (8 if go else 0), 0, 0, pos, spe, force])


@given(b=st.lists(_byte, min_size=6, max_size=6))
def test_robotiq_status_decoding_reads_each_byte(b) -> None:
    regs = [(b[0] << 8) | b[1], (b[2] << 8) | b[3], (b[4] << 8) | b[5]]
    s = rq.decode_status(regs)
    assert (s["gACT"], s["gGTO"], s["gSTA"], s["gOBJ"]) == (
        b[0] & 1, (b[0] >> 3) & 1, (b[0] >> 4) & 3, b[0] >> 6)
    assert (s["gFLT"], s["kFLT"], s["gPR"], s["gPO"], s["gCU"]) == (
        b[2] & 15, b[2] >> 4, b[3], b[4], b[5])
