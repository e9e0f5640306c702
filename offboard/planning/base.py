"""The one interface every planner implements: ``plan(t, fleet, world) -> Setpoints``.

All arrays are in the common world NED frame (metres, seconds, radians), with the
vehicle on axis 0 in fleet order. A planner may keep state between ticks (a warm
start, a virtual leader) but reads no sockets and writes no files, so it runs the
same live, in replay and in an in-process evaluation. The types it reads and returns
are in :mod:`offboard.domain`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from offboard.domain import FleetState, Setpoints, World

__all__ = ["PlannerContext", "Planner"]


@dataclass(frozen=True)
class PlannerContext:
    """What a planner is built with, besides its parameters."""

    names: tuple[str, ...]
    rate_hz: float


class Planner(Protocol):
    """A planner. ``reset`` is called once before the mission starts."""

    name: str

    def reset(self, fleet: FleetState, world: World) -> None: ...

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints: ...
