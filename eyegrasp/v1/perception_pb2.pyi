from eyegrasp.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class CaptureRequest(_message.Message):
    __slots__ = ("object_class", "num_points", "include_frame", "no_publish", "seed", "object_name", "max_objects", "include_neighbours")
    OBJECT_CLASS_FIELD_NUMBER: _ClassVar[int]
    NUM_POINTS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_FRAME_FIELD_NUMBER: _ClassVar[int]
    NO_PUBLISH_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OBJECT_NAME_FIELD_NUMBER: _ClassVar[int]
    MAX_OBJECTS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_NEIGHBOURS_FIELD_NUMBER: _ClassVar[int]
    object_class: _common_pb2.ObjectClass
    num_points: int
    include_frame: bool
    no_publish: bool
    seed: int
    object_name: str
    max_objects: int
    include_neighbours: bool
    def __init__(self, object_class: _Optional[_Union[_common_pb2.ObjectClass, str]] = ..., num_points: _Optional[int] = ..., include_frame: _Optional[bool] = ..., no_publish: _Optional[bool] = ..., seed: _Optional[int] = ..., object_name: _Optional[str] = ..., max_objects: _Optional[int] = ..., include_neighbours: _Optional[bool] = ...) -> None: ...

class Detection(_message.Message):
    __slots__ = ("box", "object_class", "score", "label", "detector", "object_name")
    BOX_FIELD_NUMBER: _ClassVar[int]
    OBJECT_CLASS_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    DETECTOR_FIELD_NUMBER: _ClassVar[int]
    OBJECT_NAME_FIELD_NUMBER: _ClassVar[int]
    box: _common_pb2.Box2D
    object_class: _common_pb2.ObjectClass
    score: float
    label: str
    detector: str
    object_name: str
    def __init__(self, box: _Optional[_Union[_common_pb2.Box2D, _Mapping]] = ..., object_class: _Optional[_Union[_common_pb2.ObjectClass, str]] = ..., score: _Optional[float] = ..., label: _Optional[str] = ..., detector: _Optional[str] = ..., object_name: _Optional[str] = ...) -> None: ...

class SkippedDetection(_message.Message):
    __slots__ = ("detection", "reason")
    DETECTION_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    detection: Detection
    reason: str
    def __init__(self, detection: _Optional[_Union[Detection, _Mapping]] = ..., reason: _Optional[str] = ...) -> None: ...

class ObjectCloud(_message.Message):
    __slots__ = ("cloud_id", "detection", "cloud", "centroid", "raw_points", "joints")
    CLOUD_ID_FIELD_NUMBER: _ClassVar[int]
    DETECTION_FIELD_NUMBER: _ClassVar[int]
    CLOUD_FIELD_NUMBER: _ClassVar[int]
    CENTROID_FIELD_NUMBER: _ClassVar[int]
    RAW_POINTS_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    cloud_id: str
    detection: Detection
    cloud: _common_pb2.PointCloud
    centroid: _common_pb2.Vector3
    raw_points: int
    joints: _common_pb2.JointState
    def __init__(self, cloud_id: _Optional[str] = ..., detection: _Optional[_Union[Detection, _Mapping]] = ..., cloud: _Optional[_Union[_common_pb2.PointCloud, _Mapping]] = ..., centroid: _Optional[_Union[_common_pb2.Vector3, _Mapping]] = ..., raw_points: _Optional[int] = ..., joints: _Optional[_Union[_common_pb2.JointState, _Mapping]] = ...) -> None: ...

class CaptureResponse(_message.Message):
    __slots__ = ("header", "objects", "frame", "capture_time", "process_time", "skipped", "neighbours")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_TIME_FIELD_NUMBER: _ClassVar[int]
    PROCESS_TIME_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FIELD_NUMBER: _ClassVar[int]
    NEIGHBOURS_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    objects: _containers.RepeatedCompositeFieldContainer[ObjectCloud]
    frame: _common_pb2.RGBDFrame
    capture_time: float
    process_time: float
    skipped: _containers.RepeatedCompositeFieldContainer[SkippedDetection]
    neighbours: _containers.RepeatedCompositeFieldContainer[ObjectCloud]
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., objects: _Optional[_Iterable[_Union[ObjectCloud, _Mapping]]] = ..., frame: _Optional[_Union[_common_pb2.RGBDFrame, _Mapping]] = ..., capture_time: _Optional[float] = ..., process_time: _Optional[float] = ..., skipped: _Optional[_Iterable[_Union[SkippedDetection, _Mapping]]] = ..., neighbours: _Optional[_Iterable[_Union[ObjectCloud, _Mapping]]] = ...) -> None: ...

class GetCloudRequest(_message.Message):
    __slots__ = ("cloud_id",)
    CLOUD_ID_FIELD_NUMBER: _ClassVar[int]
    cloud_id: str
    def __init__(self, cloud_id: _Optional[str] = ...) -> None: ...
