"""UR RTDE protocol (Real-Time Data Exchange, port 30004), version 2: encoding and
decoding, shared by the ``ur`` backend's client and the fake CB3 controller.

Every package is ``uint16 size`` (including the 3-byte header) + ``uint8 type`` +
payload, big-endian (UR's RTDE guide; shared/notes/hardware.md):

===  =====================  ==========================================================
'V'  request protocol ver.  -> uint16 version;   <- uint8 accepted
'v'  get URControl version  -> (empty);          <- uint32 major, minor, bugfix, build
'O'  setup outputs          -> float64 frequency + "name,name,..."; <- uint8 recipe id
                               + "TYPE,TYPE,..." (``NOT_FOUND`` for unknown names)
'I'  setup inputs           -> "name,name,...";  <- uint8 recipe id + types (``IN_USE``)
'S'  start                  -> (empty);          <- uint8 accepted
'P'  pause                  -> (empty);          <- uint8 accepted
'U'  data package           <-> uint8 recipe id + fields in recipe order
'M'  text message           <- uint8 len + message, uint8 len + source, uint8 level
===  =====================  ==========================================================
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Sequence
from typing import Any

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")

#: Wire formats of the RTDE types (big-endian).
TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

#: Output variables of a CB3 controller used here, with their types.
OUTPUTS = {
    "timestamp": "DOUBLE",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "target_q": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "runtime_state": "UINT32",
    "robot_status_bits": "UINT32",
    **{f"output_int_register_{i}": "INT32" for i in range(24)},
}
#: Input variables a client may set.
INPUTS = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    **{f"input_int_register_{i}": "INT32" for i in range(24)},
}


class ProtocolError(ConnectionError):
    """The peer sent something that is not RTDE (or not what was asked)."""


def pack(ptype: int, payload: bytes = b"") -> bytes:
    size = HEADER.size + len(payload)
    if size > 0xFFFF:
        raise ValueError(f"RTDE package too large ({size} bytes)")
    return HEADER.pack(size, ptype) + payload


def recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("RTDE connection closed by the peer")
        buf += chunk
    return bytes(buf)


def recv_package(sock: socket.socket) -> tuple[int, bytes]:
    size, ptype = HEADER.unpack(recv_exact(sock, HEADER.size))
    if size < HEADER.size:
        raise ProtocolError(f"RTDE package size {size} is smaller than its header")
    return ptype, recv_exact(sock, size - HEADER.size)


def recipe_format(types: Sequence[str]) -> struct.Struct:
    try:
        return struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))
    except KeyError as e:
        raise ProtocolError(f"unsupported RTDE type {e.args[0]!r}") from None


def encode_data(recipe_id: int, types: Sequence[str], values: Sequence[Any]) -> bytes:
    flat: list[Any] = [recipe_id]
    for t, v in zip(types, values, strict=True):
        if t.startswith("VECTOR"):
            flat.extend(v)
        else:
            flat.append(v)
    return pack(DATA_PACKAGE, recipe_format(types).pack(*flat))


def decode_data(payload: bytes, types: Sequence[str], fmt: struct.Struct | None = None) -> tuple[int, list[Any]]:
    fmt = fmt or recipe_format(types)
    if len(payload) != fmt.size:
        raise ProtocolError(f"RTDE data package has {len(payload)} bytes, recipe needs {fmt.size}")
    flat = fmt.unpack(payload)
    out: list[Any] = []
    i = 1
    for t in types:
        n = int(TYPE_FORMATS[t][0]) if TYPE_FORMATS[t][0].isdigit() else 1
        out.append(list(flat[i : i + n]) if n > 1 else flat[i])
        i += n
    return flat[0], out


def encode_text_message(message: str, source: str = "eyegrasp", level: int = 1) -> bytes:
    m, s = message.encode()[:255], source.encode()[:255]
    return pack(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))


def decode_text_message(payload: bytes) -> tuple[str, str, int]:
    n = payload[0]
    msg = payload[1 : 1 + n].decode(errors="replace")
    k = payload[1 + n]
    src = payload[2 + n : 2 + n + k].decode(errors="replace")
    level = payload[2 + n + k] if len(payload) > 2 + n + k else 0
    return msg, src, level
