"""The perception engine: source -> detector -> section 3.3 pipeline -> object clouds.

No grpc here. :class:`Perception.capture` grabs one frame, detects, builds one
3000 x 3 base-frame cloud per detection (``pipeline.object_cloud``), keeps them in a
small LRU for ``GetCloud`` and hands them to the publishers. A detection whose cloud
cannot be built (outside the chop box, too few points) is skipped with its reason;
when no cloud at all can be built, the capture fails with every reason.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from eyegrasp.errors import FailedPrecondition, InvalidArgument, NotFound
from services.perception.backends.base import Source
from services.perception.detectors.base import Detection, Detector
from services.perception.frame import CLASSES, Frame
from services.perception.pipeline import CloudParams, object_cloud

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ObjectCloudResult:
    cloud_id: str
    detection: Detection
    xyz: np.ndarray          # (N, 3) float32, base frame
    centroid: np.ndarray     # (3,)
    raw_points: int
    joints: np.ndarray | None
    stamp: float
    seq: int


@dataclass
class CaptureResult:
    frame: Frame
    objects: list[ObjectCloudResult]
    skipped: list[tuple[Detection, str]] = field(default_factory=list)
    capture_time: float = 0.0
    process_time: float = 0.0
    #: with ``include_neighbours``: the clouds of the other detections (not cached,
    #: not published)
    neighbours: list[ObjectCloudResult] = field(default_factory=list)


def choose(detections: list[Detection], object_class: str | None = None,
           object_name: str = "") -> list[Detection]:
    """The detections of ``object_class`` (None = any class) and, when given, of scene
    object ``object_name``, best first: by score, then by box area (larger first);
    the first is the capture's target."""
    wanted = [d for d in detections
              if (object_class is None or d.object_class == object_class)
              and (not object_name or d.name == object_name)]
    return sorted(wanted, key=lambda d: (-d.score, -d.area))


class Perception:
    def __init__(self, source: Source, detector: Detector, params: CloudParams,
                 cache_size: int = 64, chop_from_scene: bool = True,
                 publishers: list[Callable[[list[ObjectCloudResult]], None]] | None = None,
                 frame_publishers: list[Callable[[Frame], None]] | None = None) -> None:
        self.source, self.detector, self.params = source, detector, params
        self.cache_size = cache_size
        self.chop_from_scene = chop_from_scene
        self.publishers = list(publishers or [])
        self.frame_publishers = list(frame_publishers or [])
        self._cache: OrderedDict[str, ObjectCloudResult] = OrderedDict()
        self._lock = threading.Lock()        # one capture at a time (one camera)
        self._cache_lock = threading.Lock()
        self._seq = 0
        self._token = secrets.token_hex(3)   # ids stay unique across restarts

    def capture(self, object_class: str | None = None, num_points: int | None = None,
                seed: int | None = None, publish: bool = True,
                object_name: str = "", max_objects: int = 0,
                include_neighbours: bool = False) -> CaptureResult:
        """One frame -> object clouds of the detections of ``object_class`` (None = any),
        best first (:func:`choose`); at most ``max_objects`` (0 = all) of them.
        ``include_neighbours``: also the clouds of every other detection (what a grasp of
        the first must keep clear of), sampled after the objects' (so those are the
        same either way); a neighbour whose cloud cannot be built is left out.
        ``object_name`` filters by the sim's object name and only with the
        ``ground_truth`` detector (the oracle-perception ablation); detectors that see
        for themselves ignore it and choose by class and score."""
        if object_class is not None and object_class not in CLASSES:
            raise InvalidArgument(f"object class must be one of {CLASSES}, got {object_class!r}")
        if max_objects < 0:
            raise InvalidArgument(f"max_objects must be >= 0 (0 = all), got {max_objects}")
        if num_points is not None and not 0 < num_points <= 640 * 480:
            raise InvalidArgument(f"num_points must be in 1..{640 * 480}, got {num_points}")
        with self._lock:
            t0 = time.perf_counter()
            frame = self.source.grab().validate()
            t1 = time.perf_counter()
            params = self.params
            if num_points:
                params = replace(params, num_points=num_points)
            if self.chop_from_scene:
                ws = self.source.workspace()
                if ws is not None:
                    params = replace(params, chop=ws)
            detections = self.detector.detect(frame)
            wanted = choose(detections, object_class,
                            object_name if self.detector.name == "ground_truth" else "")
            if not wanted and object_name and self.detector.name == "ground_truth":
                names = sorted(d.name for d in detections if d.name)
                raise FailedPrecondition(
                    f"no detection of object {object_name!r}"
                    + (f" of class {object_class}" if object_class else "")
                    + f" by {self.detector.name} (named detections: {names or 'none'})")
            if not wanted:
                seen = sorted({d.object_class for d in detections})
                raise FailedPrecondition(
                    f"no {object_class or 'object'} detected by {self.detector.name} in the "
                    f"frame from {frame.source or self.source.name}"
                    + (f" (detected: {seen})" if seen else ""))
            if max_objects:
                wanted = wanted[:max_objects]
            seq = self._seq
            self._seq += 1
            rng = np.random.default_rng(seed if seed is not None else seq)
            objects, skipped = [], []

            def cloud_of(det: Detection, cloud_id: str) -> ObjectCloudResult:
                """The detection's cloud (raises FailedPrecondition when none can be built)."""
                res = object_cloud(frame, det.box, params, rng, det.mask)
                return ObjectCloudResult(
                    cloud_id=cloud_id, detection=det, xyz=res.xyz,
                    centroid=res.centroid, raw_points=res.raw_points,
                    joints=None if frame.joints is None else np.array(frame.joints, float),
                    stamp=frame.stamp, seq=seq)

            for k, det in enumerate(wanted):
                try:
                    objects.append(cloud_of(det, f"{self._token}-{seq}-{k}"))
                except FailedPrecondition as e:
                    skipped.append((det, str(e)))
            if not objects:
                reasons = "; ".join(f"{d.object_class} at {tuple(round(b) for b in d.box)}: {r}"
                                    for d, r in skipped)
                raise FailedPrecondition(f"no object cloud could be built: {reasons}")
            neighbours = []
            if include_neighbours:
                taken = {id(d) for d in wanted}
                for k, det in enumerate(d for d in detections if id(d) not in taken):
                    try:
                        neighbours.append(cloud_of(det, f"{self._token}-{seq}-n{k}"))
                    except FailedPrecondition:
                        continue  # outside the chop box, too few points: nothing to avoid
            t2 = time.perf_counter()
        with self._cache_lock:
            for o in objects:
                self._cache[o.cloud_id] = o
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        if publish:
            for fpub in self.frame_publishers:
                try:
                    fpub(frame)
                except Exception:  # a stream failure must not fail Capture
                    log.exception("publishing the frame cloud failed")
            for pub in self.publishers:
                try:
                    pub(objects)
                except Exception:  # a stream failure must not fail Capture
                    log.exception("publishing clouds failed")
        return CaptureResult(frame, objects, skipped, t1 - t0, t2 - t1, neighbours)

    def get(self, cloud_id: str) -> ObjectCloudResult:
        with self._cache_lock:
            try:
                obj = self._cache[cloud_id]
            except KeyError:
                raise NotFound(f"cloud {cloud_id!r} is not (or no longer) kept; the last "
                               f"{self.cache_size} clouds are") from None
            self._cache.move_to_end(cloud_id)
            return obj

    def close(self) -> None:
        self.source.close()
