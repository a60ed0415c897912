from . import annotation_pb2 as _annotation_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class DescribeRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class DescribeResponse(_message.Message):
    __slots__ = ("observation_space", "action_space", "description")
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    observation_space: _annotation_pb2.Space
    action_space: _annotation_pb2.Space
    description: str
    def __init__(self, observation_space: _Optional[_Union[_annotation_pb2.Space, _Mapping]] = ..., action_space: _Optional[_Union[_annotation_pb2.Space, _Mapping]] = ..., description: _Optional[str] = ...) -> None: ...

class ActRequest(_message.Message):
    __slots__ = ("states",)
    STATES_FIELD_NUMBER: _ClassVar[int]
    states: _containers.RepeatedCompositeFieldContainer[_annotation_pb2.State]
    def __init__(self, states: _Optional[_Iterable[_Union[_annotation_pb2.State, _Mapping]]] = ...) -> None: ...

class ActResponse(_message.Message):
    __slots__ = ("actions",)
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    actions: _containers.RepeatedCompositeFieldContainer[_annotation_pb2.Action]
    def __init__(self, actions: _Optional[_Iterable[_Union[_annotation_pb2.Action, _Mapping]]] = ...) -> None: ...
