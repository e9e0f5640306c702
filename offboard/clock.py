"""Wall clocks, injected: the service reads time only through a :class:`WallClock`.

Vehicle time comes from the vehicles' own telemetry (see ``offboard.fleet.clock``); what
is measured here is the time of the machine the service runs on: command retries, link
liveness, log timestamps and tick latency. :class:`SystemClock` is the real one. The
lockstep harness passes a clock whose ``wait`` steps the simulation, so the same code
runs as fast as the CPU allows, deterministically; tests pass a fake that only moves
when asked.
"""

from __future__ import annotations

import select
import time
from collections.abc import Sequence
from typing import Protocol

__all__ = ["WallClock", "SystemClock"]


class WallClock(Protocol):
    #: True when time passes by itself; False for a clock that moves only in ``wait``
    #: (lockstep, tests), where waiting for something costs no vehicle time
    real_time: bool

    def monotonic_s(self) -> float:
        """Seconds on a monotonic clock: timeouts, retries, link liveness."""
        ...

    def time_ns(self) -> int:
        """Nanoseconds since the Unix epoch: the log's ``log_time``."""
        ...

    def perf_s(self) -> float:
        """A high-resolution clock for latency figures only (never for decisions)."""
        ...

    def wait(self, timeout_s: float, fds: Sequence[int]) -> Sequence[int] | None:
        """Return when one of ``fds`` is readable or after ``timeout_s``: the readable
        ones, or None when the clock cannot tell (then every source is read)."""
        ...


class SystemClock:
    """The machine's clocks; ``wait`` is ``select`` on the links' sockets."""

    real_time = True

    def monotonic_s(self) -> float:
        return time.monotonic()

    def time_ns(self) -> int:
        return time.time_ns()

    def perf_s(self) -> float:
        return time.perf_counter()

    def wait(self, timeout_s: float, fds: Sequence[int]) -> Sequence[int] | None:
        if fds:
            readable, _, _ = select.select(list(fds), [], [], max(timeout_s, 0.0))
            return readable
        time.sleep(max(timeout_s, 0.0))
        return None
