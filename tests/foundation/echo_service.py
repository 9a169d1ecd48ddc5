"""A minimal service built on the chassis, for the chassis's own process tests.

It becomes ready right after build unless $ECHO_NOT_READY is set, so tests see
both health states. Design raises a domain error for non-positive sample times
and echoes otherwise; Simulate blocks for 120 s ignoring cancellation; every other
method answers UNIMPLEMENTED honestly.
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from eyegrasp.errors import InvalidArgument
from eyegrasp.service import Bundle, ServiceContext, main_for, service_name
from eyegrasp.v1 import controller_pb2, controller_pb2_grpc


class EchoServicer(controller_pb2_grpc.ControllerServiceServicer):
    def Design(self, request, context):  # type: ignore[no-untyped-def]
        if not request.sample_time > 0:
            raise InvalidArgument(f"sample_time must be > 0 s, got {request.sample_time}")
        return controller_pb2.DesignResponse(design_id=f"echo-{request.sample_time}")

    def Simulate(self, request, context):  # type: ignore[no-untyped-def]
        """A handler that keeps computing long after its caller is gone (it never
        looks at the call's cancellation), like a long simulation."""
        threading.Event().wait(120)
        return controller_pb2.SimulateResponse()


def build(ctx: ServiceContext) -> Bundle:
    if not os.environ.get("ECHO_NOT_READY"):
        ctx.health.set_serving(True)
    return Bundle(
        servicers=[(controller_pb2_grpc.add_ControllerServiceServicer_to_server, EchoServicer())],
        service_names=[service_name(controller_pb2, "ControllerService")],
    )


if __name__ == "__main__":
    raise SystemExit(main_for("controller", build))
