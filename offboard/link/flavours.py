"""Autopilot flavours: how PX4 and ArduPilot spell modes and offboard velocity control.

Pure: no sockets. Each flavour turns a :class:`Mode` into DO_SET_MODE parameters,
decodes a HEARTBEAT's custom_mode, and gives the takeoff and velocity conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.link.base import Mode

__all__ = ["Flavour", "PX4", "ARDUPILOT", "flavour"]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


@dataclass(frozen=True)
class Flavour:
    name: str
    autopilot_id: int  # MAV_AUTOPILOT_* in HEARTBEAT
    velocity_type_mask: int
    modes: dict[Mode, tuple[int, int]]  # mode -> (main/custom mode, sub mode)
    takeoff_param7_is_relative: bool

    def set_mode_params(self, mode: Mode) -> tuple[float, ...]:
        main, sub = self.modes[mode]
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub),
                0.0, 0.0, 0.0, 0.0)

    def decode_mode(self, custom_mode: int) -> tuple[Mode, str]:
        for mode, (main, sub) in self.modes.items():
            if self.encode(main, sub) == custom_mode:
                return mode, f"{self.name}:{mode.value}"
        return Mode.OTHER, f"{self.name}:{custom_mode}"

    def encode(self, main: int, sub: int) -> int:
        if self.name == "px4":
            return (main << 16) | (sub << 24)
        return main

    def takeoff_params(self, alt_rel_m: float, home_alt_amsl_m: float | None) -> tuple[float, ...]:
        """NAV_TAKEOFF params: PX4 takes an AMSL altitude in p7, ArduPilot a relative one."""
        nan = math.nan
        if self.takeoff_param7_is_relative:
            return (0.0, 0.0, 0.0, nan, nan, nan, alt_rel_m)
        alt = nan if home_alt_amsl_m is None else home_alt_amsl_m + alt_rel_m
        return (nan, 0.0, 0.0, nan, nan, nan, alt)


# PX4: custom_mode = main << 16 | sub << 24; OFFBOARD needs a setpoint stream first.
# type_mask 0x9C7 = ignore position, acceleration and yaw rate: velocity + yaw.
PX4 = Flavour(
    name="px4",
    autopilot_id=12,
    velocity_type_mask=0x9C7,
    modes={Mode.OFFBOARD: (6, 0), Mode.HOLD: (4, 3), Mode.LAND: (4, 6), Mode.TAKEOFF: (4, 2)},
    takeoff_param7_is_relative=False,
)

# ArduPilot Copter: custom_mode is the mode number; GUIDED (4) takes velocity setpoints,
# BRAKE (17) holds, LAND (9) lands. type_mask 0xDC7 (3527) = velocity only, as
# ArduPilot's GUIDED velocity control documents; yaw is then left alone.
ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot_id=3,
    velocity_type_mask=0xDC7,
    modes={Mode.OFFBOARD: (4, 0), Mode.HOLD: (17, 0), Mode.LAND: (9, 0), Mode.TAKEOFF: (4, 0)},
    takeoff_param7_is_relative=True,
)


def flavour(name: str) -> Flavour:
    return {"px4": PX4, "ardupilot": ARDUPILOT}[name]
