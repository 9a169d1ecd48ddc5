"""In-process fake camera: exact analytic tabletop frames (see ``synthetic.py``).

It speaks the same interface as the sim source (frames with segmentation, joint
state and T_base_camera), so the servicer and the ground-truth detector run
unchanged in tests without MuJoCo. Each grab renders the next seeded scene.
"""

from __future__ import annotations

import itertools

from services.perception.frame import Frame
from services.perception.pipeline import ChopBox
from services.perception.synthetic import tabletop_scene


class FakeSource:
    name = "fake"

    def __init__(self, seed: int = 0, n_objects: int = 1, width: int = 640,
                 height: int = 480) -> None:
        from services.perception.synthetic import d435_intrinsics

        self._seeds = itertools.count(seed)
        self.n_objects = n_objects
        self.K = d435_intrinsics(width or 640, height or 480)
        self.frames_served = 0
        self.last_shapes: list = []

    def grab(self) -> Frame:
        seed = next(self._seeds)
        frame, self.last_shapes = tabletop_scene(seed, self.n_objects, K=self.K)
        frame.stamp = float(self.frames_served)
        frame.seq = self.frames_served
        frame.source = "fake"
        self.frames_served += 1
        return frame

    def workspace(self) -> ChopBox | None:
        return ChopBox((0.2, -0.4, 0.005), (0.9, 0.4, 0.6))

    def close(self) -> None:
        pass
