"""Smoke test on a real hand (skipped unless ``--hardware``; never run in CI).

    EYEGRASP_GRIPPER_BACKEND=qbsofthand EYEGRASP_GRIPPER_DEVICE=/dev/ttyUSB0 \\
        pytest tests/gripper/test_hardware.py --hardware

Optional: EYEGRASP_GRIPPER_HAND (five_finger | two_finger, default from the backend),
EYEGRASP_GRIPPER_SLAVE. The hand opens, moves to 30 % closure and opens again at low
speed and force: keep the fingers clear.
"""

from __future__ import annotations

import os

import pytest

from services.gripper.backends import make_backend
from services.gripper.core import HAND_SPECS
from services.gripper.options import BACKEND_MODEL, GripperOptions

pytestmark = pytest.mark.hardware


def test_real_hand_open_move_open() -> None:
    backend = os.environ.get("EYEGRASP_GRIPPER_BACKEND", "")
    device = os.environ.get("EYEGRASP_GRIPPER_DEVICE", "")
    if backend not in BACKEND_MODEL or not device:
        pytest.skip("set EYEGRASP_GRIPPER_BACKEND (qbsofthand|xeg32|robotiq2f85|robotiq_urcap) "
                    "and EYEGRASP_GRIPPER_DEVICE")
    hand = os.environ.get("EYEGRASP_GRIPPER_HAND") or HAND_SPECS[BACKEND_MODEL[backend]].kind
    opts = GripperOptions(hand=hand, device=device,
                          slave_id=int(os.environ.get("EYEGRASP_GRIPPER_SLAVE", "0")),
                          motion_timeout_s=10.0, io_timeout_s=0.5)
    b = make_backend(backend, opts)
    try:
        b.connect()
        st = b.open(speed=0.3)
        assert st.fault == "" and st.position < 0.05, st
        st = b.move_to(0.3, speed=0.3, force=0.3)
        assert abs(st.position - 0.3) < 0.05 and not st.holding, st
        st = b.open(speed=0.3)
        assert st.position < 0.05, st
    finally:
        b.close_connection()
