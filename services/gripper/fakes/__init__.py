"""Device fakes that speak the real wire protocols (pty serial, Modbus RTU, URCap socket).

They let the hardware drivers run unchanged in CI: the bytes a driver writes are the
bytes a real device would receive.
"""
