"""Response models generated from the twin's own dataclasses: one declaration per shape, and
the one serializer (`as_json`): the JSON a route or a topic sends is its model's dump.

`api_model(Snapshot)` is a pydantic model of a Snapshot's JSON: tuples become arrays, nested
dataclasses models of their own (generated once, by class name), an IntEnum its lower-case
names and a StrEnum its values, `Any` stays open; a field annotated `Annotated[type,
"text"]` has the text as its description. What the JSON adds or changes is said where the
model is made (`extra` fields, `types` for a field whose JSON differs, `nullable` floats:
JSON has no infinity, the dump writes null). The OpenAPI, the schemathesis conformance check
and the dashboard's types then all follow the twin's dataclasses.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import AliasChoices, BaseModel, BeforeValidator, ConfigDict, Field, create_model

_MADE: dict[str, type[BaseModel]] = {}
#: a class's plain model (no fields added or changed), under the name it was first given:
#: what a field of that class refers to
_PLAIN: dict[type, type[BaseModel]] = {}


class _Shape(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _enum_json(value: Any) -> Any:
    """An enum member as its JSON: an IntEnum by its lower-case name, others by value."""
    if isinstance(value, enum.IntEnum):
        return value.name.lower()
    return value.value if isinstance(value, enum.Enum) else value


def _json_type(hint: Any) -> Any:
    """The type of a value's JSON."""
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _PLAIN.get(hint) or api_model(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        names = [m.name.lower() if issubclass(hint, enum.IntEnum) else m.value for m in hint]
        return Annotated[Literal[tuple(names)], BeforeValidator(_enum_json)]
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
              types: dict[str, Any] | None = None, nullable: tuple[str, ...] = (),
              deprecated: dict[str, str] | None = None) -> type[BaseModel]:
    """The pydantic model of `cls`'s JSON (a stdlib dataclass or a NamedTuple), named `name`
    (default: the class's); made once per name. `deprecated`: a JSON name kept within /api/v1
    for clients written against it -> what replaces it: a field of `cls` stays as it is, a
    name that is not one (a field renamed) is sent with its new field's value; both marked
    deprecated."""
    name = name or cls.__name__
    if name in _MADE:
        return _MADE[name]
    hints = typing.get_type_hints(cls, include_extras=True)
    fields: dict[str, Any] = {}
    names = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else \
        list(cls._fields)  # type: ignore[attr-defined]  # (a NamedTuple)
    for field in names:
        hint, about = hints[field], None
        if typing.get_origin(hint) is Annotated:
            about = next((m for m in hint.__metadata__ if isinstance(m, str)), None)
            hint = typing.get_args(hint)[0]
        kind = (types or {}).get(field) or _json_type(hint)
        if field in nullable:
            kind = kind | None
        fields[field] = (kind, Field(description=about))
    for key, kind in (extra or {}).items():
        fields[key] = (kind, ...)
    for old, new in (deprecated or {}).items():
        if old in fields:
            kind, about = fields[old][0], fields[old][1].description
            about = f"deprecated: use {new}. {about or ''}".strip()
            fields[old] = (kind, Field(description=about, deprecated=True))
        else:
            fields[old] = (fields[new][0], Field(  # read as itself from JSON, as `new` from cls
                description=f"deprecated: the same as `{new}`",
                validation_alias=AliasChoices(old, new), deprecated=True))
    model = create_model(name, __base__=_Shape, __doc__=cls.__doc__, **fields)
    _MADE[name] = model
    if not (extra or types or nullable):
        _PLAIN.setdefault(cls, model)
    return model


def _scalar(value: Any) -> Any:
    """What the dump makes of a value it has no rule for (in an `Any` field): a numpy scalar
    its number, an enum its JSON, anything else its text."""
    if isinstance(value, enum.Enum):
        return _enum_json(value)
    return value.item() if hasattr(value, "item") else str(value)


def as_json(value: Any) -> Any:
    """A twin dataclass as its JSON (None stays None): validated into its class's generated
    model from its attributes and dumped in JSON mode (enums by name, tuples as arrays,
    inf/NaN as null, numpy scalars as numbers)."""
    if value is None:
        return None
    model = _PLAIN.get(type(value)) or api_model(type(value))
    return model.model_validate(value, from_attributes=True).model_dump(mode="json",
                                                                         fallback=_scalar)
