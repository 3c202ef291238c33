"""Response models generated from the twin's own dataclasses: one declaration per shape.

`api_model(Snapshot)` is a pydantic model of the JSON `serialize.plain` makes of a Snapshot:
tuples become arrays, nested dataclasses models of their own (generated once, by class
name), an IntEnum its lower-case names and a StrEnum its values (as `plain` writes them),
`Any` stays open. What the JSON adds or changes is said where the model is made (`extra`
fields, `types` for a field whose JSON differs, `nullable` floats: JSON has no infinity,
`plain` writes null). The OpenAPI, the schemathesis conformance check and the dashboard's
types then all follow the twin's dataclasses.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, create_model

_MADE: dict[str, type[BaseModel]] = {}


class _Shape(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _json_type(hint: Any) -> Any:
    """The type of a value's JSON, as `plain` writes it."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return api_model(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        names = [m.name.lower() if issubclass(hint, enum.IntEnum) else m.value for m in hint]
        return Literal[tuple(names)]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        item = args[0] if (len(args) == 2 and args[1] is Ellipsis) or len(set(args)) == 1 \
            else Any
        return list[_json_type(item)]  # type: ignore[misc]
    if origin is list:
        return list[_json_type(args[0])]  # type: ignore[misc]
    if origin is dict:
        return dict[args[0], _json_type(args[1])]  # type: ignore[misc,valid-type]
    if origin in (typing.Union, types.UnionType):
        translated = tuple(_json_type(a) for a in args)
        return typing.Union[translated]  # noqa: UP007 (built from a tuple)
    return hint


def api_model(cls: type, name: str | None = None, *, extra: dict[str, Any] | None = None,
              types: dict[str, Any] | None = None,
              nullable: tuple[str, ...] = ()) -> type[BaseModel]:
    """The pydantic model of `cls`'s JSON (a stdlib dataclass), named `name` (default: the
    class's); made once per name."""
    name = name or cls.__name__
    if name in _MADE:
        return _MADE[name]
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {}
    for field in dataclasses.fields(cls):
        kind = (types or {}).get(field.name, _json_type(hints[field.name]))
        if field.name in nullable:
            kind = kind | None
        fields[field.name] = (kind, ...)
    for key, kind in (extra or {}).items():
        fields[key] = (kind, ...)
    model = create_model(name, __base__=_Shape, __doc__=cls.__doc__, **fields)
    _MADE[name] = model
    return model
