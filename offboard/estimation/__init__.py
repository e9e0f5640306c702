"""The estimate stage of a tick: the fleet's state in the common frame, and the world.

Pure: no sockets, no MAVLink, no recording. Inputs are :class:`Observation` values that
the fleet's observe stage builds from telemetry.

The names below are loaded on first use: the tracker behind :class:`WorldEstimator`
brings filterpy and scipy.stats (most of a second), which reading a mission
(:mod:`offboard.estimation.tracker_config`) does not need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from offboard.estimation.fleet_state import FleetStateEstimator, Observation
    from offboard.estimation.world import DeclaredWorld, WorldEstimator

__all__ = ["Observation", "FleetStateEstimator", "WorldEstimator", "DeclaredWorld"]

_WHERE = {"Observation": "fleet_state", "FleetStateEstimator": "fleet_state",
          "WorldEstimator": "world", "DeclaredWorld": "world"}


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"offboard.estimation.{where}"), name)
