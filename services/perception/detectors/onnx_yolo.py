"""YOLO-family ONNX detector run through OpenCV's DNN module (no weights downloaded).

The user supplies the model file (e.g. a YOLOv5/YOLOv8 export with 80 COCO classes).
Both output layouts are read:

- YOLOv5 style ``(1, A, 5 + C)``: cx, cy, w, h, objectness, C class scores
  (score = objectness * class score);
- YOLOv8 style ``(1, 4 + C, A)``: cx, cy, w, h, C class scores.

Boxes are in the letterboxed input's pixels (the frame is resized keeping its aspect
ratio into ``input_size`` x ``input_size`` and padded with grey 114) and are mapped
back to the frame. Non-maximum suppression by ``cv2.dnn.NMSBoxes`` per class.
COCO ids 39 bottle, 45 bowl and 32 sports ball become our bottle, bowl and ball;
other COCO classes are dropped unless ``keep_other`` (then: ``other``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eyegrasp.errors import ConfigError, FailedPrecondition
from services.perception.detectors.base import Detection
from services.perception.frame import Frame

COCO_TO_CLASS = {39: "bottle", 45: "bowl", 32: "ball"}
COCO_LABELS = {39: "bottle", 45: "bowl", 32: "sports ball"}


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float, float, float]:
    """(image size x size x 3, scale, pad_x, pad_y): resized keeping the aspect, padded."""
    import cv2

    h, w = rgb.shape[:2]
    scale = min(size / w, size / h)
    nw, nh = round(w * scale), round(h * scale)
    out = np.full((size, size, 3), 114, np.uint8)
    px, py = (size - nw) // 2, (size - nh) // 2
    out[py:py + nh, px:px + nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return out, scale, float(px), float(py)


def decode(out: np.ndarray, conf_threshold: float, layout: str = "auto"
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (M, 4) cx cy w h, scores (M,), class ids (M,)) above the threshold.

    ``layout`` "v8" = (4 + C, A), "v5" = (A, 5 + C); "auto": the smaller dimension is
    the attributes (A is thousands for real exports), first -> v8, last -> v5.
    """
    a = np.asarray(out, dtype=np.float32)
    if a.ndim == 3:
        a = a[0]
    if a.ndim != 2:
        raise FailedPrecondition(f"YOLO output must be 2-D or 3-D, got shape {out.shape}")
    if layout == "auto":
        layout = "v8" if a.shape[0] < a.shape[1] else "v5"
    if layout == "v8":
        a = a.T
        if a.shape[1] < 5:
            raise FailedPrecondition(f"YOLOv8 output needs >= 5 attributes, got {a.shape[1]}")
        cls_scores = a[:, 4:]
    elif layout == "v5":
        if a.shape[1] < 6:
            raise FailedPrecondition(f"YOLOv5 output rows need >= 6 values, got {a.shape[1]}")
        cls_scores = a[:, 5:] * a[:, 4:5]
    else:
        raise ConfigError(f"layout must be auto, v5 or v8, got {layout!r}")
    ids = np.argmax(cls_scores, axis=1)
    scores = cls_scores[np.arange(len(a)), ids]
    keep = scores >= conf_threshold
    return a[keep, :4], scores[keep], ids[keep]


class OnnxYoloDetector:
    name = "onnx"

    def __init__(self, model_path: str | Path, input_size: int = 640,
                 conf_threshold: float = 0.25, nms_threshold: float = 0.45,
                 class_map: dict[int, str] | None = None, keep_other: bool = False,
                 layout: str = "auto") -> None:
        import cv2

        p = Path(model_path)
        if not p.is_file():
            raise ConfigError(f"ONNX model {p} does not exist (supply a YOLO .onnx export)")
        try:
            self.net = cv2.dnn.readNetFromONNX(str(p))
        except cv2.error as e:
            raise ConfigError(f"OpenCV DNN cannot load {p}: {e}") from e
        if input_size <= 0 or input_size % 32:
            raise ConfigError(f"onnx input size must be a positive multiple of 32, got {input_size}")
        self.input_size = input_size
        self.conf, self.nms = conf_threshold, nms_threshold
        self.class_map = dict(class_map or COCO_TO_CLASS)
        self.keep_other = keep_other
        if layout not in ("auto", "v5", "v8"):
            raise ConfigError(f"layout must be auto, v5 or v8, got {layout!r}")
        self.layout = layout

    def raw(self, rgb: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        import cv2

        img, scale, px, py = letterbox(rgb, self.input_size)
        blob = cv2.dnn.blobFromImage(img, 1 / 255.0, (self.input_size, self.input_size),
                                     swapRB=False, crop=False)
        self.net.setInput(blob)
        return np.asarray(self.net.forward()), scale, px, py

    def detect(self, frame: Frame) -> list[Detection]:
        import cv2

        out, scale, px, py = self.raw(frame.rgb)
        boxes, scores, ids = decode(out, self.conf, self.layout)
        H, W = frame.shape
        dets = []
        for cid in np.unique(ids):
            cid = int(cid)
            cls = self.class_map.get(cid, "other" if self.keep_other else None)
            if cls is None:
                continue
            sel = np.flatnonzero(ids == cid)
            b = boxes[sel]
            xywh = np.c_[b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 2], b[:, 3]]
            keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores[sel].tolist(), self.conf, self.nms)
            for j in np.asarray(keep, dtype=int).reshape(-1):
                x, y, w, h = xywh[j]
                x0 = float(np.clip((x - px) / scale, 0, W))
                y0 = float(np.clip((y - py) / scale, 0, H))
                x1 = float(np.clip((x + w - px) / scale, 0, W))
                y1 = float(np.clip((y + h - py) / scale, 0, H))
                if x1 - x0 < 1 or y1 - y0 < 1:
                    continue
                dets.append(Detection(box=(x0, y0, x1, y1), object_class=cls,
                                      score=float(np.clip(scores[sel][j], 0, 1)),
                                      label=COCO_LABELS.get(cid, f"coco:{cid}"),
                                      detector=self.name))
        dets.sort(key=lambda d: -d.score)
        return dets
