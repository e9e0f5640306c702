"""Autopilot flavours: how PX4 and ArduPilot spell modes, streams, readiness and control.

Pure: no sockets. Each flavour turns a :class:`Mode` into DO_SET_MODE parameters,
decodes a HEARTBEAT's custom_mode, and gives the takeoff and velocity conventions, the
telemetry the service asks for, what "ready to arm" means and the mode the vehicle must
be in before it is armed. The fleet reads these; it has no per-autopilot branches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard.link.base import Mode

__all__ = ["Flavour", "Stream", "PX4", "ARDUPILOT", "flavour", "AUTOPILOT_NAMES",
           "wrong_autopilot"]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

# MAV_AUTOPILOT values a HEARTBEAT may carry, for messages
AUTOPILOT_NAMES = {0: "generic", 3: "ArduPilot", 8: "invalid (not an autopilot)", 12: "PX4"}

# EKF_STATUS_REPORT flags (ArduPilot): attitude, horizontal and vertical velocity,
# absolute horizontal and vertical position; and the constant-position mode, which it
# is in until it uses GPS
EKF_ATTITUDE, EKF_VEL_HORIZ, EKF_VEL_VERT = 0x01, 0x02, 0x04
EKF_POS_HORIZ_ABS, EKF_POS_VERT_ABS, EKF_CONST_POS_MODE = 0x10, 0x20, 0x80
EKF_POSITION_OK = (EKF_ATTITUDE | EKF_VEL_HORIZ | EKF_VEL_VERT | EKF_POS_HORIZ_ABS
                   | EKF_POS_VERT_ABS)


@dataclass(frozen=True)
class Stream:
    """A message the service asks for with SET_MESSAGE_INTERVAL, in the vehicle's time.

    ``required``: the flight does not start without it. ``data_stream``: the
    REQUEST_DATA_STREAM group that carries it, for an autopilot that refuses
    SET_MESSAGE_INTERVAL (older ArduPilot); None where the flavour has no such groups.
    """

    msg_id: int
    name: str
    rate_hz: float
    required: bool = True
    data_stream: int | None = None


@dataclass(frozen=True)
class Flavour:
    name: str
    autopilot_id: int  # MAV_AUTOPILOT_* in HEARTBEAT
    velocity_type_mask: int
    modes: dict[Mode, tuple[int, int]]  # mode -> (main/custom mode, sub mode)
    takeoff_param7_is_relative: bool
    streams: tuple[Stream, ...] = ()
    mode_before_arm: Mode | None = None  # set (and confirmed) before the arm command
    needs_ekf_position: bool = False  # ready also needs EKF_STATUS_REPORT's position
    land_by_mode: bool = False  # LAND is a mode (ArduPilot), not NAV_LAND
    # NAV_TAKEOFF flies in a TAKEOFF mode that the autopilot leaves for HOLD when it
    # judges the altitude reached (PX4: within NAV_MC_ALT_RAD, 0.8 m by default)
    takeoff_ends_in_hold: bool = False
    # custom_mode -> the autopilot's own name, for the modes the fleet does not ask for
    # (a pilot's or a failsafe's), so that messages name them
    other_mode_names: dict[int, str] = field(default_factory=dict)

    def set_mode_params(self, mode: Mode) -> tuple[float, ...]:
        main, sub = self.modes[mode]
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub),
                0.0, 0.0, 0.0, 0.0)

    def decode_mode(self, custom_mode: int) -> tuple[Mode, str]:
        for mode, (main, sub) in self.modes.items():
            if self.encode(main, sub) == custom_mode:
                return mode, f"{self.name}:{mode.value}"
        return Mode.OTHER, f"{self.name}:{self.other_mode_names.get(custom_mode, custom_mode)}"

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


# What the fleet reads, at the rates the bundled simulator streams by default (so asking
# changes nothing there). HOME_POSITION is asked for with REQUEST_MESSAGE when needed.
# REQUEST_DATA_STREAM groups (ArduPilot): 2 EXTENDED_STATUS, 6 POSITION, 10 EXTRA1,
# 12 EXTRA3.
_COMMON = (
    Stream(1, "SYS_STATUS", 2.0, data_stream=2),
    Stream(30, "ATTITUDE", 50.0, data_stream=10),
    Stream(32, "LOCAL_POSITION_NED", 30.0, data_stream=6),
    Stream(33, "GLOBAL_POSITION_INT", 10.0, data_stream=6),
    # the landed state; without it, it is derived (armed, height, vertical speed)
    Stream(245, "EXTENDED_SYS_STATE", 5.0, required=False, data_stream=2),
    # for the log: its throttle is the thrust the report plots (PX4 streams it at 4 Hz)
    Stream(74, "VFR_HUD", 4.0, required=False, data_stream=11),
)

# PX4's main modes, and AUTO's sub modes (px4_custom_mode.h)
_PX4_MODE_NAMES = {
    **{main << 16: name for main, name in ((1, "manual"), (2, "altctl"), (3, "posctl"),
                                           (5, "acro"), (7, "stabilized"), (8, "rattitude"),
                                           (10, "termination"))},
    **{4 << 16 | sub << 24: name for sub, name in (
        (1, "auto.ready"), (4, "auto.mission"), (5, "auto.rtl"), (7, "auto.rtgs"),
        (8, "auto.follow_target"), (9, "auto.precland"), (10, "auto.vtol_takeoff"))},
}
# ArduPilot Copter's mode numbers (the ones the fleet asks for excepted)
_COPTER_MODE_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 5: "LOITER",
                      6: "RTL", 7: "CIRCLE", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                      15: "AUTOTUNE", 16: "POSHOLD", 18: "THROW", 19: "AVOID_ADSB",
                      20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW",
                      24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}

# PX4: custom_mode = main << 16 | sub << 24; OFFBOARD needs a setpoint stream first.
# type_mask 0x9C7 = ignore position, acceleration and yaw rate: velocity + yaw.
PX4 = Flavour(
    name="px4",
    autopilot_id=12,
    velocity_type_mask=0x9C7,
    modes={Mode.OFFBOARD: (6, 0), Mode.HOLD: (4, 3), Mode.LAND: (4, 6), Mode.TAKEOFF: (4, 2)},
    takeoff_param7_is_relative=False,
    takeoff_ends_in_hold=True,
    other_mode_names=_PX4_MODE_NAMES,
    streams=tuple(Stream(s.msg_id, s.name, s.rate_hz, s.required) for s in _COMMON),
)

# ArduPilot Copter: custom_mode is the mode number; GUIDED (4) takes the takeoff and
# velocity setpoints, BRAKE (17) holds, LAND (9) lands. It arms in GUIDED only with a
# position estimate (EKF_STATUS_REPORT). type_mask 0xDC7 (3527) = velocity only, as
# ArduPilot's GUIDED velocity control documents; yaw is then left alone.
ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot_id=3,
    velocity_type_mask=0xDC7,
    modes={Mode.OFFBOARD: (4, 0), Mode.HOLD: (17, 0), Mode.LAND: (9, 0), Mode.TAKEOFF: (4, 0)},
    takeoff_param7_is_relative=True,
    streams=_COMMON + (Stream(193, "EKF_STATUS_REPORT", 2.0, data_stream=12),),
    mode_before_arm=Mode.OFFBOARD,
    needs_ekf_position=True,
    land_by_mode=True,
    other_mode_names=_COPTER_MODE_NAMES,
)


def flavour(name: str) -> Flavour:
    return {"px4": PX4, "ardupilot": ARDUPILOT}[name]


def wrong_autopilot(flavour_name: str, flavour_id: int, heard_id: int) -> str | None:
    """None when a HEARTBEAT's MAV_AUTOPILOT ``heard_id`` is the flavour's ``flavour_id``;
    else both, named, for the message that refuses the vehicle."""
    if heard_id == flavour_id:
        return None
    return (f"its HEARTBEAT says autopilot {AUTOPILOT_NAMES.get(heard_id, heard_id)} "
            f"({heard_id}), the mission says {flavour_name} ({flavour_id})")
