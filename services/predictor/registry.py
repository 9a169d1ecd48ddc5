"""The model registry (``models/registry.json``): which checkpoint answers (class, hand, kind).

Format::

    {"format": "eyegrasp-model-registry", "version": 1,
     "defaults": {"five_finger": ["cnn", "min_pnet", "obb"],
                  "two_finger": ["min_pnet", "cnn", "obb"]},
     "models": [{"kind": "min_pnet", "object_class": "bottle", "hand": "two_finger",
                 "output": "joints", "checkpoint": "min_pnet/min_pnet_bottle_two_finger_joints.pt",
                 "sha256": "...", "val_loss": 1.2e-4, "dataset_hash": "...",
                 "code_version": "..."}]}

``checkpoint`` paths are relative to the registry's folder. One entry per
(kind, class, hand, output); registering again replaces it. When a request does not
name a kind, ``defaults[hand]`` gives the preference order: the paper found the CNN
best with the five-finger hand (section 5.3.1) and Min-PNet best with the
two-finger gripper (Table 5).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eyegrasp.errors import FailedPrecondition
from eyegrasp.runtime import atomic_write_text

FORMAT_NAME = "eyegrasp-model-registry"
FORMAT_VERSION = 1
DEFAULT_PREFERENCE = {
    "five_finger": ["cnn", "min_pnet", "obb"],
    "two_finger": ["min_pnet", "cnn", "obb"],
}


@dataclass(frozen=True)
class Entry:
    kind: str
    object_class: str
    hand: str
    output: str
    checkpoint: Path  # absolute
    sha256: str
    val_loss: float


def empty_registry() -> dict[str, Any]:
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "defaults": DEFAULT_PREFERENCE,
        "models": [],
    }


def read_registry(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FailedPrecondition(
            f"no model registry at {path}: train models with "
            "`eyegrasp train --all --data DATASET --out models`"
        )
    try:
        reg = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise FailedPrecondition(f"{path} is not valid JSON: {exc}") from exc
    if reg.get("format") != FORMAT_NAME or reg.get("version") != FORMAT_VERSION:
        raise FailedPrecondition(f"{path} is not an {FORMAT_NAME} v{FORMAT_VERSION} file")
    return reg


def register(path: str | Path, checkpoint: str | Path, payload: dict[str, Any], sha256: str) -> None:
    """Add or replace the entry of a checkpoint (atomic rewrite of the registry)."""
    path = Path(path)
    reg = read_registry(path) if path.is_file() else empty_registry()
    ckpt = Path(checkpoint).resolve()
    try:
        rel = str(ckpt.relative_to(path.parent.resolve()))
    except ValueError:
        rel = str(ckpt)
    key = (payload["kind"], payload["object_class"], payload["hand"], payload["output"])
    models = [m for m in reg["models"] if (m["kind"], m["object_class"], m["hand"], m["output"]) != key]
    models.append(
        {
            "kind": key[0],
            "object_class": key[1],
            "hand": key[2],
            "output": key[3],
            "checkpoint": rel,
            "sha256": sha256,
            "val_loss": float(payload["metrics"].get("val_loss", float("nan"))),
            "dataset_hash": payload["dataset_hash"],
            "code_version": payload["code_version"],
        }
    )
    reg["models"] = sorted(models, key=lambda m: (m["object_class"], m["hand"], m["kind"], m["output"]))
    atomic_write_text(path, json.dumps(reg, indent=1))


def entries(path: str | Path) -> tuple[list[Entry], dict[str, list[str]]]:
    path = Path(path)
    reg = read_registry(path)
    out = []
    for m in reg["models"]:
        ck = Path(m["checkpoint"])
        if not ck.is_absolute():
            ck = path.parent / ck
        out.append(
            Entry(m["kind"], m["object_class"], m["hand"], m["output"], ck, m["sha256"], m["val_loss"])
        )
    return out, reg.get("defaults", DEFAULT_PREFERENCE)
