"""Typed JSON: frozen dataclasses read from parsed JSON (or TOML) objects, every key and type checked.

:func:`parse` builds an instance of a dataclass from a ``dict``: unknown keys are refused (with
the nearest known one suggested), required keys must be there, and each value must have its
field's type (``int``, ``float``, ``str``, ``bool``, nested dataclasses, ``tuple[X, ...]``,
``tuple[X, Y]``, unions such as ``X | None``). A float field takes a JSON integer as it is, so
that :func:`to_json` writes the value back as it was read. Errors are of the class the caller
gives and name the key's path (``where``), e.g. ``lite8k.json: rcnn.sa[2].npoint: expected int,
got "8"``.

:func:`to_json` is the inverse: the JSON value of an instance, with its keys in the order of the
object it was parsed from (fields the object lacked follow in declaration order). A field whose
metadata is :data:`OMIT_DEFAULT` is left out while it has its default and the object lacked it,
so an optional key that a file never had does not appear in what is written from it.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import types
import typing
from typing import Any

# field(metadata=OMIT_DEFAULT): to_json leaves the field out while it has its default (unless the
# parsed object had the key)
OMIT_DEFAULT = types.MappingProxyType({"omit_default": True})

_KEYS = "_json_keys"  # the instance attribute that keeps the parsed object's key order


class SchemaError(ValueError):
    """A JSON value that does not fit its dataclass (the message names the key)."""


def join(where: str, key: str) -> str:
    """``where`` + ``.key`` (``where`` ending in a space, e.g. ``"FILE: "``: + ``key``)."""
    if not where or where.endswith(" "):
        return f"{where}{key}"
    return f"{where}.{key}"


def _name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_name(a) for a in typing.get_args(tp))
    if origin is tuple or dataclasses.is_dataclass(tp):
        return "a list" if origin is tuple else "an object"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def convert(tp: Any, value: Any, where: str, error: type[Exception] = SchemaError, partial: bool = False) -> Any:
    """``value`` as type ``tp``; ``partial``: nested objects may lack required keys (lists not)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        alts = [a for a in args if a is not type(None)]
        if len(alts) == 1:
            return convert(alts[0], value, where, error, partial)
        for a in alts:  # the first alternative that fits
            try:
                return convert(a, value, where, error, partial)
            except error:
                continue
        raise error(f"{where}: expected {_name(tp)}, got {json.dumps(value)}")
    if dataclasses.is_dataclass(tp):
        return parse(tp, value, where, error, partial)  # type: ignore[arg-type]
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise error(f"{where}: expected a list, got {json.dumps(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, f"{where}[{i}]", error) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(f"{where}: expected {len(args)} values, got {json.dumps(value)}")
        return tuple(convert(a, v, f"{where}[{i}]", error) for i, (a, v) in enumerate(zip(args, value)))
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return value  # an integer stays one, so that to_json writes it back unchanged
    if tp in (int, str, bool) and isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
        return value
    raise error(f"{where}: expected {_name(tp)}, got {json.dumps(value)}")


def field_names(cls: type, exclude: tuple[str, ...] = ()) -> list[str]:
    """The keys a JSON object of ``cls`` may have."""
    return [f.name for f in dataclasses.fields(cls) if f.init and f.name not in exclude]


def parse(cls: type, data: Any, where: str, error: type[Exception] = SchemaError, partial: bool = False,
          exclude: tuple[str, ...] = ()) -> Any:
    """An instance of dataclass ``cls`` from the JSON object ``data``; unknown or missing keys and
    mistyped values are ``error``s naming the key. ``partial``: only the keys present are checked
    (missing ones are no error) and the converted values come back as a ``dict``. ``exclude``:
    fields that are no key of the object (set by the caller)."""
    names = field_names(cls, exclude)
    if not isinstance(data, dict):
        raise error(f"{where}: expected an object with keys {', '.join(names)}, got {json.dumps(data)}")
    unknown = [k for k in data if k not in names]
    if unknown:
        k = unknown[0]
        near = difflib.get_close_matches(str(k), names, 1)
        raise error(f"{where.rstrip(': ') or 'top level'}: unknown key {k!r}" + (f" (did you mean {near[0]!r}?)" if near else "")
                    + f"; known keys: {', '.join(names)}")
    hints = typing.get_type_hints(cls)
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in names:
            continue
        if f.name in data:
            kw[f.name] = convert(hints[f.name], data[f.name], join(where, f.name), error, partial)
        elif not partial and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise error(f"{where.rstrip(': ') or 'top level'}: missing key {f.name!r}")
    if partial:
        return kw
    obj = cls(**kw)
    object.__setattr__(obj, _KEYS, tuple(data))
    return obj


def to_json(obj: Any) -> Any:
    """The JSON value of a dataclass instance (nested, tuples as lists), keys in the parsed
    object's order, :data:`OMIT_DEFAULT` fields left out while default and not in that object."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        src: tuple[str, ...] = getattr(obj, _KEYS, ())
        fields = {f.name: f for f in dataclasses.fields(obj) if f.init}
        order = [k for k in src if k in fields] + [k for k in fields if k not in src]
        out = {}
        for k in order:
            f, v = fields[k], getattr(obj, k)
            if f.metadata.get("omit_default") and k not in src and v == f.default:
                continue
            out[k] = to_json(v)
        return out
    if isinstance(obj, (tuple, list)):
        return [to_json(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_json(v) for k, v in obj.items()}
    return obj
