"""The PX4 parameters the simulated autopilot honours, with PX4's defaults.

Floats travel as MAV_PARAM_TYPE_REAL32, integers as MAV_PARAM_TYPE_INT32 (bytewise
in the float field, as PX4 does).
"""

from __future__ import annotations

__all__ = ["PARAM_DEFAULTS", "INT_PARAMS", "PARAM_CHOICES", "choice_error"]

PARAM_DEFAULTS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5,  # m above home
    "COM_OF_LOSS_T": 1.0,  # s of vehicle time without setpoints before failsafe
    "COM_OBL_RC_ACT": 0,  # the offboard-loss failsafe: 0 Position, 4 Land, 5 Hold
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

INT_PARAMS = frozenset({"MAV_SYS_ID", "MAV_TYPE", "COM_OBL_RC_ACT"})

# enumerated parameters: the values simulated, with PX4's names for them. PX4 has more
# (COM_OBL_RC_ACT 1 Altitude, 2 Manual, 3 Return, 6 Terminate, 7 Disarm); a value the
# simulator does not fly is refused rather than flown as something else
PARAM_CHOICES: dict[str, dict[int, str]] = {
    "COM_OBL_RC_ACT": {0: "Position mode", 4: "Land mode", 5: "Hold mode"},
}


def choice_error(name: str, value: float) -> str | None:
    """Why ``value`` cannot be set on ``name``, or None if it can."""
    choices = PARAM_CHOICES.get(name)
    if choices is None or (float(value).is_integer() and int(value) in choices):
        return None
    known = ", ".join(f"{k} ({v})" for k, v in choices.items())
    return f"{value:g} is not simulated; {name} takes {known}"
