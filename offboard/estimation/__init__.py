"""The estimate stage of a tick: the fleet's state in the common frame, and the world.

Pure: no sockets, no MAVLink, no recording. Inputs are :class:`Observation` values that
the fleet's observe stage builds from telemetry.
"""

from offboard.estimation.fleet_state import FleetStateEstimator, Observation
from offboard.estimation.world import DeclaredWorld, WorldEstimator

__all__ = ["Observation", "FleetStateEstimator", "WorldEstimator", "DeclaredWorld"]
