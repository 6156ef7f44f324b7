from paprl.v1 import agent_pb2 as _agent_pb2
from paprl.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Membership(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MEMBERSHIP_UNSPECIFIED: _ClassVar[Membership]
    MEMBERSHIP_ACTIVE: _ClassVar[Membership]
    MEMBERSHIP_REMOVED: _ClassVar[Membership]
    MEMBERSHIP_UNKNOWN: _ClassVar[Membership]
MEMBERSHIP_UNSPECIFIED: Membership
MEMBERSHIP_ACTIVE: Membership
MEMBERSHIP_REMOVED: Membership
MEMBERSHIP_UNKNOWN: Membership

class AttachRequest(_message.Message):
    __slots__ = ("join", "decision")
    JOIN_FIELD_NUMBER: _ClassVar[int]
    DECISION_FIELD_NUMBER: _ClassVar[int]
    join: JoinRequest
    decision: AttachDecision
    def __init__(self, join: _Optional[_Union[JoinRequest, _Mapping]] = ..., decision: _Optional[_Union[AttachDecision, _Mapping]] = ...) -> None: ...

class AttachDecision(_message.Message):
    __slots__ = ("episode", "response")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    RESPONSE_FIELD_NUMBER: _ClassVar[int]
    episode: int
    response: _agent_pb2.DecideResponse
    def __init__(self, episode: _Optional[int] = ..., response: _Optional[_Union[_agent_pb2.DecideResponse, _Mapping]] = ...) -> None: ...

class AttachEvent(_message.Message):
    __slots__ = ("joined", "decide", "end_episode", "removed")
    JOINED_FIELD_NUMBER: _ClassVar[int]
    DECIDE_FIELD_NUMBER: _ClassVar[int]
    END_EPISODE_FIELD_NUMBER: _ClassVar[int]
    REMOVED_FIELD_NUMBER: _ClassVar[int]
    joined: JoinResponse
    decide: _agent_pb2.DecideRequest
    end_episode: _agent_pb2.EndEpisodeRequest
    removed: _agent_pb2.RemovedRequest
    def __init__(self, joined: _Optional[_Union[JoinResponse, _Mapping]] = ..., decide: _Optional[_Union[_agent_pb2.DecideRequest, _Mapping]] = ..., end_episode: _Optional[_Union[_agent_pb2.EndEpisodeRequest, _Mapping]] = ..., removed: _Optional[_Union[_agent_pb2.RemovedRequest, _Mapping]] = ...) -> None: ...

class JoinRequest(_message.Message):
    __slots__ = ("class_name", "position", "endpoint", "schema", "method", "object_secret")
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ENDPOINT_FIELD_NUMBER: _ClassVar[int]
    SCHEMA_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    OBJECT_SECRET_FIELD_NUMBER: _ClassVar[int]
    class_name: str
    position: _common_pb2.Vec2
    endpoint: str
    schema: _common_pb2.Schema
    method: str
    object_secret: str
    def __init__(self, class_name: _Optional[str] = ..., position: _Optional[_Union[_common_pb2.Vec2, _Mapping]] = ..., endpoint: _Optional[str] = ..., schema: _Optional[_Union[_common_pb2.Schema, _Mapping]] = ..., method: _Optional[str] = ..., object_secret: _Optional[str] = ...) -> None: ...

class JoinResponse(_message.Message):
    __slots__ = ("object_id", "slot", "position", "effective_from_episode", "action_space", "default_action", "object_secret", "lease_ms", "env_instance")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    SLOT_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    EFFECTIVE_FROM_EPISODE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_ACTION_FIELD_NUMBER: _ClassVar[int]
    OBJECT_SECRET_FIELD_NUMBER: _ClassVar[int]
    LEASE_MS_FIELD_NUMBER: _ClassVar[int]
    ENV_INSTANCE_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    slot: int
    position: _common_pb2.Vec2
    effective_from_episode: int
    action_space: _containers.RepeatedCompositeFieldContainer[_common_pb2.ActionDim]
    default_action: _containers.RepeatedScalarFieldContainer[float]
    object_secret: str
    lease_ms: int
    env_instance: str
    def __init__(self, object_id: _Optional[int] = ..., slot: _Optional[int] = ..., position: _Optional[_Union[_common_pb2.Vec2, _Mapping]] = ..., effective_from_episode: _Optional[int] = ..., action_space: _Optional[_Iterable[_Union[_common_pb2.ActionDim, _Mapping]]] = ..., default_action: _Optional[_Iterable[float]] = ..., object_secret: _Optional[str] = ..., lease_ms: _Optional[int] = ..., env_instance: _Optional[str] = ...) -> None: ...

class LeaveRequest(_message.Message):
    __slots__ = ("object_id",)
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    def __init__(self, object_id: _Optional[int] = ...) -> None: ...

class LeaveResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class HeartbeatRequest(_message.Message):
    __slots__ = ("object_id", "env_instance")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_INSTANCE_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    env_instance: str
    def __init__(self, object_id: _Optional[int] = ..., env_instance: _Optional[str] = ...) -> None: ...

class HeartbeatResponse(_message.Message):
    __slots__ = ("membership", "reason", "lease_ms", "env_instance")
    MEMBERSHIP_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    LEASE_MS_FIELD_NUMBER: _ClassVar[int]
    ENV_INSTANCE_FIELD_NUMBER: _ClassVar[int]
    membership: Membership
    reason: str
    lease_ms: int
    env_instance: str
    def __init__(self, membership: _Optional[_Union[Membership, str]] = ..., reason: _Optional[str] = ..., lease_ms: _Optional[int] = ..., env_instance: _Optional[str] = ...) -> None: ...

class ListObjectsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ObjectInfo(_message.Message):
    __slots__ = ("object_id", "class_name", "slot", "position", "endpoint", "method", "state", "decisions", "failures", "consecutive_failures", "model_in_use", "trust_factor")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    SLOT_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ENDPOINT_FIELD_NUMBER: _ClassVar[int]
    METHOD_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    DECISIONS_FIELD_NUMBER: _ClassVar[int]
    FAILURES_FIELD_NUMBER: _ClassVar[int]
    CONSECUTIVE_FAILURES_FIELD_NUMBER: _ClassVar[int]
    MODEL_IN_USE_FIELD_NUMBER: _ClassVar[int]
    TRUST_FACTOR_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    class_name: str
    slot: int
    position: _common_pb2.Vec2
    endpoint: str
    method: str
    state: str
    decisions: int
    failures: int
    consecutive_failures: int
    model_in_use: str
    trust_factor: float
    def __init__(self, object_id: _Optional[int] = ..., class_name: _Optional[str] = ..., slot: _Optional[int] = ..., position: _Optional[_Union[_common_pb2.Vec2, _Mapping]] = ..., endpoint: _Optional[str] = ..., method: _Optional[str] = ..., state: _Optional[str] = ..., decisions: _Optional[int] = ..., failures: _Optional[int] = ..., consecutive_failures: _Optional[int] = ..., model_in_use: _Optional[str] = ..., trust_factor: _Optional[float] = ...) -> None: ...

class ListObjectsResponse(_message.Message):
    __slots__ = ("objects",)
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    objects: _containers.RepeatedCompositeFieldContainer[ObjectInfo]
    def __init__(self, objects: _Optional[_Iterable[_Union[ObjectInfo, _Mapping]]] = ...) -> None: ...

class GetSceneRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class SlotInfo(_message.Message):
    __slots__ = ("slot", "class_name", "position", "size", "default_action", "object_id")
    SLOT_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_ACTION_FIELD_NUMBER: _ClassVar[int]
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    slot: int
    class_name: str
    position: _common_pb2.Vec2
    size: float
    default_action: _containers.RepeatedScalarFieldContainer[float]
    object_id: int
    def __init__(self, slot: _Optional[int] = ..., class_name: _Optional[str] = ..., position: _Optional[_Union[_common_pb2.Vec2, _Mapping]] = ..., size: _Optional[float] = ..., default_action: _Optional[_Iterable[float]] = ..., object_id: _Optional[int] = ...) -> None: ...

class GetSceneResponse(_message.Message):
    __slots__ = ("name", "width", "height", "basket_x0", "basket_x1", "basket_y0", "basket_y1", "slots", "scene_toml", "seed", "next_episode", "schema")
    NAME_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    BASKET_X0_FIELD_NUMBER: _ClassVar[int]
    BASKET_X1_FIELD_NUMBER: _ClassVar[int]
    BASKET_Y0_FIELD_NUMBER: _ClassVar[int]
    BASKET_Y1_FIELD_NUMBER: _ClassVar[int]
    SLOTS_FIELD_NUMBER: _ClassVar[int]
    SCENE_TOML_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    NEXT_EPISODE_FIELD_NUMBER: _ClassVar[int]
    SCHEMA_FIELD_NUMBER: _ClassVar[int]
    name: str
    width: float
    height: float
    basket_x0: float
    basket_x1: float
    basket_y0: float
    basket_y1: float
    slots: _containers.RepeatedCompositeFieldContainer[SlotInfo]
    scene_toml: str
    seed: int
    next_episode: int
    schema: _common_pb2.Schema
    def __init__(self, name: _Optional[str] = ..., width: _Optional[float] = ..., height: _Optional[float] = ..., basket_x0: _Optional[float] = ..., basket_x1: _Optional[float] = ..., basket_y0: _Optional[float] = ..., basket_y1: _Optional[float] = ..., slots: _Optional[_Iterable[_Union[SlotInfo, _Mapping]]] = ..., scene_toml: _Optional[str] = ..., seed: _Optional[int] = ..., next_episode: _Optional[int] = ..., schema: _Optional[_Union[_common_pb2.Schema, _Mapping]] = ...) -> None: ...

class RunEpisodesRequest(_message.Message):
    __slots__ = ("episodes",)
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    episodes: int
    def __init__(self, episodes: _Optional[int] = ...) -> None: ...

class ObjectOutcome(_message.Message):
    __slots__ = ("object_id", "class_name", "triggered", "acted", "action", "failed", "failure", "model_in_use", "trust_factor", "pre_state", "post_state")
    OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    TRIGGERED_FIELD_NUMBER: _ClassVar[int]
    ACTED_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    FAILED_FIELD_NUMBER: _ClassVar[int]
    FAILURE_FIELD_NUMBER: _ClassVar[int]
    MODEL_IN_USE_FIELD_NUMBER: _ClassVar[int]
    TRUST_FACTOR_FIELD_NUMBER: _ClassVar[int]
    PRE_STATE_FIELD_NUMBER: _ClassVar[int]
    POST_STATE_FIELD_NUMBER: _ClassVar[int]
    object_id: int
    class_name: str
    triggered: bool
    acted: bool
    action: _containers.RepeatedScalarFieldContainer[float]
    failed: bool
    failure: str
    model_in_use: str
    trust_factor: float
    pre_state: _containers.RepeatedScalarFieldContainer[float]
    post_state: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, object_id: _Optional[int] = ..., class_name: _Optional[str] = ..., triggered: _Optional[bool] = ..., acted: _Optional[bool] = ..., action: _Optional[_Iterable[float]] = ..., failed: _Optional[bool] = ..., failure: _Optional[str] = ..., model_in_use: _Optional[str] = ..., trust_factor: _Optional[float] = ..., pre_state: _Optional[_Iterable[float]] = ..., post_state: _Optional[_Iterable[float]] = ...) -> None: ...

class EpisodeResult(_message.Message):
    __slots__ = ("episode", "seed", "reward", "in_basket", "outcome", "steps", "min_distance", "objects", "removed")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    IN_BASKET_FIELD_NUMBER: _ClassVar[int]
    OUTCOME_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    MIN_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    REMOVED_FIELD_NUMBER: _ClassVar[int]
    episode: int
    seed: int
    reward: float
    in_basket: bool
    outcome: str
    steps: int
    min_distance: float
    objects: _containers.RepeatedCompositeFieldContainer[ObjectOutcome]
    removed: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, episode: _Optional[int] = ..., seed: _Optional[int] = ..., reward: _Optional[float] = ..., in_basket: _Optional[bool] = ..., outcome: _Optional[str] = ..., steps: _Optional[int] = ..., min_distance: _Optional[float] = ..., objects: _Optional[_Iterable[_Union[ObjectOutcome, _Mapping]]] = ..., removed: _Optional[_Iterable[int]] = ...) -> None: ...

class WatchEpisodesRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class WatchEpisodesResponse(_message.Message):
    __slots__ = ("result", "dropped")
    RESULT_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    result: EpisodeResult
    dropped: int
    def __init__(self, result: _Optional[_Union[EpisodeResult, _Mapping]] = ..., dropped: _Optional[int] = ...) -> None: ...
