from paprl.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DecideRequest(_message.Message):
    __slots__ = ("object_id", "episode", "pre_state")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    PRE_STATE_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    episode: int
    pre_state: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, object_id: _Optional[int] = ..., episode: _Optional[int] = ..., pre_state: _Optional[_Iterable[float]] = ...) -> None: ...

class DecideResponse(_message.Message):
    __slots__ = ("action", "model_in_use", "trust_factor")
    ACTION_FIELD_NUMBER: _ClassVar[int]
    MODEL_IN_USE_FIELD_NUMBER: _ClassVar[int]
    TRUST_FACTOR_FIELD_NUMBER: _ClassVar[int]
    action: _containers.RepeatedScalarFieldContainer[float]
    model_in_use: str
    trust_factor: float
    def __init__(self, action: _Optional[_Iterable[float]] = ..., model_in_use: _Optional[str] = ..., trust_factor: _Optional[float] = ...) -> None: ...

class EndEpisodeRequest(_message.Message):
    __slots__ = ("object_id", "episode", "pre_state", "action", "post_state", "reward", "in_basket")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    PRE_STATE_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    POST_STATE_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    IN_BASKET_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    episode: int
    pre_state: _containers.RepeatedScalarFieldContainer[float]
    action: _containers.RepeatedScalarFieldContainer[float]
    post_state: _containers.RepeatedScalarFieldContainer[float]
    reward: float
    in_basket: bool
    def __init__(self, object_id: _Optional[int] = ..., episode: _Optional[int] = ..., pre_state: _Optional[_Iterable[float]] = ..., action: _Optional[_Iterable[float]] = ..., post_state: _Optional[_Iterable[float]] = ..., reward: _Optional[float] = ..., in_basket: _Optional[bool] = ...) -> None: ...

class EndEpisodeResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class DescribeRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class DescribeResponse(_message.Message):
    __slots__ = ("object_id", "class_name", "method", "attributes", "action_space", "model_in_use", "trust_factor", "model_switches", "decisions", "episodes_ended", "rejected_end_episodes", "schema", "endpoint", "class_model", "publications_pending")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    ATTRIBUTES_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    MODEL_IN_USE_FIELD_NUMBER: _ClassVar[int]
    TRUST_FACTOR_FIELD_NUMBER: _ClassVar[int]
    MODEL_SWITCHES_FIELD_NUMBER: _ClassVar[int]
    DECISIONS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_ENDED_FIELD_NUMBER: _ClassVar[int]
    REJECTED_END_EPISODES_FIELD_NUMBER: _ClassVar[int]
    SCHEMA_FIELD_NUMBER: _ClassVar[int]
    ENDPOINT_FIELD_NUMBER: _ClassVar[int]
    CLASS_MODEL_FIELD_NUMBER: _ClassVar[int]
    PUBLICATIONS_PENDING_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    class_name: str
    method: str
    attributes: _containers.RepeatedScalarFieldContainer[float]
    action_space: _containers.RepeatedCompositeFieldContainer[_common_pb2.ActionDim]
    model_in_use: str
    trust_factor: float
    model_switches: int
    decisions: int
    episodes_ended: int
    rejected_end_episodes: int
    schema: _common_pb2.Schema
    endpoint: str
    class_model: str
    publications_pending: int
    def __init__(self, object_id: _Optional[int] = ..., class_name: _Optional[str] = ..., method: _Optional[str] = ..., attributes: _Optional[_Iterable[float]] = ..., action_space: _Optional[_Iterable[_Union[_common_pb2.ActionDim, _Mapping]]] = ..., model_in_use: _Optional[str] = ..., trust_factor: _Optional[float] = ..., model_switches: _Optional[int] = ..., decisions: _Optional[int] = ..., episodes_ended: _Optional[int] = ..., rejected_end_episodes: _Optional[int] = ..., schema: _Optional[_Union[_common_pb2.Schema, _Mapping]] = ..., endpoint: _Optional[str] = ..., class_model: _Optional[str] = ..., publications_pending: _Optional[int] = ...) -> None: ...

class RemovedRequest(_message.Message):
    __slots__ = ("object_id", "reason", "environment_stopping")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_STOPPING_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    reason: str
    environment_stopping: bool
    def __init__(self, object_id: _Optional[int] = ..., reason: _Optional[str] = ..., environment_stopping: _Optional[bool] = ...) -> None: ...

class RemovedResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...
