"""A motion call that ends (the client cancelled it, e.g. on Ctrl-C) while the arm is
still validating it must not start afterwards: its abort found nothing moving, and a
Stop sent after it may already have been answered (orchestrator/machine.py cancels the
call in flight, then sends Stop)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from eyegrasp.errors import Aborted
from eyegrasp.service import Health
from eyegrasp.v1 import arm_pb2
from services.arm.backends.fake import FakeArm
from services.arm.core import Arm
from services.arm.options import HOME_Q, ArmOptions
from services.arm.server import ArmServicer


class _Context:
    """A servicer context whose call ends at the first ``time_remaining()``: the servicer
    reads it while it builds the motion, after registering the end callback and before
    the arm starts moving."""

    def __init__(self, end_during_validation: bool) -> None:
        self.end = end_during_validation
        self.callbacks: list[Callable[[], None]] = []
        self.active = True

    def add_callback(self, cb: Callable[[], None]) -> bool:
        self.callbacks.append(cb)
        return True

    def time_remaining(self) -> float:
        if self.end and self.active:
            self.active = False
            for cb in self.callbacks:
                cb()
        return 30.0

    def is_active(self) -> bool:
        return self.active


def _servicer() -> tuple[ArmServicer, FakeArm]:
    backend = FakeArm(ArmOptions(time_scale=50.0))
    backend.connect()
    return ArmServicer(Arm(backend, ArmOptions(time_scale=50.0)), Health()), backend


def _target() -> list[float]:
    q = np.array(HOME_Q, float)
    q[0] -= 0.2
    return q.tolist()


def test_a_motion_whose_call_ended_during_validation_is_refused_and_nothing_moves() -> None:
    servicer, backend = _servicer()
    before = backend.state().q.copy()
    with pytest.raises(Aborted, match="cancelled before the motion started; nothing moved"):
        servicer.MoveJ(arm_pb2.MoveJRequest(q=_target()), _Context(end_during_validation=True))
    st = backend.state()
    assert not st.moving
    np.testing.assert_array_equal(st.q, before)
    # the arm takes the next motion as usual
    res = servicer.MoveJ(arm_pb2.MoveJRequest(q=_target()), _Context(end_during_validation=False))
    assert res.reached
    assert backend.state().q[0] == pytest.approx(_target()[0], abs=1e-3)
