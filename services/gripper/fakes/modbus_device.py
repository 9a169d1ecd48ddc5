"""A Modbus RTU slave on a pseudo-terminal, served by pymodbus' own server.

The driver's ``ModbusSerialClient`` opens one end of a :class:`~.pty.PtyBridge` (a
null-modem pair of ptys) exactly as it would open ``/dev/ttyUSB0``; pymodbus'
``ModbusSerialServer`` (RTU framer, CRC checked by pymodbus) opens the other end, so
every request and reply crosses as real RTU frames. The device behaviour is a
:class:`RegisterModel` called from pymodbus' ``SimDevice`` action hook on every
access: on reads it refreshes the status registers from its physics, on writes it
takes the command.

``cut()``/``mend()`` model a pulled RS-485 cable; ``frames_in`` records the raw
request frames (for golden-byte tests).
"""

from __future__ import annotations

import asyncio
import socket
import threading
from typing import Any

from pymodbus import FramerType
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from services.gripper.fakes.pty import PtyBridge


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RegisterModel:
    """Device behaviour behind a register space. Subclasses override the hooks."""

    #: (first address, number of registers) of the space the device exposes.
    space: tuple[int, int] = (0, 0x1000)

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.writes: list[tuple[int, list[int]]] = []

    def on_read(self, address: int, count: int, regs: list[int], start: int) -> int | None:
        """Refresh ``regs`` (the whole space, ``regs[0]`` = address ``start``)."""
        return None

    def on_write(self, address: int, values: list[int], regs: list[int], start: int) -> int | None:
        """Take a command; return a Modbus exception code to refuse it."""
        return None


class FakeModbusDevice:
    def __init__(self, model: RegisterModel, slave_id: int, *, baud: int = 115200,
                 transport: str = "serial") -> None:
        if transport not in ("serial", "tcp"):
            raise ValueError(f"transport must be 'serial' or 'tcp', got {transport!r}")
        self.model = model
        self.slave_id = slave_id
        self.baud = baud
        self.transport = transport
        self.bridge = PtyBridge()
        self.tcp_port = _free_port() if transport == "tcp" else 0
        self._cut = False
        self.frames_in: list[bytes] = []
        self._loop = asyncio.new_event_loop()
        self._server: Any = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="fake-modbus", daemon=True)
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("fake Modbus server did not start")
        if self._error is not None:
            raise RuntimeError(f"fake Modbus server failed: {self._error}")

    @property
    def path(self) -> str:
        """What the driver opens: the serial port, or ``tcp://127.0.0.1:PORT``."""
        if self.transport == "tcp":
            return f"tcp://127.0.0.1:{self.tcp_port}"
        return self.bridge.path_a

    def cut(self) -> None:
        self._cut = True
        self.bridge.cut()

    def mend(self) -> None:
        self._cut = False
        self.bridge.mend()

    async def _action(self, fc: int, start: int, address: int, count: int,
                      regs: list[int], values: list[int] | list[bool] | None) -> Any:
        with self.model.lock:
            if values is None:
                code = self.model.on_read(address, count, regs, start)
            else:
                vals = [int(v) for v in values]
                self.model.writes.append((address, vals))
                code = self.model.on_write(address, vals, regs, start)
            return None if code is None else ExcCodes(code)

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            if self._cut:
                return b""  # TCP transport: requests vanish, as behind a dead gateway
            self.frames_in.append(bytes(data))
            if data and data[0] != self.slave_id:
                # Another slave's frame: on RS-485 it is simply not answered. (pymodbus'
                # simulator would answer any id with a device failure, so drop it here.)
                return b""
        return data

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve())
        self._loop.close()

    async def _serve(self) -> None:
        first, n = self.model.space
        device = SimDevice(
            self.slave_id,
            simdata=[SimData(first, count=n, values=0, datatype=DataType.REGISTERS)],
            action=self._action,
        )
        self._stopped = asyncio.Event()
        try:
            if self.transport == "tcp":  # RTU frames over TCP (a serial gateway)
                self._server = ModbusTcpServer(
                    device, framer=FramerType.RTU, address=("127.0.0.1", self.tcp_port),
                    trace_packet=self._trace,
                )
            else:
                self._server = ModbusSerialServer(
                    device, framer=FramerType.RTU, port=self.bridge.path_b, baudrate=self.baud,
                    timeout=0.05, trace_packet=self._trace,
                )
            if not await self._server.listen():
                raise RuntimeError(f"pymodbus could not open {self.path}")
        except BaseException as e:
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        await self._stopped.wait()
        await self._server.shutdown()

    def close(self) -> None:
        if self._loop.is_running():
            self._loop.call_soon_threadsafe(self._stopped.set)
        self._thread.join(timeout=10)
        self.bridge.close()
