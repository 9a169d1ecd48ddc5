"""``python -m services.sim``: the simulated cell (one MuJoCo world) as a gRPC service."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from eyegrasp.service import main_for
from services.sim.server import build

raise SystemExit(main_for("sim", build))
