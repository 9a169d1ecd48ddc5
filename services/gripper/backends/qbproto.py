"""qbrobotics serial protocol (qbSoftHand, qbMove): framing, checksum, parameter table.

Written from shared/notes/hardware.md and qbrobotics' public BSD sources (qbAPI
``commands.h``, ``qbrobotics_research_api``); pure functions, no IO.

Frame (both directions)::

    3A 3A <id> <N> <cmd> <data ...> <chk>      N = len(cmd + data) + 1,
                                               chk = XOR of cmd and data bytes

e.g. activate device 1: ``3A 3A 01 03 80 03 83``. Multi-byte values are big-endian.

Long replies: ``CMD_GET_INFO`` and the parameter table of ``CMD_GET_PARAM_LIST``
exceed 255 bytes; the firmware (API v7) then sends ``N`` = body length / 32 and pads
the body (cmd, data, zero padding, chk) to ``32 * N`` bytes. A 12-reply with
``N <= 3`` is an ordinary ACK (set-parameter). This follows
``qbrobotics_research_api::Communication::readPackage``; legacy (< v7) firmware sends
these two replies unframed, which this driver does not support (it needs v6+ framed
replies; see docs/gripper.md).

Parameter table (reply to ``CMD_GET_PARAM_LIST`` with index 0): data[0] = number
of parameters, then one 50-byte slot per parameter (1-based id ``k`` at
``1 + 50 (k-1)``): ``[type][count][values, big-endian][ASCII description]``. Id 11 is
the position limits ``int32 x 4 = [inf_1, sup_1, inf_2, sup_2]`` in the same ticks as
``CMD_SET_INPUTS``/``CMD_GET_MEASUREMENTS`` (qbSoftHand: 0 .. about 19000).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

HEADER = b"::"

CMD_PING = 0
CMD_GET_INFO = 6
CMD_GET_PARAM_LIST = 12
CMD_ACTIVATE = 128
CMD_GET_ACTIVATE = 129
CMD_SET_INPUTS = 130
CMD_GET_INPUTS = 131
CMD_GET_MEASUREMENTS = 132
CMD_GET_CURRENTS = 133
# Acknowledged variants: numbers differ between firmware API generations.
# qbAPI <= v6 commands.h: CMD_SET_INPUTS_ACK = 147 (no ACTIVATE_ACK);
# v7 (qbrobotics_research_api): CMD_ACTIVATE_ACK = 147, CMD_SET_INPUTS_ACK = 148.
CMD_SET_INPUTS_ACK_V6 = 147
CMD_ACTIVATE_ACK_V7 = 147
CMD_SET_INPUTS_ACK_V7 = 148

ACK_ERROR = 0
ACK_OK = 1
ACTIVE = 0x03

PARAM_SLOT = 50
PARAM_POSITION_LIMITS = 11
PARAM_CURRENT_LIMIT = 13
LONG_REPLY_COMMANDS = (CMD_GET_INFO, CMD_GET_PARAM_LIST)

TYPE_FLAG, TYPE_INT8, TYPE_UINT8, TYPE_INT16, TYPE_UINT16, TYPE_INT32, TYPE_UINT32, \
    TYPE_FLOAT, TYPE_DOUBLE = range(9)
_TYPE_FMT = {TYPE_FLAG: "B", TYPE_INT8: "b", TYPE_UINT8: "B", TYPE_INT16: "h",
             TYPE_UINT16: "H", TYPE_INT32: "i", TYPE_UINT32: "I", TYPE_FLOAT: "f",
             TYPE_DOUBLE: "d"}


class ProtocolError(ValueError):
    """A frame that does not parse (bad header, length or checksum)."""


def checksum(body: bytes) -> int:
    """XOR of the command and data bytes."""
    c = 0
    for b in body:
        c ^= b
    return c


def encode(device_id: int, cmd: int, data: bytes = b"") -> bytes:
    """An ordinary frame ``3A 3A id N cmd data chk``."""
    if not 0 <= device_id <= 255:
        raise ValueError(f"device id must be in [0, 255], got {device_id}")
    body = bytes([cmd]) + data
    n = len(body) + 1
    if n > 255:
        raise ValueError(f"frame body too long for an ordinary frame ({n} bytes)")
    return HEADER + bytes([device_id, n]) + body + bytes([checksum(body)])


def encode_long(device_id: int, cmd: int, data: bytes) -> bytes:
    """A long reply: body (cmd, data, zero padding, chk) padded to 32 * N bytes."""
    raw = len(data) + 2
    n = max(4, -(-raw // 32))  # N > 3 marks it long
    if n > 255:
        raise ValueError("long reply too long")
    body = bytes([cmd]) + data + bytes(32 * n - raw)
    return HEADER + bytes([device_id, n]) + body + bytes([checksum(body)])


@dataclass(frozen=True)
class Frame:
    device_id: int
    cmd: int
    data: bytes


class FrameReader:
    """Incremental parser. ``replies=True`` applies the long-reply rule (host side).

    ``feed(bytes)`` returns complete frames; a frame with a wrong checksum is
    dropped and counted in ``bad_checksums`` (the firmware ignores such packets).
    Bytes before a ``::`` header are skipped (``skipped``).
    """

    def __init__(self, *, replies: bool) -> None:
        self.replies = replies
        self.buf = bytearray()
        self.bad_checksums = 0
        self.skipped = 0

    def feed(self, chunk: bytes) -> list[Frame]:
        self.buf.extend(chunk)
        out: list[Frame] = []
        while True:
            i = self.buf.find(HEADER)
            if i < 0:
                keep = 1 if self.buf.endswith(b":") else 0
                self.skipped += len(self.buf) - keep
                del self.buf[: len(self.buf) - keep]
                return out
            if i:
                self.skipped += i
                del self.buf[:i]
            if len(self.buf) < 5:
                return out
            n = self.buf[3]
            cmd = self.buf[4]
            body_len = n
            if self.replies and cmd in LONG_REPLY_COMMANDS and (cmd == CMD_GET_INFO or n > 3):
                body_len = 32 * n  # cmd, data, padding and checksum
            if n < 1:
                self.skipped += 2
                del self.buf[:2]
                continue
            total = 4 + body_len
            if len(self.buf) < total:
                return out
            frame = bytes(self.buf[:total])
            del self.buf[:total]
            body, chk = frame[4:-1], frame[-1]
            if checksum(body) != chk:
                self.bad_checksums += 1
                continue
            out.append(Frame(frame[2], body[0], body[1:]))


def int16s(data: bytes) -> list[int]:
    if len(data) % 2:
        raise ProtocolError(f"odd payload length {len(data)} for int16 values")
    return list(struct.unpack(f">{len(data) // 2}h", data))


def pack_int16s(values: list[int]) -> bytes:
    for v in values:
        if not -32768 <= v <= 32767:
            raise ValueError(f"value {v} does not fit int16")
    return struct.pack(f">{len(values)}h", *values)


def param_slot(ptype: int, values: list[float] | list[int], description: str) -> bytes:
    """One 50-byte parameter slot (device side; used by the fake and tests)."""
    fmt = _TYPE_FMT[ptype]
    vals = struct.pack(f">{len(values)}{fmt}", *values)
    slot = bytes([ptype, len(values)]) + vals + description.encode("ascii")
    if len(slot) > PARAM_SLOT:
        raise ValueError(f"parameter slot too long: {description!r}")
    return slot + bytes(PARAM_SLOT - len(slot))


def parse_param(table: bytes, param_id: int) -> list[float] | list[int]:
    """Values of parameter ``param_id`` (1-based) from a parameter table payload."""
    if not table:
        raise ProtocolError("empty parameter table")
    count = table[0]
    if not 1 <= param_id <= count:
        raise ProtocolError(f"parameter {param_id} not in a table of {count}")
    off = 1 + PARAM_SLOT * (param_id - 1)
    if len(table) < off + 2:
        raise ProtocolError(f"parameter table too short for parameter {param_id}")
    ptype, n = table[off], table[off + 1]
    if ptype not in _TYPE_FMT:
        raise ProtocolError(f"parameter {param_id}: unknown type {ptype}")
    fmt = _TYPE_FMT[ptype]
    size = struct.calcsize(fmt) * n
    raw = table[off + 2: off + 2 + size]
    if len(raw) != size or 2 + size > PARAM_SLOT:
        raise ProtocolError(f"parameter {param_id}: {n} values of type {ptype} do not fit")
    return list(struct.unpack(f">{n}{fmt}", raw))


_VERSION = re.compile(r"firmware version:\s*v?(\d+)\.(\d+)(?:\.(\d+))?", re.IGNORECASE)


def firmware_version(info: str) -> tuple[int, int, int]:
    """Parse ``Firmware version: vX.Y.Z`` out of the ``CMD_GET_INFO`` text."""
    m = _VERSION.search(info)
    if not m:
        raise ProtocolError(f"no 'Firmware version: X.Y.Z' in the device info: {info[:80]!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)


def set_inputs_ack_command(version: tuple[int, int, int]) -> int:
    """Acknowledged set-inputs command number of a firmware API version."""
    return CMD_SET_INPUTS_ACK_V7 if version[0] >= 7 else CMD_SET_INPUTS_ACK_V6
