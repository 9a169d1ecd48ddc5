"""Builds tiny YOLO-shaped ONNX models with the ``onnx`` package (no downloads).

The model's output is fixed candidate boxes whose class scores are multiplied by
``2 * mean(image)``: a black image gives no detection, a mid-grey one the stored
scores, so the test sees that the network really reads its input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def build(path: Path, rows: np.ndarray, size: int = 64, layout: str = "v8") -> Path:
    """rows: (A, 4 + C) [cx, cy, w, h, scores...] (v8) or (A, 5 + C) with objectness (v5)."""
    rows = np.asarray(rows, np.float32)
    ncoord = 4 if layout == "v8" else 5
    boxes, scores = rows[:, :ncoord], rows[:, ncoord:]
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])
    if layout == "v8":
        out_shape = [1, rows.shape[1], rows.shape[0]]
        b_const, s_const = boxes.T[None], scores.T[None]
        axis = 1
    else:
        out_shape = [1, rows.shape[0], rows.shape[1]]
        b_const, s_const = boxes[None], scores[None]
        axis = 2
    out = helper.make_tensor_value_info("output0", TensorProto.FLOAT, out_shape)
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Mul", ["m", "two"], ["gain"]),
        helper.make_node("Mul", ["S", "gain"], ["s"]),
        helper.make_node("Concat", ["B", "s"], ["output0"], axis=axis),
    ]
    inits = [numpy_helper.from_array(np.array([2.0], np.float32), "two"),
             numpy_helper.from_array(np.ascontiguousarray(b_const), "B"),
             numpy_helper.from_array(np.ascontiguousarray(s_const), "S")]
    graph = helper.make_graph(nodes, "tiny_yolo", [inp], [out], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
