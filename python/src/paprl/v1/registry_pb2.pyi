from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ModelInfo(_message.Message):
    __slots__ = ("class_name", "kind", "version", "metadata_json", "created_unix_ms", "producer_object_id", "trust_factor", "loss", "size_bytes")
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    METADATA_JSON_FIELD_NUMBER: _ClassVar[int]
    CREATED_UNIX_MS_FIELD_NUMBER: _ClassVar[int]
    PRODUCER_OBJECT_ID_FIELD_NUMBER: _ClassVar[int]
    TRUST_FACTOR_FIELD_NUMBER: _ClassVar[int]
    LOSS_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    class_name: str
    kind: str
    version: int
    metadata_json: str
    created_unix_ms: int
    producer_object_id: int
    trust_factor: float
    loss: float
    size_bytes: int
    def __init__(self, class_name: _Optional[str] = ..., kind: _Optional[str] = ..., version: _Optional[int] = ..., metadata_json: _Optional[str] = ..., created_unix_ms: _Optional[int] = ..., producer_object_id: _Optional[int] = ..., trust_factor: _Optional[float] = ..., loss: _Optional[float] = ..., size_bytes: _Optional[int] = ...) -> None: ...

class ListClassesRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ClassSummary(_message.Message):
    __slots__ = ("class_name", "latest")
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    LATEST_FIELD_NUMBER: _ClassVar[int]
    class_name: str
    latest: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, class_name: _Optional[str] = ..., latest: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...

class ListClassesResponse(_message.Message):
    __slots__ = ("classes",)
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    classes: _containers.RepeatedCompositeFieldContainer[ClassSummary]
    def __init__(self, classes: _Optional[_Iterable[_Union[ClassSummary, _Mapping]]] = ...) -> None: ...

class GetModelRequest(_message.Message):
    __slots__ = ("class_name", "kind", "version")
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    class_name: str
    kind: str
    version: int
    def __init__(self, class_name: _Optional[str] = ..., kind: _Optional[str] = ..., version: _Optional[int] = ...) -> None: ...

class GetModelResponse(_message.Message):
    __slots__ = ("info", "weights")
    INFO_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    info: ModelInfo
    weights: bytes
    def __init__(self, info: _Optional[_Union[ModelInfo, _Mapping]] = ..., weights: _Optional[bytes] = ...) -> None: ...

class PutModelRequest(_message.Message):
    __slots__ = ("info", "weights")
    INFO_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    info: ModelInfo
    weights: bytes
    def __init__(self, info: _Optional[_Union[ModelInfo, _Mapping]] = ..., weights: _Optional[bytes] = ...) -> None: ...

class PutModelResponse(_message.Message):
    __slots__ = ("info",)
    INFO_FIELD_NUMBER: _ClassVar[int]
    info: ModelInfo
    def __init__(self, info: _Optional[_Union[ModelInfo, _Mapping]] = ...) -> None: ...

class WatchModelsRequest(_message.Message):
    __slots__ = ("class_name",)
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    class_name: str
    def __init__(self, class_name: _Optional[str] = ...) -> None: ...
