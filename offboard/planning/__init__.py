"""Planners behind one interface (``base.Planner``), chosen by the mission's ``[planner]``."""

from __future__ import annotations

from offboard.mission import Mission
from offboard.planning.base import Planner

__all__ = ["make_planner"]


def make_planner(mission: Mission) -> Planner:
    """The planner the mission asks for, with its gains from ``[planner.<kind>]``."""
    kind = mission.planner.kind
    if kind == "nsb":
        from offboard.planning.nsb import NsbParams, NsbPlanner

        return NsbPlanner(NsbParams(**dict(mission.planner.params)))
    raise ValueError(f"unknown planner {kind!r}")
