"""Backend registry: ``make_backend(name, options, ...)`` picks one by configuration."""

from __future__ import annotations

from services.gripper.core import GripperBackend
from services.gripper.options import GripperOptions


def make_backend(name: str, options: GripperOptions, *, sim_address: str = "") -> GripperBackend:
    """Build (but do not connect) the backend ``name`` for ``options``.

    Unknown names and hand/model mismatches raise ``ConfigError`` (INVALID_ARGUMENT).
    Drivers are imported lazily so the fake/sim backends need no pyserial/pymodbus.
    """
    spec = options.spec_for(name)
    df, ds = options.default_force, options.default_speed
    if name == "fake":
        from services.gripper.backends.fake import FakeBackend

        return FakeBackend(spec, object_width=options.fake_object_width, default_force=df, default_speed=ds)
    if name == "sim":
        from services.gripper.backends.sim import SimBackend

        return SimBackend(spec, sim_address, io_timeout_s=options.io_timeout_s,
                          motion_timeout_s=options.motion_timeout_s, default_force=df, default_speed=ds)
    if name == "qbsofthand":
        from services.gripper.backends.qbsofthand import QbSoftHandBackend

        return QbSoftHandBackend.from_options(spec, options)
    if name == "xeg32":
        from services.gripper.backends.xeg32 import Xeg32Backend

        return Xeg32Backend.from_options(spec, options)
    if name == "robotiq2f85":
        from services.gripper.backends.robotiq import Robotiq2F85Backend

        return Robotiq2F85Backend.from_options(spec, options)
    if name == "robotiq_urcap":
        from services.gripper.backends.robotiq_urcap import RobotiqUrcapBackend

        return RobotiqUrcapBackend.from_options(spec, options)
    raise AssertionError(f"backend {name!r} passed spec_for but has no constructor")
