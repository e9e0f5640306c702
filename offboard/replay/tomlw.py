"""A TOML writer for the mission tables a replay changes (``tomllib`` only reads).

It writes what :func:`tomllib.loads` gives back: tables, arrays of tables, arrays,
strings, booleans, integers and floats (``inf`` and ``nan`` included). A round trip
through :func:`tomllib.loads` gives the same data (``tests/unit/test_replay_units.py``).
"""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = ["dumps"]


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(data: dict[str, Any], path: list[str], out: list[str]) -> None:
    scalars = [(k, v) for k, v in data.items()
               if not isinstance(v, dict) and not _is_table_array(v)]
    if path and (scalars or not data):
        out.append(f"[{'.'.join(_key(p) for p in path)}]")
    for k, v in scalars:
        out.append(f"{_key(k)} = {_value(v)}")
    if scalars:
        out.append("")
    for k, v in data.items():
        if isinstance(v, dict):
            _table(v, path + [k], out)
        elif _is_table_array(v):
            for item in v:
                out.append(f"[[{'.'.join(_key(p) for p in path + [k])}]]")
                for kk, vv in item.items():
                    out.append(f"{_key(kk)} = {_value(vv)}")
                out.append("")


def dumps(data: dict[str, Any]) -> str:
    """``data`` (as from :func:`tomllib.loads`) as TOML text."""
    out: list[str] = []
    _table(data, [], out)
    return "\n".join(out).rstrip() + "\n"
