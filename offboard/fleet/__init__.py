"""The fleet: sequencing, the tick pipeline, the guard, the metrics and the live view's data.

:mod:`offboard.fleet.core` composes the loop (:mod:`~offboard.fleet.loop`), the sequence
(:mod:`~offboard.fleet.sequencer`) and the safe stop (:mod:`~offboard.fleet.safe_stop`).
"""

from offboard.fleet.core import (
    ArmedReport,
    Fleet,
    FleetError,
    FlightResult,
    StopRequested,
    TakeoverRefused,
    TickInputs,
    mission_world,
)
from offboard.fleet.view import FleetSnapshot, VehicleView
from offboard.safety.runner import PlannerFault

__all__ = ["Fleet", "FlightResult", "ArmedReport", "FleetError", "StopRequested",
           "TakeoverRefused", "PlannerFault", "TickInputs", "FleetSnapshot", "VehicleView",
           "mission_world"]
