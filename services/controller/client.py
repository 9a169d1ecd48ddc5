"""Typed client of the controller service, including a blocking Step session so a process
can run the digital tracker over gRPC against its own plant (one stream per loop)::

    c = ControllerClient(channel("127.0.0.1:50075"))
    d = c.design()                                  # default weights, linearised plant
    with c.step_session(d.design_id) as s:
        for k in range(K):
            u = s.step(y_k, r(kT + d.reference_preview))
"""

from __future__ import annotations

import queue
from collections.abc import Iterator
from types import TracebackType

import grpc
import numpy as np

from eyegrasp.v1 import controller_pb2 as pb
from eyegrasp.v1 import controller_pb2_grpc as pb_grpc

_END = object()


class StepSession:
    """One bidirectional Step stream; ``step`` sends y(kT), r_next and waits for u(kT)."""

    def __init__(self, stub: pb_grpc.ControllerServiceStub, design_id: str, timeout: float) -> None:
        self._q: queue.Queue = queue.Queue()
        self._design_id = design_id
        self._first = True
        self._responses = stub.Step(self._requests(), timeout=timeout)
        self.last: pb.StepResponse | None = None

    def _requests(self) -> Iterator[pb.StepRequest]:
        while True:
            item = self._q.get()
            if item is _END:
                return
            yield item

    def step(self, y: np.ndarray, r_next: np.ndarray) -> np.ndarray:
        req = pb.StepRequest(y=np.asarray(y, dtype=float).tolist(), r_next=np.asarray(r_next, dtype=float).tolist())
        if self._first:
            req.design_id = self._design_id
            self._first = False
        self._q.put(req)
        self.last = next(self._responses)
        return np.array(self.last.u)

    def close(self) -> None:
        self._q.put(_END)
        for _ in self._responses:  # drain so the server sees a clean end of stream
            pass

    def __enter__(self) -> StepSession:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        if et is None:
            self.close()
        else:
            self._responses.cancel()


class ControllerClient:
    def __init__(self, channel: grpc.Channel, timeout: float = 60.0) -> None:
        self.stub = pb_grpc.ControllerServiceStub(channel)
        self.timeout = timeout

    def design(self, request: pb.DesignRequest | None = None) -> pb.DesignResponse:
        return self.stub.Design(request or pb.DesignRequest(), timeout=self.timeout)

    def simulate(self, request: pb.SimulateRequest) -> pb.SimulateResponse:
        return self.stub.Simulate(request, timeout=self.timeout)

    def tolerance(self, request: pb.ToleranceSweepRequest) -> pb.ToleranceSweepResponse:
        return self.stub.ToleranceSweep(request, timeout=self.timeout)

    def step_session(self, design_id: str, timeout: float = 600.0) -> StepSession:
        return StepSession(self.stub, design_id, timeout)
