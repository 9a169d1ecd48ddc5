"""The predictor core (no grpc): pick the model, run it, de-standardise, validate.

``Predictor.predict(cloud, object_class, hand, kind)`` -> :class:`PredictionResult`
with the 6 joint angles, the TCP ``T_base_tcp``, which model answered, the
validation (:mod:`validation`) and the forward-pass wall time.
``predict_batch`` groups requests by model and runs one batched forward per group.

Joint-output models: TCP = ``FK(q) @ T_flange_tcp``. TCP-output models: joints =
the closed-form IK solution nearest the current joints (or :data:`Q_HOME`).
A joint prediction whose grip mode is "by opening" (the two-finger inside grasp of a
bowl) is moved onto the rim circle fitted to its cloud (:mod:`refine`; ``refine_inside``
off: the network's grasp as it is), a bottle's side grasp onto the axis fitted to its
cloud (``refine_side``), a five-finger rim grasp of a bowl to where the oracle holds the
rim (``refine_rim``), a two-finger top-down grasp of an ``other`` object turned so its
jaws close across the cloud's narrow axis (``refine_jaws``); validation runs on the
grasp that is returned. A request with ``obstacles`` (the neighbours' points) gets a
joint grasp turned about the object's axis until its open hand meets the fewest of them,
each turn refined and validated as above (:mod:`clearance`, option ``clearance``); one
with ``avoid`` (the TCP poses of grasps blocked earlier in the pick) a grasp turned away
from them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eyegrasp import hands as _hands
from eyegrasp import kinematics
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from eyegrasp.hands import T_FLANGE_TCP
from eyegrasp.vocabulary import HANDS, MODEL_KINDS, OBJECT_CLASSES
from services.predictor import registry
from services.predictor.checkpoint import LoadedModel, load_network
from services.predictor.clearance import check_avoid, clear_grasp
from services.predictor.refine import (
    refine_inside_grasp,
    refine_jaw_axis,
    refine_rim_grasp,
    refine_side_grasp,
)
from services.predictor.standardize import vector_to_tcp
from services.predictor.validation import ValidationConfig, ValidationResult, validate

#: Where a side grasp's TCP sits (refine.refine_side_grasp): the two-finger TCP between
#: the pads, on the bottle's axis (None); the five-finger TCP this far in front of the
#: palm face (eyegrasp.hands.FiveFingerSpec.palm_face_to_tcp), as the oracle places it
#: (services/sim/oracle.py).
SIDE_STANDOFF: dict[str, float | None] = {
    "two_finger": None,
    "five_finger": _hands.FIVE_FINGER.palm_face_to_tcp,
}

#: Elbow-up configuration over the table, used to choose among IK solutions when the
#: request carries no current joints.
Q_HOME = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


@dataclass
class Request:
    cloud: np.ndarray
    object_class: str
    hand: str
    kind: str | None = None  # None: the registry's preference for the hand
    current: np.ndarray | None = None
    #: points of the neighbouring objects (M, 3, base frame; the capture's other
    #: detections), or None: the grasp is turned clear of them (clearance.py)
    obstacles: np.ndarray | None = None
    #: TCP poses (K, 4, 4, base frame) of grasps blocked earlier in the pick, or None:
    #: a grasp near one is turned away from it (clearance.py)
    avoid: np.ndarray | None = None


@dataclass
class PredictionResult:
    joints: np.ndarray
    tcp: np.ndarray
    model: LoadedModel
    validation: ValidationResult
    inference_time: float
    #: the predicted grip mode: True = grip by opening (inside grasp), None = the model
    #: has no grip-mode head (an older checkpoint)
    grip_by_opening: bool | None = None
    #: the head's probability of the mode it chose (nan without a head)
    grip_confidence: float = float("nan")
    #: what the rim or axis refinement did ("" when none ran; refine.refine_inside_grasp,
    #: refine.refine_side_grasp)
    refinement: str = ""


class Predictor:
    def __init__(
        self,
        models: Sequence[LoadedModel],
        preference: dict[str, list[str]] | None = None,
        validation: ValidationConfig = ValidationConfig(),
        output: str = "joints",
        refine_inside: bool = True,
        refine_side: bool = True,
        refine_rim: bool = True,
        refine_jaws: bool = True,
        clearance: bool = True,
    ) -> None:
        self.models = list(models)
        self.clearance = clearance
        self.refine_inside = refine_inside
        self.refine_side = refine_side
        self.refine_rim = refine_rim
        self.refine_jaws = refine_jaws
        self.preference = preference or registry.DEFAULT_PREFERENCE
        self.validation = validation
        self.output = output
        self._lock = threading.Lock()  # one forward at a time: the CPU has 2 cores

    @classmethod
    def from_registry(
        cls,
        path: str | Path,
        *,
        device: str = "cpu",
        validation: ValidationConfig = ValidationConfig(),
        output: str = "joints",
        refine_inside: bool = True,
        refine_side: bool = True,
        refine_rim: bool = True,
        refine_jaws: bool = True,
        clearance: bool = True,
    ) -> Predictor:
        ents, prefs = registry.entries(path)
        if not ents:
            raise FailedPrecondition(f"the registry {path} lists no models; run `eyegrasp train --all`")
        return cls([load_network(e.checkpoint, device) for e in ents], prefs, validation, output,
                   refine_inside, refine_side, refine_rim, refine_jaws, clearance)

    # --- selection ------------------------------------------------------------------------
    def select(self, object_class: str, hand: str, kind: str | None = None) -> LoadedModel:
        if object_class not in OBJECT_CLASSES:
            raise InvalidArgument(f"object class must be one of {OBJECT_CLASSES}, got {object_class!r}")
        if hand not in HANDS:
            raise InvalidArgument(f"hand must be one of {HANDS}, got {hand!r}")
        if kind is not None and kind not in MODEL_KINDS:
            raise InvalidArgument(f"model kind must be one of {MODEL_KINDS}, got {kind!r}")
        cands = [m for m in self.models if m.object_class == object_class and m.hand == hand]
        order = [kind] if kind else list(self.preference.get(hand, MODEL_KINDS))
        for k in order:
            ms = [m for m in cands if m.kind == k]
            if ms:
                ms.sort(key=lambda m: (m.output != self.output, m.val_loss))
                return ms[0]
        have = sorted({f"{m.kind}/{m.object_class}/{m.hand}" for m in self.models})
        raise FailedPrecondition(
            f"no {kind or 'model'} for class {object_class!r} and hand {hand!r}; "
            f"loaded models: {have or 'none'} (train one with `eyegrasp train`)"
        )

    # --- prediction -----------------------------------------------------------------------
    def _finish(self, model: LoadedModel, y: np.ndarray, req: Request, dt: float,
                p_open: float | None = None) -> PredictionResult:
        T_flange_tcp = T_FLANGE_TCP[req.hand]
        ctx = {"cloud": np.asarray(req.cloud), "envelope": model.envelope}
        refinement = ""
        # the grip mode: by opening (the inside grasp), by closing (no head: closing); a
        # NaN probability is neither, so no refinement runs on it
        opening = bool(p_open is not None and p_open >= 0.5)
        closing = bool(p_open is None or p_open < 0.5)
        if model.output == "joints":
            def refine(qx: np.ndarray) -> tuple[np.ndarray, str]:
                if self.refine_inside and opening:
                    return refine_inside_grasp(qx, ctx["cloud"], T_flange_tcp)[::2]
                if self.refine_side and req.object_class == "bottle" and closing:
                    return refine_side_grasp(qx, ctx["cloud"], T_flange_tcp,
                                             SIDE_STANDOFF[req.hand])[::2]
                if self.refine_rim and req.object_class == "bowl" and req.hand == "five_finger" and closing:
                    return refine_rim_grasp(qx, ctx["cloud"], T_flange_tcp,
                                            _hands.FIVE_FINGER.rim_tcp_inside)[::2]
                if self.refine_jaws and req.object_class == "other" and req.hand == "two_finger" and closing:
                    return refine_jaw_axis(qx, ctx["cloud"], T_flange_tcp)[::2]
                return qx, ""

            q = y.copy()
            if self.clearance and ((req.obstacles is not None and len(req.obstacles))
                                   or (req.avoid is not None and len(req.avoid))):
                # turned about the object's axis, clear of the neighbours (clearance.py);
                # each candidate refined as the grasp would be, and validated
                pivot = None
                if req.hand == "five_finger" and req.object_class == "bowl":
                    c = ctx["cloud"].reshape(-1, 3)
                    pivot = (c[:, :2].min(axis=0) + c[:, :2].max(axis=0)) / 2  # a rim grasp's TCP is near the rim
                cl = clear_grasp(q, req.obstacles, ctx["cloud"], req.hand, T_flange_tcp, pivot_xy=pivot,
                                 finish=lambda qx: refine(qx)[0],
                                 accept=lambda qx: validate(qx, None, req.hand, self.validation, **ctx,
                                                            grip_by_opening=opening).ok,
                                 limits=self.validation.safety_limits(), avoid=req.avoid)
                q = cl.raw
                clear_note = cl.note
            else:
                clear_note = ""
            q, refinement = refine(q)
            if clear_note:
                refinement = "; ".join(x for x in (refinement, f"clearance: {clear_note}") if x)
            tcp = kinematics.fk(q, T_flange_tcp) if np.all(np.isfinite(q)) else np.full((4, 4), np.nan)
            val = validate(q, None, req.hand, self.validation, **ctx, grip_by_opening=opening)
        else:
            tcp = vector_to_tcp(y)
            ref = Q_HOME if req.current is None else req.current
            try:
                q = kinematics.ik_closest(tcp, ref, T_flange_tcp)
            except InvalidArgument as exc:  # Unreachable, or a non-finite pose
                q = np.full(6, np.nan)
                val = ValidationResult(False, [f"predicted TCP is not reachable: {exc}"])
            else:
                val = validate(q, tcp, req.hand, self.validation, **ctx, grip_by_opening=opening)
        if p_open is None:
            return PredictionResult(q, tcp, model, val, dt, refinement=refinement)
        return PredictionResult(q, tcp, model, val, dt, opening,
                                float(p_open if opening else 1.0 - p_open), refinement)

    def _check_current(self, req: Request) -> None:
        if req.current is not None:
            c = np.asarray(req.current, dtype=np.float64)
            if c.shape != (6,) or not np.all(np.isfinite(c)):
                raise InvalidArgument("current joints must be 6 finite values (rad) or empty")

    def predict(
        self,
        cloud: np.ndarray,
        object_class: str,
        hand: str,
        kind: str | None = None,
        current: np.ndarray | None = None,
    ) -> PredictionResult:
        return self.predict_batch([Request(cloud, object_class, hand, kind, current)])[0]

    def predict_batch(self, requests: Sequence[Request]) -> list[PredictionResult]:
        """All requests are checked before any forward runs (bad input changes nothing)."""
        if not requests:
            return []
        plan: dict[int, list[int]] = {}
        models: dict[int, LoadedModel] = {}
        clouds: list[np.ndarray] = []
        for i, r in enumerate(requests):
            try:
                m = self.select(r.object_class, r.hand, r.kind)
                if np.ndim(r.cloud) != 2:
                    raise InvalidArgument(f"cloud must have shape (N, 3), got {np.shape(r.cloud)}")
                clouds.append(m.check_clouds(r.cloud)[0])
                self._check_current(r)
                if r.obstacles is not None and (np.ndim(r.obstacles) != 2 or np.shape(r.obstacles)[1] != 3):
                    raise InvalidArgument(f"obstacles must have shape (M, 3), got {np.shape(r.obstacles)}")
                if r.avoid is not None:
                    check_avoid(r.avoid)
            except (InvalidArgument, FailedPrecondition) as exc:
                if len(requests) > 1:
                    raise type(exc)(f"request {i}: {exc}") from exc
                raise
            plan.setdefault(id(m), []).append(i)
            models[id(m)] = m
        out: list[PredictionResult | None] = [None] * len(requests)
        for key, idx in plan.items():
            m = models[key]
            batch = np.stack([clouds[i] for i in idx])
            with self._lock:
                t0 = time.perf_counter()
                y, p_open = m.predict_with_mode(batch)
                dt = time.perf_counter() - t0
            for j, i in enumerate(idx):
                out[i] = self._finish(m, y[j], requests[i], dt,
                                      None if p_open is None else float(p_open[j]))
        return [o for o in out if o is not None]

    def warmup(self) -> None:
        """One forward per model (first calls allocate; keep that out of requests)."""
        rng = np.random.default_rng(0)
        for m in self.models:
            cloud = rng.normal(scale=0.03, size=(1, m.num_points, 3)) + np.array([-0.45, -0.05, 0.05])
            m.predict(cloud.astype(np.float32))
