"""``python -m services.arm [--config CELL.toml] [--backend fake|sim|ur]``."""

from eyegrasp.service import main_for
from services.arm.server import build

raise SystemExit(main_for("arm", build))
