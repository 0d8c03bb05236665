"""Strict validation of TOML files with pydantic, shared by `robot` (the cell file) and `app`
(a run's config.toml, a sweep's manifest), so it imports nothing of ours: types as declared
(no "5" for 5), unknown keys refused with the nearest valid one, ranges; every problem in one
line that names the key, as `[section] key: what is wrong`.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, create_model

STRICT = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


def as_tuples(value: Any) -> Any:
    """TOML arrays as tuples (strict pydantic takes a tuple field only from a tuple)."""
    if isinstance(value, list):
        return tuple(as_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: as_tuples(v) for k, v in value.items()}
    return value


def _dataclass_in(kind: Any) -> type | None:
    """The dataclass a field holds: `kind` itself, or X of an optional `X | None`."""
    if dataclasses.is_dataclass(kind):
        return kind
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(inner) == 1 and dataclasses.is_dataclass(inner[0]):
            return inner[0]
    return None


def strict_model(cls: type) -> type[BaseModel]:
    """A strict pydantic model with the fields of a (frozen) dataclass, nested dataclasses
    (optional ones too) included, so a plain dataclass of learning/ or app/ can be read from
    a file strictly."""
    hints = typing.get_type_hints(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        kind = hints[f.name]
        if (inner := _dataclass_in(kind)) is not None:
            model = strict_model(inner)
            kind = model if dataclasses.is_dataclass(kind) else model | None
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
            if dataclasses.is_dataclass(default):
                default = kind.model_validate(as_tuples(_plain(default)))
        else:
            default = ...
        fields[f.name] = (kind, default)
    return create_model(f"{cls.__name__}File", __config__=STRICT, **fields)


def build(cls: type, model: BaseModel) -> Any:
    """The dataclass from a validated model (its own __post_init__ checks run here)."""
    kw = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        value = getattr(model, f.name)
        inner = _dataclass_in(hints[f.name])
        kw[f.name] = build(inner, value) if inner is not None and value is not None else value
    return cls(**kw)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return value


def _sub_model(kind: Any) -> type[BaseModel] | None:
    return kind if isinstance(kind, type) and issubclass(kind, BaseModel) else None


def _field_path(model: type[BaseModel], loc: tuple) -> tuple[list[str], Any, bool]:
    """The keys of `loc` that name fields (an index or a union member's tag below a field
    is about that field), that field's FieldInfo, and whether the last key is unknown."""
    keys: list[str] = []
    current: type[BaseModel] | None = model
    field = None
    for key in loc:
        if current is None or not isinstance(key, str):
            break
        keys.append(key)
        field = current.model_fields.get(key)
        if field is None:
            return keys, None, True
        current = _sub_model(field.annotation)
    return keys, field, False


def _expect(kind: Any, metadata: list = ()) -> str:
    """What a field of this type takes, in words."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin is typing.Annotated:
        return _expect(args[0], list(kind.__metadata__) + list(metadata))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_expect(a) for a in args if a is not type(None))
    bounds = {type(m).__name__: m for m in metadata}
    for m in metadata:  # pydantic's FieldInfo inside Annotated
        bounds.update({type(c).__name__: c for c in getattr(m, "metadata", [])})
    lo = getattr(bounds.get("Ge"), "ge", None)
    hi = getattr(bounds.get("Le"), "le", None)
    rng = (
        f" within [{lo}, {hi}]"
        if lo is not None and hi is not None
        else f" >= {lo}"
        if lo is not None
        else f" <= {hi}"
        if hi is not None
        else ""
    )
    if kind is bool:
        return "true or false"
    if kind is int:
        return "an integer" + rng
    if kind is float:
        return "a number" + rng
    if kind is str:
        return "a non-empty string" if "MinLen" in bounds else "a string"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _expect(args[0])
            return "a list of " + (
                "rows of numbers"
                if inner.startswith("a list")
                else inner.removeprefix("a ").removeprefix("an ") + "s"
            )
        return f"a list of {len(args)} " + (
            "numbers" if all(a is float for a in args) else "values"
        )
    if origin is dict or _sub_model(kind) is not None:
        return "a table"
    return getattr(kind, "__name__", str(kind))


def _where(keys: tuple, tables: set[str]) -> str:
    """`[robot] speed_mps`, `[agent.net] width`, `seed`; a table alone as `[colour]`."""
    if not keys:
        return "the file"
    if ".".join(keys) in tables:
        return f"[{'.'.join(keys)}]"
    return (f"[{'.'.join(keys[:-1])}] " if len(keys) > 1 else "") + keys[-1]


def _raw_at(raw: Any, keys: list[str]) -> Any:
    for key in keys:
        raw = raw.get(key) if isinstance(raw, dict) else None
    return raw


def _describe(model: type[BaseModel], raw: dict, error: dict, tables: set[str]) -> str:
    keys, field, unknown = _field_path(model, tuple(error["loc"]))
    where = _where(tuple(keys), tables)
    if unknown:
        parent = _field_path(model, tuple(keys[:-1]))[1]
        holder = model if parent is None else _sub_model(parent.annotation)
        valid = [] if holder is None else list(holder.model_fields)
        near = difflib.get_close_matches(keys[-1], valid, n=1, cutoff=0.6)
        table = isinstance(error.get("input"), dict)
        if table:
            where = f"[{'.'.join(keys)}]"
        shown = (
            (lambda k: f"[{'.'.join((*keys[:-1], k))}]")
            if table
            else (lambda k: _where((*keys[:-1], k), tables))
        )
        hint = (
            f" (did you mean {shown(near[0])}?)"
            if near
            else f" (valid: {', '.join(valid)})"
            if valid
            else ""
        )
        return f"{where}: unknown {'table' if table else 'key'}{hint}"
    if error["type"] == "missing" and len(keys) == len(error["loc"]):
        return f"{where} is missing"
    if field is None:
        return f"{where}: {error['msg']}"
    if error["type"] == "value_error":  # a validator's own sentence says what is wrong
        return f"{where}: {str(error['ctx']['error'])}"
    return (
        f"{where} must be {_expect(field.annotation, field.metadata)} (got {_raw_at(raw, keys)!r})"
    )


def validate(model: type[BaseModel], raw: dict, source: str) -> BaseModel:
    """`model` from a parsed TOML file, or ValueError with every problem in one line."""
    try:
        return model.model_validate(as_tuples(raw))
    except ValidationError as exc:
        tables = _tables(model)
        problems = list(dict.fromkeys(_describe(model, raw, e, tables) for e in exc.errors()))
        raise ValueError(f"{source}: " + "; ".join(problems)) from None


def _tables(model: type[BaseModel], prefix: str = "") -> set[str]:
    out = set()
    for name, field in model.model_fields.items():
        kind = field.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            out.add(prefix + name)
            out |= _tables(kind, prefix + name + ".")
    return out
