"""Modbus RTU link for the two-finger drivers (pymodbus client), errors mapped once.

``device`` is a serial port (RTU over RS-485, e.g. ``/dev/ttyUSB0``) or
``tcp://host:port`` (the same RTU frames through a serial-to-Ethernet gateway).
No reply / IO error -> :class:`~eyegrasp.errors.Unavailable` (the link is lost);
a Modbus exception reply -> :class:`~eyegrasp.errors.FailedPrecondition`.
"""

from __future__ import annotations

import logging
from typing import Any

from eyegrasp.errors import FailedPrecondition, Unavailable

# pymodbus logs every timeout at ERROR with a frame dump; the driver reports it itself.
logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


class ModbusLink:
    def __init__(self, device: str, *, baud: int, slave_id: int, timeout: float,
                 retries: int = 1) -> None:
        self.device = device
        self.baud = baud
        self.slave_id = slave_id
        self.timeout = timeout
        self.retries = retries
        self._client: Any = None
        self.requests = 0

    def where(self) -> str:
        return f"Modbus slave {self.slave_id} on {self.device}"

    def open(self) -> None:
        from pymodbus import FramerType
        from pymodbus.client import ModbusSerialClient, ModbusTcpClient

        client: Any
        if self.device.startswith("tcp://"):
            host, _, port = self.device.removeprefix("tcp://").rpartition(":")
            if not host or not port.isdigit():
                raise Unavailable(f"bad Modbus address {self.device!r}: use tcp://HOST:PORT")
            client = ModbusTcpClient(host, port=int(port), framer=FramerType.RTU,
                                     timeout=self.timeout, retries=self.retries)
        else:
            client = ModbusSerialClient(self.device, framer=FramerType.RTU, baudrate=self.baud,
                                        timeout=self.timeout, retries=self.retries)
        if not client.connect():
            client.close()
            raise Unavailable(f"cannot open {self.where()}: port missing or busy")
        self._client = client

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def _call(self, what: str, fn: Any, *args: Any, **kw: Any) -> Any:
        from pymodbus.exceptions import ModbusException

        if self._client is None:
            raise Unavailable(f"{self.where()}: not connected")
        self.requests += 1
        try:
            r = fn(*args, device_id=self.slave_id, **kw)
        except (ModbusException, OSError) as e:
            raise Unavailable(f"{self.where()}: no reply to {what}: {e}") from None
        if r.isError():
            raise FailedPrecondition(f"{self.where()} refused {what}: exception code "
                                     f"{getattr(r, 'exception_code', '?')}")
        return r

    def read_holding(self, address: int, count: int) -> list[int]:
        r = self._call(f"read 0x{address:04X}x{count}", self._client.read_holding_registers,
                       address, count=count)
        return list(r.registers)

    def read_input(self, address: int, count: int) -> list[int]:
        r = self._call(f"read input 0x{address:04X}x{count}", self._client.read_input_registers,
                       address, count=count)
        return list(r.registers)

    def write(self, address: int, values: list[int]) -> None:
        self._call(f"write 0x{address:04X}", self._client.write_registers, address, values)
