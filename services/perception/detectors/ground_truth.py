"""Ground-truth detector from the simulator's segmentation image.

Each segmentation id that the frame's labels name (the sim's ``GetScene``
SceneObject.segmentation_id -> object_class) and that covers at least
``min_pixels`` pixels becomes one detection: the tight box of its pixels, its class,
score 1, label = catalogue name, and the mask.
"""

from __future__ import annotations

import numpy as np

from eyegrasp.errors import FailedPrecondition
from services.perception.detectors.base import Detection, box_from_mask
from services.perception.frame import Frame


class GroundTruthDetector:
    name = "ground_truth"

    def __init__(self, min_pixels: int = 30) -> None:
        self.min_pixels = int(min_pixels)

    def detect(self, frame: Frame) -> list[Detection]:
        seg = frame.segmentation
        if seg is None:
            raise FailedPrecondition(
                f"the ground_truth detector needs a segmentation image; source "
                f"{frame.source or '?'} gives none (use detector 'geometric' or 'onnx')")
        ids, counts = np.unique(seg, return_counts=True)
        out = []
        for sid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            label = frame.seg_labels.get(int(sid))
            if sid == 0 or label is None or n < self.min_pixels:
                continue
            mask = seg == sid
            out.append(Detection(box=box_from_mask(mask), object_class=label.object_class,
                                 score=1.0, label=label.catalogue or label.object_class,
                                 detector=self.name, mask=mask, name=label.name))
        out.sort(key=lambda d: -d.area)
        return out
