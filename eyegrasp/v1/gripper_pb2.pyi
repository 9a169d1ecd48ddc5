from eyegrasp.v1 import common_pb2 as _common_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class OpenRequest(_message.Message):
    __slots__ = ("speed",)
    SPEED_FIELD_NUMBER: _ClassVar[int]
    speed: float
    def __init__(self, speed: _Optional[float] = ...) -> None: ...

class CloseRequest(_message.Message):
    __slots__ = ("force", "speed")
    FORCE_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    force: float
    speed: float
    def __init__(self, force: _Optional[float] = ..., speed: _Optional[float] = ...) -> None: ...

class MoveToRequest(_message.Message):
    __slots__ = ("position", "speed", "force")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    FORCE_FIELD_NUMBER: _ClassVar[int]
    position: float
    speed: float
    force: float
    def __init__(self, position: _Optional[float] = ..., speed: _Optional[float] = ..., force: _Optional[float] = ...) -> None: ...

class GetGripperStateRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class StreamGripperStateRequest(_message.Message):
    __slots__ = ("rate_hz",)
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    rate_hz: float
    def __init__(self, rate_hz: _Optional[float] = ...) -> None: ...

class GripperState(_message.Message):
    __slots__ = ("header", "kind", "model", "position", "aperture", "moving", "holding", "current", "fault", "backend")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    APERTURE_FIELD_NUMBER: _ClassVar[int]
    MOVING_FIELD_NUMBER: _ClassVar[int]
    HOLDING_FIELD_NUMBER: _ClassVar[int]
    CURRENT_FIELD_NUMBER: _ClassVar[int]
    FAULT_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    kind: _common_pb2.GripperKind
    model: str
    position: float
    aperture: float
    moving: bool
    holding: bool
    current: float
    fault: str
    backend: str
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., kind: _Optional[_Union[_common_pb2.GripperKind, str]] = ..., model: _Optional[str] = ..., position: _Optional[float] = ..., aperture: _Optional[float] = ..., moving: _Optional[bool] = ..., holding: _Optional[bool] = ..., current: _Optional[float] = ..., fault: _Optional[str] = ..., backend: _Optional[str] = ...) -> None: ...
