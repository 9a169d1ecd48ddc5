from eyegrasp.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class MoveJRequest(_message.Message):
    __slots__ = ("q", "speed", "acceleration", "time")
    Q_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    ACCELERATION_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    speed: float
    acceleration: float
    time: float
    def __init__(self, q: _Optional[_Iterable[float]] = ..., speed: _Optional[float] = ..., acceleration: _Optional[float] = ..., time: _Optional[float] = ...) -> None: ...

class MoveLRequest(_message.Message):
    __slots__ = ("pose", "speed", "acceleration", "time")
    POSE_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    ACCELERATION_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    pose: _common_pb2.Pose
    speed: float
    acceleration: float
    time: float
    def __init__(self, pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., speed: _Optional[float] = ..., acceleration: _Optional[float] = ..., time: _Optional[float] = ...) -> None: ...

class StopRequest(_message.Message):
    __slots__ = ("deceleration",)
    DECELERATION_FIELD_NUMBER: _ClassVar[int]
    deceleration: float
    def __init__(self, deceleration: _Optional[float] = ...) -> None: ...

class GetArmStateRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class StreamArmStateRequest(_message.Message):
    __slots__ = ("rate_hz",)
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    rate_hz: float
    def __init__(self, rate_hz: _Optional[float] = ...) -> None: ...

class SetSpeedScalingRequest(_message.Message):
    __slots__ = ("scaling",)
    SCALING_FIELD_NUMBER: _ClassVar[int]
    scaling: float
    def __init__(self, scaling: _Optional[float] = ...) -> None: ...

class ClearProtectiveStopRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ArmState(_message.Message):
    __slots__ = ("header", "joints", "tcp", "robot_mode", "safety_mode", "program_running", "speed_scaling", "runtime_state", "backend")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    TCP_FIELD_NUMBER: _ClassVar[int]
    ROBOT_MODE_FIELD_NUMBER: _ClassVar[int]
    SAFETY_MODE_FIELD_NUMBER: _ClassVar[int]
    PROGRAM_RUNNING_FIELD_NUMBER: _ClassVar[int]
    SPEED_SCALING_FIELD_NUMBER: _ClassVar[int]
    RUNTIME_STATE_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    header: _common_pb2.Header
    joints: _common_pb2.JointState
    tcp: _common_pb2.Pose
    robot_mode: int
    safety_mode: int
    program_running: bool
    speed_scaling: float
    runtime_state: int
    backend: str
    def __init__(self, header: _Optional[_Union[_common_pb2.Header, _Mapping]] = ..., joints: _Optional[_Union[_common_pb2.JointState, _Mapping]] = ..., tcp: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., robot_mode: _Optional[int] = ..., safety_mode: _Optional[int] = ..., program_running: _Optional[bool] = ..., speed_scaling: _Optional[float] = ..., runtime_state: _Optional[int] = ..., backend: _Optional[str] = ...) -> None: ...

class MotionResult(_message.Message):
    __slots__ = ("state", "reached", "duration", "reason")
    STATE_FIELD_NUMBER: _ClassVar[int]
    REACHED_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    state: ArmState
    reached: bool
    duration: float
    reason: str
    def __init__(self, state: _Optional[_Union[ArmState, _Mapping]] = ..., reached: _Optional[bool] = ..., duration: _Optional[float] = ..., reason: _Optional[str] = ...) -> None: ...
