"""Reading configuration files: one error type, and typed table access that names the key.

Shared by the planner service and the simulator, which read the same mission file.
Pure: no I/O beyond what the caller hands in.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ConfigError", "TableReader"]


class ConfigError(ValueError):
    """A configuration file is malformed. The message names the file, the key and the fault."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}")


class TableReader:
    """Typed access to a TOML table with error messages that name the dotted key."""

    def __init__(self, src: str, data: dict[str, Any], prefix: str) -> None:
        self.src, self.data, self.prefix = src, data, prefix

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str, problem: str) -> ConfigError:
        return ConfigError(self.src, self.key(k), problem)

    def only(self, allowed: set[str] | frozenset[str]) -> None:
        for k in self.data:
            if k not in allowed:
                raise self.fail(k, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def table(self, k: str) -> "TableReader":
        v = self.data.get(k, {})
        if not isinstance(v, dict):
            raise self.fail(k, f"expected a table, got {type(v).__name__}")
        return TableReader(self.src, v, self.key(k))

    def number(
        self, k: str, default: float | None = None, *, lo: float | None = None,
        hi: float | None = None, lo_open: bool = False,
    ) -> float:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(k, f"expected a number, got {v!r}")
        x = float(v)
        if not math.isfinite(x) and not (hi is None and x == math.inf):
            raise self.fail(k, f"must be finite, got {x}")
        if lo is not None and (x < lo or (lo_open and x == lo)):
            raise self.fail(k, f"must be {'>' if lo_open else '>='} {lo}, got {x}")
        if hi is not None and x > hi:
            raise self.fail(k, f"must be <= {hi}, got {x}")
        return x

    def integer(self, k: str, default: int | None = None, *, lo: int | None = None,
                hi: int | None = None) -> int:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(k, f"expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.fail(k, f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.fail(k, f"must be <= {hi}, got {v}")
        return v

    def boolean(self, k: str, default: bool) -> bool:
        v = self.data.get(k, default)
        if not isinstance(v, bool):
            raise self.fail(k, f"expected true or false, got {v!r}")
        return v

    def string(self, k: str, default: str | None = None) -> str:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if not isinstance(v, str) or not v:
            raise self.fail(k, f"expected a non-empty string, got {v!r}")
        return v

    def vector(self, k: str, n: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        return self._vector(k, self.data[k], n)

    def _vector(self, k: str, v: Any, n: int) -> tuple[float, ...]:
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(k, f"expected a list of {n} numbers, got {v!r}")
        out = []
        for i, e in enumerate(v):
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e):
                raise self.fail(f"{k}[{i}]", f"expected a finite number, got {e!r}")
            out.append(float(e))
        return tuple(out)

    def points(self, k: str, n: int = 3, *, min_len: int = 1) -> tuple[tuple[float, ...], ...]:
        """A list of ``n``-vectors, e.g. waypoints ``[[n, e, d], ...]``."""
        v = self.data.get(k)
        if not isinstance(v, list) or len(v) < min_len:
            raise self.fail(k, f"expected a list of at least {min_len} point(s) of {n} numbers, "
                               f"got {v!r}")
        return tuple(self._vector(f"{k}[{i}]", p, n) for i, p in enumerate(v))

    def numbers(self, k: str, count: int, *, lo: float | None = None) -> tuple[float, ...]:
        """A list of exactly ``count`` finite numbers, each at least ``lo``."""
        v = self.data.get(k)
        if not isinstance(v, list) or len(v) != count:
            raise self.fail(k, f"expected a list of {count} numbers, got {v!r}")
        out = self._vector(k, v, count)
        for i, x in enumerate(out):
            if lo is not None and x < lo:
                raise self.fail(f"{k}[{i}]", f"must be >= {lo}, got {x}")
        return out

    def array_of_tables(self, k: str) -> list["TableReader"]:
        v = self.data.get(k, [])
        if not isinstance(v, list):
            raise self.fail(k, "expected an array of tables ([[...]])")
        out = []
        for i, e in enumerate(v):
            if not isinstance(e, dict):
                raise self.fail(f"{k}[{i}]", "expected a table")
            out.append(TableReader(self.src, e, f"{self.key(k)}[{i}]"))
        return out
