"""``python -m services.predictor [--config CELL.toml]``: the pose-prediction service."""

from eyegrasp.service import main_for
from services.predictor.server import build

raise SystemExit(main_for("predictor", build))
