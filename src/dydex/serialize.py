"""Config dataclasses to JSON and back: the one serialiser every run file goes through.

Out (`to_jsonable`): dataclasses become dicts of their fields, tuples lists, paths strings, numpy
scalars and arrays Python numbers and lists. In (`from_jsonable`): a dict becomes the dataclass,
guided by its type hints: lists become tuples where a field is a tuple, strings paths where it is
a path, nested dicts nested dataclasses; fields missing from the data keep their defaults, and
`__post_init__` validates the result as for any config.

    text = dumps(cfg)                                  # config.json
    cfg = from_jsonable(TrainConfig, json.loads(text))
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """`obj` with every dataclass, tuple, path and numpy value turned into JSON types."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def dumps(obj: Any) -> str:
    """JSON text of `to_jsonable(obj)`, indented."""
    return json.dumps(to_jsonable(obj), indent=2)


def write_json(path: str | Path, obj: Any) -> Path:
    """Write `dumps(obj)` to `path` atomically (a temporary file, then a rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dumps(obj))
    os.replace(tmp, path)
    return path


def _is_path(tp: Any) -> bool:
    return tp is Path or (
        typing.get_origin(tp) in (typing.Union, types.UnionType) and Path in typing.get_args(tp)
    )


def _dataclass_in(tp: Any) -> type | None:
    """The dataclass `tp` is, or the one in an optional `X | None`."""
    if dataclasses.is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        found = [a for a in typing.get_args(tp) if dataclasses.is_dataclass(a)]
        return found[0] if len(found) == 1 else None
    return None


def _value(tp: Any, value: Any, owner: str, strict: bool) -> Any:
    cls = _dataclass_in(tp)
    if cls is not None and isinstance(value, dict):
        return from_jsonable(cls, value, owner, strict)
    if typing.get_origin(tp) is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], v, owner, strict) for v in value)
        if args and len(args) == len(value):
            return tuple(_value(a, v, owner, strict) for a, v in zip(args, value, strict=True))
        return tuple(value)
    if typing.get_origin(tp) is dict and isinstance(value, Mapping):
        _, of = typing.get_args(tp)
        return {k: _value(of, v, f"{owner}[{k!r}]", strict) for k, v in value.items()}
    if _is_path(tp):
        return None if value is None else Path(value)
    return value


def from_jsonable(cls: type, data: Mapping, owner: str = "", strict: bool = True) -> Any:
    """The dataclass `cls` from its JSON form (module doc). A key that is no field of `cls` raises
    ValueError naming it (a config written by another version of dydex), or with `strict=False` is
    dropped (reading what still applies of an older run's config)."""
    owner = owner or cls.__name__
    if not isinstance(data, Mapping):
        raise ValueError(f"{owner} must be a JSON object of {cls.__name__} fields, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown and strict:
        raise ValueError(
            f"{owner}: {unknown} are not {cls.__name__} fields (allowed: {', '.join(sorted(names))})"
        )
    return cls(**{k: _value(hints[k], v, f"{owner}.{k}", strict) for k, v in data.items() if k in names})
