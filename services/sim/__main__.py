"""``python -m services.sim``: the simulated cell (one MuJoCo world) as a gRPC service."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from eyegrasp.service import main_for  # noqa: E402
from services.sim.server import build  # noqa: E402

raise SystemExit(main_for("sim", build))
