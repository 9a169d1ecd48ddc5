"""Sim backend details against the scripted SimService: settling, errors, deadlines."""

from __future__ import annotations

import pytest

from eyegrasp.errors import Unavailable
from eyegrasp.v1 import common_pb2
from services.gripper.backends import make_backend
from services.gripper.fakes.sim_standin import SimProcessStandIn
from services.gripper.options import GripperOptions


@pytest.fixture
def standin():
    s = SimProcessStandIn(common_pb2.GRIPPER_KIND_TWO_FINGER)
    yield s
    s.stop()


def test_waits_in_simulated_time_until_the_hand_stops(standin) -> None:
    b = make_backend("sim", GripperOptions(hand="two_finger"), sim_address=standin.address)
    standin.sim.settle_steps = 3
    st = b.close(force=0.5, speed=1.0)
    assert not st.moving and st.position == 1.0
    assert standin.sim.steps == 3
    # the command went out with the resolved defaults, never 0
    cmd = standin.sim.commands[-1]
    assert (cmd.force, cmd.speed) == (0.5, 1.0)
    b.close_connection()


def test_sim_down_at_start_is_unavailable_with_the_address(standin) -> None:
    standin.stop()
    b = make_backend("sim", GripperOptions(hand="two_finger", io_timeout_s=0.2),
                     sim_address=standin.address)
    with pytest.raises(Unavailable, match=standin.address):
        b.connect()
