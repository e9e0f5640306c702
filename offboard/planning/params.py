"""Typed planner parameters: a frozen dataclass per planner, read from ``[planner.<kind>]``.

A planner declares its parameters as a frozen dataclass whose fields carry types and
defaults; :func:`param` adds bounds and a one-line description. The mission's table is
checked against it field by field, with errors that name the key::

    @dataclass(frozen=True)
    class MyParams:
        horizon_steps: int = param(20, ge=1, doc="prediction horizon")
        weights: tuple[float, ...] = param((1.0, 1.0), shape=(2,), doc="cost weights")
        plan_file: Path | None = param(None, exists=True, doc="a file next to the mission")
        mode: Literal["fast", "exact"] = param("fast")

Supported field types: ``int``, ``float``, ``bool``, ``str``, ``pathlib.Path`` (relative
paths are taken from the mission file's folder), ``Literal[...]`` of strings or
numbers, ``tuple[float, ...]``, ``tuple[int, ...]``, ``tuple[str, ...]`` and
``tuple[tuple[float, ...], ...]`` (2-D arrays), each optionally ``... | None`` (a
missing key then means None). A TOML integer is accepted for a float field.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from offboard.common.config import ConfigError

__all__ = ["param", "parse_params", "describe_params", "ParamInfo"]

_META = "offboard.param"


def param(default: Any = dataclasses.MISSING, *, gt: float | None = None,
          ge: float | None = None, lt: float | None = None, le: float | None = None,
          shape: tuple[int, ...] | None = None, exists: bool = False, doc: str = "") -> Any:
    """A dataclass field with bounds (numbers and each array element) and a description.

    ``shape`` fixes an array's length (``(k,)``) or rows and columns (``(r, c)``; -1 for
    any); ``exists`` requires a path to exist.
    """
    meta = {_META: {"gt": gt, "ge": ge, "lt": lt, "le": le, "shape": shape, "exists": exists,
                    "doc": doc}}
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple for an array default; mutable defaults are shared")
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class ParamInfo:
    name: str
    type_name: str
    default: Any
    doc: str


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
        raise TypeError(f"unsupported union type {tp!r}")
    return tp, False


def _type_name(tp: Any) -> str:
    inner, optional = _strip_optional(tp)
    if typing.get_origin(inner) is Literal:
        name = " | ".join(repr(a) for a in typing.get_args(inner))
    elif typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        name = f"[{_type_name(args[0])}, ...]"
    else:
        name = getattr(inner, "__name__", str(inner))
    return f"{name} (optional)" if optional else name


def describe_params(cls: type) -> list[ParamInfo]:
    """Each field's name, type, default and description, in declaration order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_META, {})
        default = f.default if f.default is not dataclasses.MISSING else None
        out.append(ParamInfo(f.name, _type_name(hints[f.name]), default, meta.get("doc", "")))
    return out


class _Reader:
    def __init__(self, src: str, prefix: str, base_dir: Path | None) -> None:
        self.src, self.prefix, self.base_dir = src, prefix, base_dir

    def fail(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.src, f"{self.prefix}.{key}" if self.prefix else key, problem)

    def bounds(self, key: str, x: float, meta: Mapping[str, Any]) -> None:
        for op, ok, word in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                             ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
            bound = meta.get(op)
            if bound is not None and not ok(x, bound):
                raise self.fail(key, f"must be {word} {bound}, got {x}")

    def value(self, key: str, v: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
        origin = typing.get_origin(tp)
        if tp is bool:
            if not isinstance(v, bool):
                raise self.fail(key, f"expected true or false, got {v!r}")
            return v
        if tp is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.fail(key, f"expected an integer, got {v!r}")
            self.bounds(key, v, meta)
            return v
        if tp is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.fail(key, f"expected a number, got {v!r}")
            x = float(v)
            if not math.isfinite(x):
                raise self.fail(key, f"must be finite, got {x}")
            self.bounds(key, x, meta)
            return x
        if tp is str:
            if not isinstance(v, str):
                raise self.fail(key, f"expected a string, got {v!r}")
            return v
        if tp is Path:
            if not isinstance(v, str) or not v:
                raise self.fail(key, f"expected a path (a non-empty string), got {v!r}")
            p = Path(v).expanduser()
            if not p.is_absolute() and self.base_dir is not None:
                p = self.base_dir / p
            if meta.get("exists") and not p.exists():
                raise self.fail(key, f"no such file: {p}")
            return p
        if origin is Literal:
            choices = typing.get_args(tp)
            if isinstance(v, bool) or v not in choices:
                raise self.fail(key, f"must be one of {', '.join(repr(c) for c in choices)}, "
                                     f"got {v!r}")
            return v
        if origin is tuple:
            args = typing.get_args(tp)
            if len(args) != 2 or args[1] is not Ellipsis:
                raise TypeError(f"{key}: only tuple[T, ...] is supported, got {tp!r}")
            if not isinstance(v, list):
                raise self.fail(key, f"expected an array, got {v!r}")
            shape = meta.get("shape")
            if shape is not None and shape[0] >= 0 and len(v) != shape[0]:
                raise self.fail(key, f"expected {shape[0]} elements, got {len(v)}")
            elem_meta = dict(meta)
            elem_meta["shape"] = tuple(shape[1:]) if shape is not None and len(shape) > 1 else None
            out = tuple(self.value(f"{key}[{i}]", e, args[0], elem_meta) for i, e in enumerate(v))
            return out
        raise TypeError(f"{key}: unsupported parameter type {tp!r}")


def parse_params(cls: type, table: Mapping[str, Any], src: str, prefix: str,
                 base_dir: Path | None = None) -> Any:
    """An instance of the dataclass ``cls`` from a TOML table (missing keys take defaults).

    Raises :class:`ConfigError` naming ``prefix.key`` for an unknown key, a wrong type, a
    value out of bounds, a missing required key, or a ``ValueError`` of the class's own
    ``__post_init__``.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    r = _Reader(src, prefix, base_dir)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if not isinstance(table, Mapping):
        raise ConfigError(src, prefix, f"expected a table, got {type(table).__name__}")
    for key in table:
        if key not in fields:
            raise r.fail(key, f"unknown parameter (known: {', '.join(fields)})")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise r.fail(name, "missing (this parameter has no default)")
            continue
        tp, optional = _strip_optional(hints[name])
        values[name] = r.value(name, table[name], tp, f.metadata.get(_META, {}))
        del optional  # a present key always carries a value (TOML has no null)
    try:
        return cls(**values)
    except ValueError as exc:  # the class's own cross-field checks
        raise ConfigError(src, prefix, str(exc)) from exc
