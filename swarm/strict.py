"""The base of every settings model: unknown keys and non-finite numbers are errors, so is a
true/false where a number is meant, a validated model does not change afterwards, and the
docstring under each field is its description (in the mission file's JSON Schema and reference
page, ``swarm.mission.reference``)."""

from __future__ import annotations

import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

_NUMBER_TYPES = (int, float)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_boolean_for_a_number(cls, value: Any, info: ValidationInfo) -> Any:
        """pydantic takes YAML's ``true`` for 1 where a number is expected (``duration_s: true``
        would fly for 1 s): a typing slip that must not change what a mission does."""
        field = cls.model_fields.get(info.field_name or "")
        if field is not None and _boolean_for_a_number(value, field.annotation):
            raise ValueError("a number is expected here, got a boolean (true/false)")
        return value


def _boolean_for_a_number(value: Any, annotation: Any) -> bool:
    """Whether ``value``, or an item of it, is a bool where ``annotation`` wants a number and no
    bool."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _boolean_for_a_number(value, typing.get_args(annotation)[0])
    if isinstance(value, bool):
        return _takes_a_number(annotation) and not _takes_a_boolean(annotation)
    if origin in (typing.Union, types.UnionType):
        fitting = [member for member in typing.get_args(annotation) if _fits_container(value, member)]
        return bool(fitting) and all(_boolean_for_a_number(value, member) for member in fitting)
    if isinstance(value, Mapping) and _fits_container(value, annotation):
        arguments = typing.get_args(annotation)
        item = arguments[1] if len(arguments) == 2 else Any
        return any(_boolean_for_a_number(v, item) for v in value.values())
    if isinstance(value, (list, tuple)) and _fits_container(value, annotation):
        arguments = typing.get_args(annotation)
        if origin is tuple and arguments and arguments[-1] is not Ellipsis:
            return any(_boolean_for_a_number(v, a) for v, a in zip(value, arguments, strict=False))
        item = arguments[0] if arguments else Any
        return any(_boolean_for_a_number(v, item) for v in value)
    return False


def _fits_container(value: Any, annotation: Any) -> bool:
    """Whether ``annotation`` is a container type of the kind of ``value`` (a mapping, a sequence)."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    origin = typing.get_origin(annotation)
    if origin is None:
        return False
    if isinstance(value, Mapping):
        return isinstance(origin, type) and issubclass(origin, Mapping)
    if isinstance(value, (list, tuple)):
        return isinstance(origin, type) and issubclass(origin, (Sequence, set, frozenset))
    return False


def _flattened(annotation: Any) -> list[Any]:
    """The members of a union (and ``Annotated``'s type), flattened; else ``[annotation]``."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _flattened(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return [leaf for member in typing.get_args(annotation) for leaf in _flattened(member)]
    return [annotation]


def _takes_a_number(annotation: Any) -> bool:
    return any(member in _NUMBER_TYPES for member in _flattened(annotation))


def _takes_a_boolean(annotation: Any) -> bool:
    for member in _flattened(annotation):
        if member is bool or member is Any or member is object:
            return True
        literal = typing.get_origin(member) is typing.Literal
        if literal and any(isinstance(v, bool) for v in typing.get_args(member)):
            return True
    return False
