"""PredictorService servicer: proto <-> numpy around :class:`core.Predictor`. No logic.

``Predict`` takes an inline cloud or a ``cloud_id`` (fetched from the perception
service with ``GetCloud``, or from the local cache of the Zenoh cloud stream when
``subscribe`` is on); ``PredictBatch`` runs one batched forward per model;
``ListModels`` lists what the registry loaded. Health is SERVING once the models are
loaded; without a registry the service runs NOT_SERVING and every Predict answers
FAILED_PRECONDITION saying how to train models.
"""

from __future__ import annotations

import collections
import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import zenoh

from eyegrasp.convert import (
    CLASS_FROM_PROTO,
    CLASS_TO_PROTO,
    MODEL_KIND_FROM_PROTO,
    MODEL_KIND_TO_PROTO,
    cloud_from_proto,
    joints_from_proto,
    joints_to_proto,
    pose_from_proto,
    pose_to_proto,
)
from eyegrasp.errors import (
    EyegraspError,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    from_rpc_error,
)
from eyegrasp.hands import hand_kind, hand_name
from eyegrasp.runtime import limit_threads
from eyegrasp.service import Bundle, ServiceContext, service_name
from eyegrasp.v1 import common_pb2, perception_pb2, perception_pb2_grpc, predictor_pb2, predictor_pb2_grpc
from eyegrasp.zenoh_session import cloud_latest_key, prediction_key
from services.predictor.core import PredictionResult, Predictor, Request
from services.predictor.validation import ValidationConfig

log = logging.getLogger("eyegrasp.predictor")
ROOT = Path(__file__).resolve().parents[2]

CLASS_NAMES = CLASS_FROM_PROTO
CLASS_KINDS = CLASS_TO_PROTO
KIND_NAMES = MODEL_KIND_FROM_PROTO
KIND_ENUMS = MODEL_KIND_TO_PROTO


#: The most blocked grasps a request may name (PredictRequest.avoid).
MAX_AVOID = 8
#: The most neighbour points a request may carry (PredictRequest.obstacles, all clouds).
MAX_OBSTACLE_POINTS = 100_000


@dataclass
class PredictorOptions:
    """``[services.predictor.options]`` (all defaults work for the sim cell)."""

    registry: str = "models/registry.json"  # relative to the repository root
    device: str = "cpu"
    threads: int = 1  # torch threads for the forward pass
    output: str = "joints"  # preferred output kind when a class has both
    table_z: float = 0.0  # table surface in the base frame, m
    table_margin: float = 0.005  # TCP above the table by at least this, m
    link_margin: float = 0.005  # arm and hand capsules above the table by at least this, m
    fk_tol: float = 0.005  # FK(q) vs predicted TCP, m (TCP-output models)
    min_extent: float = 0.005  # degenerate cloud below this largest extent, m
    min_distinct_points: int = 32  # degenerate cloud below this many distinct points
    envelope_margin: float = 0.05  # cloud centroid vs the training range, m
    extent_margin: float = 0.03  # cloud extent vs the training range, m
    grasp_margin: float = 0.0  # grasp centre vs cloud bounds, m (0: from the hand geometry)
    jaw_margin: float = 0.002  # two-finger: refused when wider across the jaws than 74 mm + this, m
    max_batch: int = 256  # PredictBatch size limit
    perception_timeout_s: float = 2.0
    subscribe: bool = False  # cache clouds of the perception Zenoh stream
    publish: bool = False  # predict every streamed cloud and publish the Prediction
    stream_hand: str = "two_finger"  # hand used for streamed predictions
    cache_size: int = 32  # streamed clouds kept for cloud_id lookups
    warmup: bool = True
    refine_inside: bool = True  # move inside (bowl) grasps onto the cloud's rim circle (refine.py)
    refine_side: bool = True  # move bottle side grasps onto the cloud's axis (refine.py)
    refine_rim: bool = True  # move five-finger bowl rim grasps to the rim fitted to the cloud
    refine_jaws: bool = True  # turn two-finger top-down grasps of `other` across the cloud's narrow axis
    clearance: bool = True  # turn a grasp whose open hand meets the request's obstacles (clearance.py)


def class_name(value: int) -> str:
    try:
        return CLASS_NAMES[int(value)]
    except KeyError:
        raise InvalidArgument(
            f"object_class {value} is unspecified or unknown: use OBJECT_CLASS_BOTTLE (1), "
            "BOWL (2), BALL (3) or OTHER (4)"
        ) from None


def kind_name(value: int) -> str | None:
    if value == predictor_pb2.MODEL_KIND_UNSPECIFIED:
        return None
    try:
        return KIND_NAMES[int(value)]
    except KeyError:
        raise InvalidArgument(f"unknown model kind {value}: use CNN (1), MIN_PNET (2) or OBB (3)") from None


def to_proto(r: PredictionResult) -> predictor_pb2.Prediction:
    msg = predictor_pb2.Prediction(
        model_id=r.model.model_id,
        model=KIND_ENUMS[r.model.kind],
        validation=predictor_pb2.Validation(
            ok=r.validation.ok,
            reasons=r.validation.reasons,
            fk_tcp_error=r.validation.fk_tcp_error,
            tcp_height=r.validation.tcp_height,
        ),
        inference_time=r.inference_time,
    )
    if r.grip_by_opening is not None:
        msg.grip_mode = (predictor_pb2.GRIP_MODE_OPEN if r.grip_by_opening
                         else predictor_pb2.GRIP_MODE_CLOSE)
        msg.grip_mode_confidence = r.grip_confidence
    if np.all(np.isfinite(r.joints)):
        msg.joints.CopyFrom(joints_to_proto(r.joints))
    if np.all(np.isfinite(r.tcp)):
        msg.tcp.CopyFrom(pose_to_proto(r.tcp))
    return msg


class CloudCache:
    """The latest streamed clouds by id (bounded, thread-safe)."""

    def __init__(self, size: int) -> None:
        self._d: collections.OrderedDict[str, perception_pb2.ObjectCloud] = collections.OrderedDict()
        self._size = size
        self._lock = threading.Lock()

    def put(self, oc: perception_pb2.ObjectCloud) -> None:
        with self._lock:
            self._d[oc.cloud_id] = oc
            self._d.move_to_end(oc.cloud_id)
            while len(self._d) > self._size:
                self._d.popitem(last=False)

    def get(self, cid: str) -> perception_pb2.ObjectCloud | None:
        with self._lock:
            return self._d.get(cid)


class PredictorServicer(predictor_pb2_grpc.PredictorServiceServicer):
    def __init__(
        self,
        predictor: Predictor | None,
        options: PredictorOptions,
        perception: Any = None,
        why_no_models: str = "",
    ) -> None:
        self.predictor = predictor
        self.options = options
        self._perception = perception  # callable () -> PerceptionServiceStub
        self.cache = CloudCache(options.cache_size)
        self.why_no_models = why_no_models

    def _engine(self) -> Predictor:
        if self.predictor is None:
            raise FailedPrecondition(f"no models loaded: {self.why_no_models}")
        return self.predictor

    def _fetch(self, cid: str) -> perception_pb2.ObjectCloud:
        if not cid:
            raise InvalidArgument("cloud_id is empty: send a cloud inline or a perception cloud id")
        oc = self.cache.get(cid)
        if oc is not None:
            return oc
        if self._perception is None:
            raise FailedPrecondition("cloud ids need the perception service, which is not configured")
        try:
            return self._perception().GetCloud(
                perception_pb2.GetCloudRequest(cloud_id=cid), timeout=self.options.perception_timeout_s
            )
        except grpc.RpcError as e:
            err = from_rpc_error(e, f"perception GetCloud({cid!r})", read=True)
            if isinstance(err, NotFound):
                raise NotFound(f"perception has no cloud {cid!r} (evicted or never captured)") from None
            raise err from None

    def _request(self, req: predictor_pb2.PredictRequest) -> Request:
        which = req.WhichOneof("source")
        cls_value = req.object_class
        if which == "cloud":
            cloud = cloud_from_proto(req.cloud)
            if req.cloud.header.frame_id not in ("", "base"):
                raise InvalidArgument(
                    f"cloud must be in the base frame, got frame_id {req.cloud.header.frame_id!r}"
                )
        elif which == "cloud_id":
            oc = self._fetch(req.cloud_id)
            cloud = cloud_from_proto(oc.cloud)
            if cls_value == common_pb2.OBJECT_CLASS_UNSPECIFIED:
                cls_value = oc.detection.object_class
        else:
            raise InvalidArgument("request has no cloud: set cloud (inline) or cloud_id")
        try:
            hand = hand_name(req.hand)
        except ValueError as exc:
            raise InvalidArgument(str(exc)) from None
        current = None
        if req.HasField("current") and len(req.current.position):
            current = joints_from_proto(req.current)
        obstacles = None
        if len(req.obstacles):
            parts = []
            for k, pc in enumerate(req.obstacles):
                if pc.header.frame_id not in ("", "base"):
                    raise InvalidArgument(f"obstacles[{k}] must be in the base frame, got frame_id "
                                          f"{pc.header.frame_id!r}")
                try:
                    parts.append(cloud_from_proto(pc, min_points=0, max_points=MAX_OBSTACLE_POINTS))
                except (InvalidArgument, ResourceExhausted) as exc:
                    raise type(exc)(f"obstacles[{k}]: {exc}") from None
            obstacles = np.concatenate(parts)
            if len(obstacles) > MAX_OBSTACLE_POINTS:
                raise ResourceExhausted(f"obstacles have {len(obstacles)} points in all, at most "
                                        f"{MAX_OBSTACLE_POINTS} accepted")
        if len(req.avoid) > MAX_AVOID:
            raise InvalidArgument(f"avoid has {len(req.avoid)} poses, at most {MAX_AVOID} accepted")
        avoid = []
        for k, pose in enumerate(req.avoid):
            try:
                avoid.append(pose_from_proto(pose))
            except InvalidArgument as exc:
                raise InvalidArgument(f"avoid[{k}]: {exc}") from None
        return Request(cloud, class_name(cls_value), hand, kind_name(req.model), current, obstacles,
                       avoid=np.array(avoid) if avoid else None)

    def Predict(
        self, request: predictor_pb2.PredictRequest, context: grpc.ServicerContext
    ) -> predictor_pb2.Prediction:
        r = self._request(request)
        return to_proto(self._engine().predict_batch([r])[0])

    def PredictBatch(
        self, request: predictor_pb2.PredictBatchRequest, context: grpc.ServicerContext
    ) -> predictor_pb2.PredictBatchResponse:
        n = len(request.requests)
        if n > self.options.max_batch:
            raise ResourceExhausted(f"batch of {n} requests, at most {self.options.max_batch} accepted")
        reqs = []
        for i, r in enumerate(request.requests):
            try:
                reqs.append(self._request(r))
            except EyegraspError as exc:
                raise type(exc)(f"request {i}: {exc}") from None
        results = self._engine().predict_batch(reqs)
        return predictor_pb2.PredictBatchResponse(predictions=[to_proto(x) for x in results])

    def ListModels(
        self, request: predictor_pb2.ListModelsRequest, context: grpc.ServicerContext
    ) -> predictor_pb2.ListModelsResponse:
        out = predictor_pb2.ListModelsResponse()
        if self.predictor is None:
            return out
        for m in self.predictor.models:
            out.models.add(
                model_id=m.model_id,
                model=KIND_ENUMS[m.kind],
                object_class=CLASS_KINDS[m.object_class],
                hand=hand_kind(m.hand),
                output=m.output,
                num_points=m.num_points,
                val_loss=m.val_loss,
                code_version=m.code_version,
                sha256=m.sha256,
                dataset_hash=m.dataset_hash,
                grip_head=m.grip_head,
            )
        return out

    # --- Zenoh stream -------------------------------------------------------------------------
    def on_cloud(self, payload: bytes) -> tuple[str, predictor_pb2.Prediction | None]:
        """Cache one streamed ObjectCloud; predict it when publishing is on."""
        oc = perception_pb2.ObjectCloud.FromString(payload)
        if not oc.cloud_id:
            return "", None
        self.cache.put(oc)
        if not self.options.publish or self.predictor is None:
            return oc.cloud_id, None
        try:
            req = Request(
                cloud_from_proto(oc.cloud),
                class_name(oc.detection.object_class),
                self.options.stream_hand,
            )
            return oc.cloud_id, to_proto(self.predictor.predict_batch([req])[0])
        except EyegraspError as exc:
            log.warning("streamed cloud %s not predicted: %s", oc.cloud_id, exc)
            return oc.cloud_id, None


def _registry_path(opts: PredictorOptions) -> Path:
    p = Path(opts.registry)
    return p if p.is_absolute() else ROOT / p


def build(ctx: ServiceContext) -> Bundle:
    opts = ctx.options(PredictorOptions)
    limit_threads(opts.threads)
    val = ValidationConfig(
        table_z=opts.table_z,
        table_margin=opts.table_margin,
        link_margin=opts.link_margin,
        fk_tol=opts.fk_tol,
        min_extent=opts.min_extent,
        min_distinct_points=opts.min_distinct_points,
        envelope_margin=opts.envelope_margin,
        extent_margin=opts.extent_margin,
        grasp_margin=opts.grasp_margin or None,
        jaw_margin=opts.jaw_margin,
    )
    predictor, why = None, ""
    reg = _registry_path(opts)
    try:
        predictor = Predictor.from_registry(reg, device=opts.device, validation=val, output=opts.output,
                                            refine_inside=opts.refine_inside,
                                            refine_side=opts.refine_side,
                                            refine_rim=opts.refine_rim, refine_jaws=opts.refine_jaws,
                                            clearance=opts.clearance)
        if opts.warmup:
            predictor.warmup()
    except FailedPrecondition as exc:
        why = str(exc)
        log.warning("predictor has no models: %s", exc)

    stub_lock = threading.Lock()
    stub: list[Any] = []

    def perception() -> Any:
        with stub_lock:
            if not stub:
                stub.append(perception_pb2_grpc.PerceptionServiceStub(ctx.channel_to("perception")))
            return stub[0]

    try:
        ctx.address_of("perception")
        perception_fn = perception
    except Exception:  # no perception in this cell
        perception_fn = None
    servicer = PredictorServicer(predictor, opts, perception_fn, why)
    on_stop: list[Any] = []
    if opts.subscribe and ctx.cell.zenoh.enabled:
        on_stop.extend(_start_stream(ctx, servicer, opts))
    ctx.health.set_serving(predictor is not None)
    if predictor is not None:
        log.info("predictor serving %d models from %s", len(predictor.models), reg)
    return Bundle(
        servicers=[(predictor_pb2_grpc.add_PredictorServiceServicer_to_server, servicer)],
        service_names=[service_name(predictor_pb2, "PredictorService")],
        on_stop=on_stop,
    )


def _start_stream(ctx: ServiceContext, servicer: PredictorServicer, opts: PredictorOptions) -> list[Any]:
    """Subscribe to ``eyegrasp/<cell>/perception/cloud/latest``; publish predictions on
    ``eyegrasp/<cell>/predictor/prediction/<cloud_id>`` (BLOCK: a prediction is not a
    'latest frame wins' sample)."""
    session = ctx.zenoh()
    cell = ctx.cell.name

    def handler(sample: Any) -> None:
        try:
            cid, pred = servicer.on_cloud(sample.payload.to_bytes())
            if pred is not None:
                session.put(
                    prediction_key(cell, cid),
                    pred.SerializeToString(),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
        except Exception:  # never kill the Zenoh callback thread
            log.exception("error handling a streamed cloud")

    sub = session.declare_subscriber(cloud_latest_key(cell), handler)
    return [sub.undeclare]


__all__ = ["PredictorOptions", "PredictorServicer", "build", "class_name", "kind_name", "to_proto"]
