"""Every vehicle's state in the common world NED frame, from what its telemetry said."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState, SensedObstacle

__all__ = ["Observation", "FleetStateEstimator"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Observation:
    """What the vehicles last reported, as of fleet vehicle time ``t_s`` (one tick).

    Positions are each vehicle's own local NED (LOCAL_POSITION_NED, stamped
    ``local_t_s`` on the fleet's clock), with ``origin_ned_m`` the world NED of each
    local frame's origin. ``reachable`` is False for a vehicle whose link is lost.
    """

    t_s: float
    names: tuple[str, ...]
    local_t_s: Array  # (N,)
    pos_local_ned_m: Array  # (N, 3), NaN until the first LOCAL_POSITION_NED
    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)
    origin_ned_m: Array  # (N, 3)
    armed: NDArray[np.bool_]  # (N,)
    reachable: NDArray[np.bool_]  # (N,)
    detections: tuple[SensedObstacle, ...] = ()


class FleetStateEstimator:
    """Positions in the common frame, extrapolated to the tick's time.

    LOCAL_POSITION_NED comes at 30 Hz and the planner ticks at 25 Hz or more, so each
    position is carried forward to the tick's vehicle time with its own velocity, by at
    most ``max_extrapolation_s``. Unknown velocities count as zero. A vehicle is
    ``active`` (the planner may command it) when it is reachable and armed.
    """

    def __init__(self, max_extrapolation_s: float = 0.1) -> None:
        self.max_extrapolation_s = max_extrapolation_s

    def estimate(self, obs: Observation) -> FleetState:
        vel = np.nan_to_num(obs.vel_ned_m_s)
        age = np.clip(obs.t_s - obs.local_t_s, 0.0, self.max_extrapolation_s)
        pos = obs.origin_ned_m + obs.pos_local_ned_m + vel * age[:, None]
        return FleetState(obs.t_s, obs.names, pos, vel, obs.yaw_rad.copy(),
                          obs.reachable & obs.armed)
