"""Core without gRPC: validation, options, hand geometry, the fake's kinematics."""

from __future__ import annotations

import math

import pytest

from eyegrasp.config import load_config
from eyegrasp.errors import ConfigError, FailedPrecondition, InvalidArgument, Unavailable
from eyegrasp.service import make_context
from services.gripper.backends import make_backend
from services.gripper.backends.fake import FakeBackend
from services.gripper.core import HAND_SPECS, MotionWatch, check_fraction, hand_spec, make_command
from services.gripper.options import GripperOptions
from services.gripper.server import build


@pytest.mark.parametrize("v", [math.nan, math.inf, -math.inf, -1e-9, 1.0000001, "x", None])
def test_check_fraction_rejects(v) -> None:
    with pytest.raises(InvalidArgument):
        check_fraction("force", v)


def test_check_fraction_accepts_bounds() -> None:
    assert check_fraction("p", 0.0) == 0.0 and check_fraction("p", 1.0) == 1.0
    with pytest.raises(InvalidArgument, match=r"\(0, 1\]"):
        check_fraction("speed", 0.0, allow_zero=False)


def test_make_command_defaults_and_targets() -> None:
    c = make_command("close", default_force=0.7, default_speed=0.3)
    assert (c.position, c.force, c.speed) == (1.0, 0.7, 0.3)
    c = make_command("open", speed=0.9)
    assert (c.position, c.speed) == (0.0, 0.9)
    c = make_command("move_to", position=0.25, force=0.1)
    assert (c.position, c.force) == (0.25, 0.1)
    with pytest.raises(InvalidArgument):
        make_command("move_to")
    with pytest.raises(InvalidArgument):
        make_command("pinch")


def test_hand_geometry_closed_forms() -> None:
    xeg = hand_spec("xeg32")
    # aperture = aperture_min + stroke (1 - p): the XEG-32 of eyegrasp.hands.
    assert math.isclose(xeg.aperture(0.0), 0.042 + 0.032)
    assert math.isclose(xeg.aperture(1.0), 0.042)
    assert math.isclose(xeg.aperture(0.25), 0.042 + 0.024)
    # inverse: closure at a 60 mm object = 1 - (0.060 - 0.042) / 0.032
    assert math.isclose(xeg.closure_at_width(0.060), 1 - 0.018 / 0.032)
    assert xeg.closure_at_width(0.030) is None  # narrower than the closed jaws
    assert xeg.closure_at_width(0.2) == 0.0  # wider than the open jaws: contact at once
    assert hand_spec("qbsofthand").aperture(0.3) == 0.0  # no aperture on the hand
    with pytest.raises(InvalidArgument, match="unknown gripper model"):
        hand_spec("barrett")


def test_fake_closes_on_object_with_virtual_time() -> None:
    spec = HAND_SPECS["robotiq2f85"]
    b = FakeBackend(spec, object_width=0.0425)
    st = b.close(force=0.6, speed=0.5)
    assert st.holding and math.isclose(st.position, 0.5)
    assert math.isclose(st.aperture, 0.0425)
    assert math.isclose(st.current, 0.6)  # FAKE_MAX_CURRENT_A * force
    # duration = distance * full_stroke_s / speed
    assert math.isclose(st.stamp, 0.5 * spec.full_stroke_s / 0.5)
    # Closing further from the contact stays blocked; opening releases.
    assert b.close().position == st.position
    assert not b.open().holding


def test_fake_fault_and_unplug() -> None:
    b = FakeBackend(HAND_SPECS["qbsofthand"])
    b.inject_fault("thermal")
    assert b.state().fault == "thermal"
    with pytest.raises(FailedPrecondition, match="thermal"):
        b.close()
    assert b.commands == []
    b.clear_fault()
    b.unplug()
    with pytest.raises(Unavailable):
        b.state()
    assert not b.connected
    b.plug()
    assert b.state().position == 0.0 and b.connected


def test_motion_watch() -> None:
    w = MotionWatch(target=1.0, tolerance=0.01, stall_eps=0.001, stall_polls=2)
    assert [w.update(p) for p in (0.1, 0.3, 0.5)] == ["moving"] * 3
    assert [w.update(p) for p in (0.6, 0.6, 0.6)] == ["moving", "moving", "stalled"]
    assert MotionWatch(target=0.5).update(0.495) == "reached"


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"hand": "three_finger"}, "hand must be one of"),
        ({"model": "barrett"}, "unknown model"),
        ({"hand": "five_finger", "model": "xeg32"}, "two_finger hand"),
        ({"default_force": 0.0}, "default_force"),
        ({"motion_timeout_s": math.nan}, "motion_timeout_s"),
        ({"fake_object_width": -0.01}, "fake_object_width"),
        ({"slave_id": 300}, "slave_id"),
        ({"colour": "red"}, "unknown key"),
    ],
)
def test_bad_options_fail_at_build(table, match) -> None:
    cell = load_config("configs/fake_cell.toml")
    ctx = make_context("gripper", cell, options=table)
    with pytest.raises(ConfigError, match=match):
        build(ctx)


def test_backend_and_hand_must_agree() -> None:
    with pytest.raises(ConfigError, match="two_finger hand"):
        make_backend("xeg32", GripperOptions(hand="five_finger"))
    with pytest.raises(ConfigError, match="unknown backend"):
        make_backend("pneumatic", GripperOptions())
    assert make_backend("fake", GripperOptions(hand="two_finger")).model == "xeg32"
