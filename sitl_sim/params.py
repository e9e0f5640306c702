"""The PX4 parameters the simulated autopilot honours, with PX4's defaults.

Floats travel as MAV_PARAM_TYPE_REAL32, integers as MAV_PARAM_TYPE_INT32 (bytewise
in the float field, as PX4 does).
"""

from __future__ import annotations

__all__ = ["PARAM_DEFAULTS", "INT_PARAMS"]

PARAM_DEFAULTS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5,  # m above home
    "COM_OF_LOSS_T": 1.0,  # s of vehicle time without setpoints before failsafe
    "COM_DISARM_LAND": 2.0,  # s after landing until auto-disarm
    "COM_DISARM_PRFLT": 10.0,  # s armed on the ground without takeoff until auto-disarm
    "MPC_TKO_SPEED": 1.5,  # m/s
    "MPC_LAND_SPEED": 0.7,  # m/s
    "MPC_XY_VEL_MAX": 12.0,  # m/s
    "MPC_Z_VEL_MAX_UP": 3.0,  # m/s
    "MPC_Z_VEL_MAX_DN": 1.5,  # m/s
    "MPC_TILTMAX_AIR": 35.0,  # deg
    "MAV_SYS_ID": 1,
    "MAV_TYPE": 2,
}

INT_PARAMS = frozenset({"MAV_SYS_ID", "MAV_TYPE"})
