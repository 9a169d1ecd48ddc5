"""The Robotiq URCap's ASCII socket (port 63352) in front of the 2F-85 register model.

Each accepted connection gets a thread that answers ``SET``/``GET`` lines by writing
and reading the same registers the Modbus fake exposes (robotiq_device.Robotiq2F85Model),
so both Robotiq backends are tested against one gripper model. ``stop()``/``start()``
take the socket down and back (controller rebooting) on the same port.
"""

from __future__ import annotations

import contextlib
import socket
import threading

from services.gripper.backends import robotiq as rq
from services.gripper.fakes.robotiq_device import Robotiq2F85Model


class FakeUrcap:
    def __init__(self, **model_kw: float) -> None:
        self.model = Robotiq2F85Model(**model_kw)
        space = self.model.space
        self.regs = [0] * space[1]
        self.start_addr = space[0]
        self.port = 0
        self.lines: list[str] = []
        self._listener: socket.socket | None = None
        self._conns: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self.start()

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def start(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(4)
        self.port = s.getsockname()[1]
        self._listener = s
        t = threading.Thread(target=self._accept, args=(s,), name="fake-urcap", daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
            self._listener.close()
            self._listener = None
        for c in self._conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()
        self._conns.clear()
        for t in self._threads:
            t.join(timeout=5)
        self._threads.clear()

    close = stop

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            self._conns.append(conn)
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True)
            t.start()
            self._threads.append(t)

    def _serve(self, conn: socket.socket) -> None:
        buf = b""
        with contextlib.suppress(OSError):
            while True:
                chunk = conn.recv(4096)
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, _, buf = buf.partition(b"\n")
                    conn.sendall(self.handle(line.decode("ascii", "replace").strip()).encode()
                                 + b"\n")

    # -- the URCap's translation to registers --------------------------------------------------
    def _status(self) -> dict[str, int]:
        self.model.on_read(rq.STATUS, 3, self.regs, self.start_addr)
        i = rq.STATUS - self.start_addr
        return rq.decode_status(self.regs[i:i + 3])

    def handle(self, line: str) -> str:
        self.lines.append(line)
        words = line.split()
        m = self.model
        with m.lock:
            if len(words) == 2 and words[0] == "GET":
                s = self._status()
                value = {"ACT": s["gACT"], "GTO": s["gGTO"], "STA": s["gSTA"], "OBJ": s["gOBJ"],
                         "FLT": s["gFLT"], "PRE": s["gPR"], "POS": s["gPO"]}.get(words[1])
                return "?" if value is None else f"{words[1]} {value}"
            if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
                req = {"ACT": m.act, "GTO": m.gto, "POS": m.pr, "SPE": m.sp, "FOR": m.fr}
                for k, v in zip(words[1::2], words[2::2], strict=True):
                    if k not in req or not v.isdigit() or not 0 <= int(v) <= 255:
                        return "?"
                    req[k] = int(v)
                regs = rq.command_registers(bool(req["ACT"]), bool(req["GTO"]), req["POS"],
                                            req["SPE"], req["FOR"])
                m.on_write(rq.OUTPUT, regs, self.regs, self.start_addr)
                return "ack"
            return "?"
