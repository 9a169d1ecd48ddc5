"""``python -m services.gripper [--config CELL.toml] [--backend fake|sim|qbsofthand|...]``."""

from eyegrasp.service import main_for
from services.gripper.server import build

raise SystemExit(main_for("gripper", build))
