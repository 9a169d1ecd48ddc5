"""``python -m services.controller [--config CELL.toml] [--address HOST:PORT]``."""

from eyegrasp.service import main_for
from services.controller.server import build

raise SystemExit(main_for("controller", build))
