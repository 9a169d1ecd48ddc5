"""``python -m services.perception``: the perception service."""

from eyegrasp.service import main_for
from services.perception.server import build

raise SystemExit(main_for("perception", build))
