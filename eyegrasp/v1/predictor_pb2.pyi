from eyegrasp.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ModelKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MODEL_KIND_UNSPECIFIED: _ClassVar[ModelKind]
    MODEL_KIND_CNN: _ClassVar[ModelKind]
    MODEL_KIND_MIN_PNET: _ClassVar[ModelKind]
    MODEL_KIND_OBB: _ClassVar[ModelKind]

class GripMode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    GRIP_MODE_UNSPECIFIED: _ClassVar[GripMode]
    GRIP_MODE_CLOSE: _ClassVar[GripMode]
    GRIP_MODE_OPEN: _ClassVar[GripMode]
MODEL_KIND_UNSPECIFIED: ModelKind
MODEL_KIND_CNN: ModelKind
MODEL_KIND_MIN_PNET: ModelKind
MODEL_KIND_OBB: ModelKind
GRIP_MODE_UNSPECIFIED: GripMode
GRIP_MODE_CLOSE: GripMode
GRIP_MODE_OPEN: GripMode

class PredictRequest(_message.Message):
    __slots__ = ("cloud", "cloud_id", "object_class", "hand", "model", "current", "obstacles", "avoid")
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    CLOUD_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_CLASS_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    CURRENT_FIELD_NUMBER: _ClassVar[int]
    OBSTACLES_FIELD_NUMBER: _ClassVar[int]
    AVOID_FIELD_NUMBER: _ClassVar[int]
    cloud: _common_pb2.PointCloud
    cloud_id: str
    object_class: _common_pb2.ObjectClass
    hand: _common_pb2.GripperKind
    model: ModelKind
    current: _common_pb2.JointState
    obstacles: _containers.RepeatedCompositeFieldContainer[_common_pb2.PointCloud]
    avoid: _containers.RepeatedCompositeFieldContainer[_common_pb2.Pose]
    def __init__(self, cloud: _Optional[_Union[_common_pb2.PointCloud, _Mapping]] = ..., cloud_id: _Optional[str] = ..., object_class: _Optional[_Union[_common_pb2.ObjectClass, str]] = ..., hand: _Optional[_Union[_common_pb2.GripperKind, str]] = ..., model: _Optional[_Union[ModelKind, str]] = ..., current: _Optional[_Union[_common_pb2.JointState, _Mapping]] = ..., obstacles: _Optional[_Iterable[_Union[_common_pb2.PointCloud, _Mapping]]] = ..., avoid: _Optional[_Iterable[_Union[_common_pb2.Pose, _Mapping]]] = ...) -> None: ...

class Validation(_message.Message):
    __slots__ = ("ok", "reasons", "fk_tcp_error", "tcp_height")
    OK_FIELD_NUMBER: _ClassVar[int]
    REASONS_FIELD_NUMBER: _ClassVar[int]
    FK_TCP_ERROR_FIELD_NUMBER: _ClassVar[int]
    TCP_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    ok: bool
    reasons: _containers.RepeatedScalarFieldContainer[str]
    fk_tcp_error: float
    tcp_height: float
    def __init__(self, ok: _Optional[bool] = ..., reasons: _Optional[_Iterable[str]] = ..., fk_tcp_error: _Optional[float] = ..., tcp_height: _Optional[float] = ...) -> None: ...

class Prediction(_message.Message):
    __slots__ = ("joints", "tcp", "model_id", "model", "validation", "inference_time", "grip_mode", "grip_mode_confidence")
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    TCP_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    VALIDATION_FIELD_NUMBER: _ClassVar[int]
    INFERENCE_TIME_FIELD_NUMBER: _ClassVar[int]
    GRIP_MODE_FIELD_NUMBER: _ClassVar[int]
    GRIP_MODE_CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    joints: _common_pb2.JointState
    tcp: _common_pb2.Pose
    model_id: str
    model: ModelKind
    validation: Validation
    inference_time: float
    grip_mode: GripMode
    grip_mode_confidence: float
    def __init__(self, joints: _Optional[_Union[_common_pb2.JointState, _Mapping]] = ..., tcp: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., model_id: _Optional[str] = ..., model: _Optional[_Union[ModelKind, str]] = ..., validation: _Optional[_Union[Validation, _Mapping]] = ..., inference_time: _Optional[float] = ..., grip_mode: _Optional[_Union[GripMode, str]] = ..., grip_mode_confidence: _Optional[float] = ...) -> None: ...

class PredictBatchRequest(_message.Message):
    __slots__ = ("requests",)
    REQUESTS_FIELD_NUMBER: _ClassVar[int]
    requests: _containers.RepeatedCompositeFieldContainer[PredictRequest]
    def __init__(self, requests: _Optional[_Iterable[_Union[PredictRequest, _Mapping]]] = ...) -> None: ...

class PredictBatchResponse(_message.Message):
    __slots__ = ("predictions",)
    PREDICTIONS_FIELD_NUMBER: _ClassVar[int]
    predictions: _containers.RepeatedCompositeFieldContainer[Prediction]
    def __init__(self, predictions: _Optional[_Iterable[_Union[Prediction, _Mapping]]] = ...) -> None: ...

class ListModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("model_id", "model", "object_class", "hand", "output", "num_points", "val_loss", "code_version", "sha256", "dataset_hash", "grip_head")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    OBJECT_CLASS_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_FIELD_NUMBER: _ClassVar[int]
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    VAL_LOSS_FIELD_NUMBER: _ClassVar[int]
    CODE_VERSION_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    DATASET_HASH_FIELD_NUMBER: _ClassVar[int]
    GRIP_HEAD_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    model: ModelKind
    object_class: _common_pb2.ObjectClass
    hand: _common_pb2.GripperKind
    output: str
    num_points: int
    val_loss: float
    code_version: str
    sha256: str
    dataset_hash: str
    grip_head: bool
    def __init__(self, model_id: _Optional[str] = ..., model: _Optional[_Union[ModelKind, str]] = ..., object_class: _Optional[_Union[_common_pb2.ObjectClass, str]] = ..., hand: _Optional[_Union[_common_pb2.GripperKind, str]] = ..., output: _Optional[str] = ..., num_points: _Optional[int] = ..., val_loss: _Optional[float] = ..., code_version: _Optional[str] = ..., sha256: _Optional[str] = ..., dataset_hash: _Optional[str] = ..., grip_head: _Optional[bool] = ...) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...
