"""What the live view shows: a snapshot of the fleet, made a few times a second in every phase."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["VehicleView", "FleetSnapshot"]


@dataclass(frozen=True)
class VehicleView:
    name: str
    mode: str
    armed: bool
    pos_ned_m: tuple[float, float, float]  # NaN until the common frame is known
    dist_to_goal_m: float
    lost: bool
    # "on ground", "taking off", "in air", "landing"; "(derived)" when the vehicle sends no
    # EXTENDED_SYS_STATE and it comes from the armed state, height and vertical speed
    landed_state: str = "?"
    status_text: str = ""  # the vehicle's last STATUSTEXT


@dataclass(frozen=True)
class FleetSnapshot:
    phase: str
    t_s: float  # vehicle time since mission start (negative before it), NaN before any telemetry
    vehicles: tuple[VehicleView, ...]
    min_separation_m: float
    min_obstacle_clearance_m: float
    formation_error_m: float
    outcome: str = ""  # set on the last snapshot: "SUCCESS: ..." or "FAILED: ..."
    fallbacks: int = 0

    @property
    def t_known(self) -> bool:
        return not math.isnan(self.t_s)
