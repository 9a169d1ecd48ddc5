"""qbrobotics protocol: golden frames, checksums both ways, firmware versions, limits."""

from __future__ import annotations

import struct

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from eyegrasp.errors import Unavailable
from services.gripper.backends import qbproto as qb
from services.gripper.backends.qbsofthand import QbSoftHandBackend
from services.gripper.fakes.qbsofthand_device import FakeQbSoftHand

from .conftest import qb_spec_fast


def test_golden_frames() -> None:
    # shared/notes/hardware.md: activate device 1 = 3A 3A 01 03 80 03 83
    assert qb.encode(1, qb.CMD_ACTIVATE, b"\x03") == bytes.fromhex("3a3a0103800383")
    # set inputs 1000 ticks, int16 big-endian, N = 6, chk = 0x82^0x03^0xE8^0^0^0
    f = qb.encode(1, qb.CMD_SET_INPUTS, qb.pack_int16s([1000, 0]))
    assert f == bytes([0x3A, 0x3A, 1, 6, 130, 0x03, 0xE8, 0, 0, 130 ^ 0x03 ^ 0xE8])
    assert qb.encode(1, qb.CMD_PING) == bytes([0x3A, 0x3A, 1, 2, 0, 0])


def test_reader_handles_split_noise_long_and_bad_frames() -> None:
    r = qb.FrameReader(replies=True)
    good = qb.encode(3, qb.CMD_GET_CURRENTS, qb.pack_int16s([420, -7]))
    bad = bytearray(qb.encode(3, qb.CMD_GET_MEASUREMENTS, qb.pack_int16s([1, 2, 3])))
    bad[-1] ^= 0x55
    long = qb.encode_long(3, qb.CMD_GET_INFO, b"Firmware version: v7.2.1\r\n")
    assert len(long) == 4 + 32 * long[3] and long[3] >= 4
    stream = b"\x00garbage" + good + bytes(bad) + long
    frames = [f for i in range(0, len(stream), 5) for f in r.feed(stream[i:i + 5])]
    assert [(f.device_id, f.cmd) for f in frames] == [(3, 133), (3, 6)]
    assert qb.int16s(frames[0].data) == [420, -7]
    assert qb.firmware_version(frames[1].data.rstrip(b"\0").decode()) == (7, 2, 1)
    assert r.bad_checksums == 1 and r.skipped == 8


def test_param_table_roundtrip() -> None:
    slots = [qb.param_slot(qb.TYPE_UINT8, [7], "1 - ID:")]
    slots += [qb.param_slot(qb.TYPE_FLAG, [0], f"{k} - x") for k in range(2, 11)]
    slots.append(qb.param_slot(qb.TYPE_INT32, [100, 17500, 0, 0], "11 - Position limits:"))
    table = bytes([len(slots)]) + b"".join(slots)
    assert qb.parse_param(table, 11) == [100, 17500, 0, 0]
    assert qb.parse_param(table, 1) == [7]
    with pytest.raises(qb.ProtocolError):
        qb.parse_param(table, 12)


def test_device_ignores_a_frame_with_a_corrupted_checksum() -> None:
    dev = FakeQbSoftHand()
    try:
        with serial.Serial(dev.path, 2_000_000, timeout=0.2) as s:
            frame = bytearray(qb.encode(1, qb.CMD_PING))
            frame[-1] ^= 0x01
            s.write(bytes(frame))
            assert s.read(6) == b""  # no answer
            assert dev.rejected == 1
            s.write(qb.encode(1, qb.CMD_PING))  # the intact frame is answered
            reply = s.read(4 + 2 + 4)
            assert reply[:5] == bytes([0x3A, 0x3A, 1, 6, 0])
            assert struct.unpack(">I", reply[5:9])[0] == dev.serial_number
    finally:
        dev.close()


def _backend(dev: FakeQbSoftHand) -> QbSoftHandBackend:
    return QbSoftHandBackend(qb_spec_fast(), dev.path, io_timeout_s=0.1, poll_period_s=0.003)


def test_driver_retries_a_reply_with_a_bad_checksum() -> None:
    dev = FakeQbSoftHand(ticks_per_s=190000)
    b = _backend(dev)
    try:
        b.connect()
        dev.corrupt_next_replies(1)
        assert b.state().position == 0.0  # second attempt succeeded
        dev.corrupt_next_replies(3)  # all three attempts corrupted
        with pytest.raises(Unavailable, match="3 with a bad checksum"):
            b.state()
        assert not b.connected
        assert b.state().position == 0.0  # reconnects
    finally:
        b.close_connection()
        dev.close()


@pytest.mark.parametrize(("firmware", "ack"), [("6.1.3", 147), ("7.2.1", 148)])
def test_acknowledged_set_inputs_follows_the_firmware(firmware: str, ack: int) -> None:
    dev = FakeQbSoftHand(firmware=firmware, ticks_per_s=190000)
    b = _backend(dev)
    try:
        b.connect()
        assert b.firmware == tuple(int(x) for x in firmware.split("."))
        st = b.close(speed=1.0)
        assert st.position == 1.0
        cmds = {f.cmd for f in dev.received}
        assert ack in cmds and ({147, 148} - {ack}).isdisjoint(cmds)
        # the ping of a v7.1+ device carries its serial number
        assert b.serial_number == (dev.serial_number if firmware.startswith("7") else None)
    finally:
        b.close_connection()
        dev.close()


def test_limits_are_read_from_the_device() -> None:
    dev = FakeQbSoftHand(limits=(500, 16000), ticks_per_s=190000)
    b = _backend(dev)
    try:
        b.connect()
        assert b.limits == (500, 16000)
        b.move_to(0.5, speed=1.0)
        refs = [qb.int16s(f.data)[0] for f in dev.received if f.cmd == 148]
        assert refs[-1] == 500 + round(0.5 * 15500)
        assert b.close(speed=1.0).position == 1.0
        assert [qb.int16s(f.data)[0] for f in dev.received if f.cmd == 148][-1] == 16000
    finally:
        b.close_connection()
        dev.close()


def test_old_firmware_is_refused_with_a_reason() -> None:
    dev = FakeQbSoftHand(firmware="5.4.0")
    b = _backend(dev)
    try:
        with pytest.raises(Unavailable, match="older than v6"):
            b.connect()
    finally:
        dev.close()


def test_wrong_device_id_is_unavailable() -> None:
    dev = FakeQbSoftHand(device_id=2)
    b = QbSoftHandBackend(qb_spec_fast(), dev.path, device_id=1, io_timeout_s=0.05)
    try:
        with pytest.raises(Unavailable, match="no valid reply to ping"):
            b.connect()
    finally:
        dev.close()


def test_missing_port_is_unavailable() -> None:
    b = QbSoftHandBackend(qb_spec_fast(), "/dev/does-not-exist-qb")
    with pytest.raises(Unavailable, match="cannot open serial port"):
        b.connect()


def test_motion_past_its_deadline_stops_the_hand() -> None:
    from eyegrasp.errors import DeadlineExceeded

    dev = FakeQbSoftHand(ticks_per_s=19000 / 0.1)
    b = _backend(dev)
    try:
        b.connect()
        with pytest.raises(DeadlineExceeded, match="not done within 0.05 s"):
            b.close(speed=0.05, timeout=0.05)  # a 2 s ramp
        # the last reference sent is where the hand was: it stopped short
        ref = qb.int16s([f for f in dev.received if f.cmd == 148][-1].data)[0]
        assert 0 < ref < 19000 / 2
        assert b.state().position < 0.5
    finally:
        b.close_connection()
        dev.close()


_frames = st.lists(st.tuples(st.integers(1, 254), st.sampled_from([0, 129, 130, 132, 133, 148]),
                             st.binary(max_size=40)), max_size=6)


@settings(max_examples=60, deadline=None)
@given(frames=_frames, cuts=st.lists(st.integers(1, 7), max_size=40),
       noise=st.binary(max_size=8).filter(lambda b: b":" not in b))
def test_reader_recovers_every_frame_however_the_bytes_arrive(frames, cuts, noise) -> None:
    stream = noise + b"".join(qb.encode(i, c, d) for i, c, d in frames)
    r = qb.FrameReader(replies=True)
    out, pos, k = [], 0, 0
    while pos < len(stream):
        step = cuts[k % len(cuts)] if cuts else len(stream)
        out += r.feed(stream[pos:pos + step])
        pos, k = pos + step, k + 1
    assert [(f.device_id, f.cmd, f.data) for f in out] == frames
    assert r.bad_checksums == 0


@settings(max_examples=60, deadline=None)
@given(garbage=st.binary(max_size=200))
def test_reader_never_crashes_on_garbage(garbage) -> None:
    r = qb.FrameReader(replies=True)
    for f in r.feed(garbage):
        # whatever it accepts has a valid checksum
        assert isinstance(f.cmd, int)
    assert len(r.buf) <= len(garbage)
