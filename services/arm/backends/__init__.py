"""Arm backends, chosen by the cell config (``[services.arm] backend``)."""

from __future__ import annotations

from typing import Any

from eyegrasp.errors import ConfigError
from services.arm.core import ArmBackend
from services.arm.options import ArmOptions

BACKENDS = ("fake", "sim", "ur")


def make_backend(name: str, options: ArmOptions, ctx: Any = None) -> ArmBackend:
    """``fake`` (in-process), ``sim`` (client of the sim service at
    ``ctx.address_of("sim")``) or ``ur`` (a CB3 controller at ``options.ur_host``)."""
    if name == "fake":
        from services.arm.backends.fake import FakeArm

        return FakeArm(options)
    if name == "sim":
        from services.arm.backends.sim import SimArm

        if ctx is None:
            raise ConfigError("the sim backend needs the cell config (address of the sim service)")
        return SimArm(options, ctx.address_of("sim"), cell=ctx.cell)
    if name == "ur":
        from services.arm.backends.ur import URArm

        return URArm(options)
    raise ConfigError(f"unknown arm backend {name!r}: expected one of {list(BACKENDS)}")
