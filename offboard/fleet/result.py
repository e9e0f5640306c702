"""What a flight returns: :class:`FlightResult`, with an :class:`ArmedReport` for each
vehicle left armed."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FlightResult", "ArmedReport"]


@dataclass(frozen=True)
class ArmedReport:
    """A vehicle that was still armed (or last known armed) when the service finished."""

    name: str
    lost: bool
    detail: str


@dataclass
class FlightResult:
    success: bool
    reason: str
    mission_time_s: float = math.nan
    min_separation_m: float = math.inf
    min_obstacle_clearance_m: float = math.inf
    worst_formation_error_after_settling_m: float = math.nan
    worst_formation_error_at_s: float = math.nan  # since mission start
    settled_from_s: float = math.nan  # since mission start: when the bound last came into force
    lost_vehicles: list[str] = field(default_factory=list)
    left_armed: list[ArmedReport] = field(default_factory=list)
    # the safe stop's commands that failed: "<vehicle>: <what> failed: <cause>"
    stop_errors: list[str] = field(default_factory=list)
    # what of the planner's runner was still running when the flight ended ("" nothing)
    planner_left_running: str = ""
    tick_compute_s: list[float] = field(default_factory=list)  # telemetry in -> setpoints out
    plan_compute_s: list[float] = field(default_factory=list)  # plan() alone
    # per mission tick: (poll, observe + estimate, plan + hand-over, safety, send) seconds
    tick_stages_s: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    mission_phase_s: float = math.nan  # vehicle time in the mission phase, however it ended
    fallbacks: int = 0
    first_fallback: str = ""
    # in lockstep: the planner calls longer than the budget on the machine's clock, used
    # (the budget is judged in vehicle time there); over a real link they are fallbacks
    ticks_over_budget: int = 0
    limited_ticks: int = 0
    # what the safety layer did (SafetyStats.summary()): active_share, per vehicle, ...
    safety: dict[str, Any] = field(default_factory=dict)
    truth_collisions: list[str] = field(default_factory=list)  # filled by the harness

    def fail(self, reason: str) -> None:
        """Mark the flight failed; the first reason stays first."""
        if self.success or not self.reason:
            self.reason = reason
        elif reason not in self.reason:
            self.reason = f"{self.reason}; {reason}"
        self.success = False
