"""PX4-like mode machine of one vehicle: arming, modes, offboard watchdog, failsafes.

No I/O: the endpoint translates MAVLink into calls here, and the simulation core
asks :meth:`Autopilot.update` for the setpoint the controller should fly. All
times are vehicle time in seconds, so watchdogs behave the same at any ``--speed``.

Modes use PX4's custom_mode encoding: ``custom_mode = main << 16 | sub << 24``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from sitl_sim.params import INT_PARAMS, PARAM_DEFAULTS, choice_error

__all__ = [
    "MainMode",
    "AutoSubMode",
    "FlightMode",
    "Autopilot",
    "AutopilotSetpoint",
    "CommandResult",
    "LandedState",
    "PX4_MODES",
]


class MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    NONE = 0
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class CommandResult(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class FlightMode:
    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @staticmethod
    def from_custom(custom_mode: int) -> "FlightMode":
        return FlightMode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    @property
    def name(self) -> str:
        for name, mode in PX4_MODES.items():
            if mode == self:
                return name
        return f"MODE({self.main},{self.sub})"


POSCTL = FlightMode(MainMode.POSCTL)
OFFBOARD = FlightMode(MainMode.OFFBOARD)
TAKEOFF = FlightMode(MainMode.AUTO, AutoSubMode.TAKEOFF)
LOITER = FlightMode(MainMode.AUTO, AutoSubMode.LOITER)
LAND = FlightMode(MainMode.AUTO, AutoSubMode.LAND)
PX4_MODES: dict[str, FlightMode] = {
    "POSCTL": POSCTL,
    "OFFBOARD": OFFBOARD,
    "AUTO.TAKEOFF": TAKEOFF,
    "AUTO.LOITER": LOITER,
    "AUTO.LAND": LAND,
}

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK)
IGNORE_PX, IGNORE_PY, IGNORE_PZ = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048

FORCE_DISARM_MAGIC = 21196.0
# on the ground this long before "landed": PX4's land detector goes through ground
# contact and maybe-landed first; on PX4 v1.16 SIH it declares ON_GROUND about 3 s after
# touchdown (the differential test measures it)
LANDED_HYSTERESIS_S = 3.0
TAKEOFF_DONE_TOLERANCE_M = 0.1


@dataclass(frozen=True)
class AutopilotSetpoint:
    """What the controller should fly, world NED; NaN = not controlled. ``armed`` gates motors."""

    armed: bool
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    acc_ned_m_s2: NDArray[np.float64]
    yaw_rad: float
    yaw_rate_rad_s: float


_NAN3 = np.full(3, np.nan)


class Autopilot:
    """One vehicle's autopilot. ``home_ned_m`` is where it was spawned (world NED)."""

    def __init__(self, sysid: int, home_ned_m: NDArray[np.float64], home_yaw_rad: float,
                 params: dict[str, float] | None = None) -> None:
        self.sysid = sysid
        self.home_ned_m = np.asarray(home_ned_m, dtype=float).copy()
        self.params: dict[str, float] = dict(PARAM_DEFAULTS)
        self.params["MAV_SYS_ID"] = sysid
        if params:
            self.params.update(params)
        self.armed = False
        self.mode = LOITER  # PX4 boots in AUTO.LOITER (Hold)
        self.landed = True
        self.failsafe = False  # offboard lost: descending in POSCTL until on the ground
        self.messages: deque[tuple[int, str]] = deque(maxlen=32)  # (severity, text) to send
        self._on_ground_since: float | None = 0.0
        self._landed_since = 0.0
        self._armed_at = 0.0
        self._took_off = False
        self._hold_ned_m = self.home_ned_m.copy()
        self._hold_yaw_rad = home_yaw_rad
        self._takeoff_target_d_m = self.home_ned_m[2]
        self._last_setpoint_t: float | None = None
        self._offboard_sp: AutopilotSetpoint | None = None
        self._t = 0.0
        self._pos = self.home_ned_m.copy()
        self._yaw = home_yaw_rad

    # ------------------------------------------------------------------ parameters
    def param_is_int(self, name: str) -> bool:
        return name in INT_PARAMS

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params or not math.isfinite(value):
            return False
        if choice_error(name, value) is not None:  # kept (and PARAM_VALUE says so)
            self._say(4, f"{name} {value:g}: not simulated")  # (STATUSTEXT holds 50)
            return False
        self.params[name] = float(int(value)) if name in INT_PARAMS else float(value)
        return True

    # ------------------------------------------------------------------ inputs
    def _say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text[:50]))

    def set_mode(self, mode: FlightMode) -> CommandResult:
        if mode == self.mode:
            return CommandResult.ACCEPTED
        if mode == OFFBOARD:
            # disarmed, PX4 accepts any mode (arming then checks it can run); armed, it
            # needs the setpoint stream first
            if self.armed and not self.offboard_stream_ok():
                self._say(4, "Switching to Offboard is currently not available")
                return CommandResult.TEMPORARILY_REJECTED
        elif mode not in PX4_MODES.values():
            return CommandResult.UNSUPPORTED
        if mode == TAKEOFF and not self.armed:
            # PX4 accepts the mode and climbs once armed; keep the target current
            self._takeoff_target_d_m = self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
        self._enter(mode)
        return CommandResult.ACCEPTED

    def _enter(self, mode: FlightMode) -> None:
        if mode in (LOITER, POSCTL, TAKEOFF, LAND):
            self._hold_ned_m = self._pos.copy()
            self._hold_yaw_rad = self._yaw
        if mode == TAKEOFF and self.landed:
            self._takeoff_target_d_m = min(self._takeoff_target_d_m, self._pos[2] - 0.5)
        self.failsafe = False
        self.mode = mode

    def arm(self, arm: bool, force: bool = False) -> CommandResult:
        if arm:
            if self.armed:
                return CommandResult.ACCEPTED
            if not self.landed and not force:
                self._say(3, "Arming denied: vehicle not landed")
                return CommandResult.DENIED
            if self.mode == OFFBOARD and not self.offboard_stream_ok():
                self._say(3, "Resolve system health failures first")
                return CommandResult.TEMPORARILY_REJECTED
            self.armed = True
            self._armed_at = self._t
            self._took_off = False
            self._hold_ned_m = self._pos.copy()
            self._hold_yaw_rad = self._yaw
            self._say(6, "Armed by external command")
            return CommandResult.ACCEPTED
        if not self.armed:
            return CommandResult.ACCEPTED
        if not self.landed and not force:
            self._say(3, "Disarming denied: not landed")
            return CommandResult.TEMPORARILY_REJECTED
        self._disarm("external command")
        return CommandResult.ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.failsafe = False
        self._say(6, f"Disarmed by {why}")
        if self.mode in (LAND, TAKEOFF, LOITER) and self.landed:
            self.mode = LOITER

    def takeoff(self, alt_amsl_m: float, origin_alt_m: float) -> CommandResult:
        if not self.armed:
            self._say(3, "Takeoff denied: disarmed")
            return CommandResult.DENIED
        # as PX4's navigator: a finite p7 is the target as given (AMSL; MIS_TAKEOFF_ALT is
        # no minimum), NaN is MIS_TAKEOFF_ALT above home, said at info level
        if math.isfinite(alt_amsl_m):
            target_d = -(alt_amsl_m - origin_alt_m)
        else:
            target_d = self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
            self._say(6, f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.1f} m")
        if target_d >= self._pos[2]:  # not above where it is: PX4 accepts and stays (CRITICAL)
            self._say(2, "Already higher than takeoff altitude")
            return CommandResult.ACCEPTED
        self._takeoff_target_d_m = target_d
        self._enter(TAKEOFF)
        return CommandResult.ACCEPTED

    def land(self) -> CommandResult:
        if not self.armed:
            return CommandResult.DENIED
        self._enter(LAND)
        return CommandResult.ACCEPTED

    def offboard_stream_ok(self) -> bool:
        """PX4 needs a live setpoint stream (2 Hz or more) before and while in OFFBOARD.

        A stream at 2 Hz or more has no gap longer than 0.5 s, so the newest setpoint
        must be at most 0.5 s old. One fresh setpoint is enough, as on PX4, where
        MAVSDK sends one and starts offboard at once.
        """
        if self._last_setpoint_t is None:
            return False
        return self._t - self._last_setpoint_t <= 0.5

    def handle_position_target(
        self, t_s: float, type_mask: int, pos_local_m: tuple[float, float, float],
        vel_m_s: tuple[float, float, float], acc_m_s2: tuple[float, float, float],
        yaw_rad: float, yaw_rate_rad_s: float,
    ) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED (relative to home),
        received at vehicle time ``t_s``."""
        def pick(vals: tuple[float, float, float], bits: tuple[int, int, int]) -> NDArray[np.float64]:
            return np.array([
                v if not (type_mask & b) and math.isfinite(v) else np.nan
                for v, b in zip(vals, bits)
            ])

        pos = pick(pos_local_m, (IGNORE_PX, IGNORE_PY, IGNORE_PZ)) + self.home_ned_m
        vel = pick(vel_m_s, (IGNORE_VX, IGNORE_VY, IGNORE_VZ))
        acc = pick(acc_m_s2, (IGNORE_AX, IGNORE_AY, IGNORE_AZ))
        if type_mask & FORCE_SET:
            acc[:] = np.nan  # force setpoints are not supported, as in PX4
        yaw = yaw_rad if not (type_mask & IGNORE_YAW) and math.isfinite(yaw_rad) else math.nan
        yaw_rate = (yaw_rate_rad_s if not (type_mask & IGNORE_YAW_RATE)
                    and math.isfinite(yaw_rate_rad_s) else math.nan)
        if math.isnan(yaw) and math.isnan(yaw_rate):
            yaw = math.nan
            yaw_rate = 0.0
        self._offboard_sp = AutopilotSetpoint(True, pos, vel, acc, yaw, yaw_rate)
        self._t = max(self._t, t_s)
        self._last_setpoint_t = t_s

    # ------------------------------------------------------------------ update
    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def update(self, t_s: float, pos_ned_m: NDArray[np.float64], yaw_rad: float,
               on_ground: bool) -> AutopilotSetpoint:
        """Advance the mode machine to vehicle time ``t_s``; return the setpoint to fly."""
        self._t = t_s
        self._pos = pos_ned_m
        self._yaw = yaw_rad
        p = self.params

        # land detector with hysteresis
        if on_ground:
            if self._on_ground_since is None:
                self._on_ground_since = t_s
            if not self.landed and t_s - self._on_ground_since >= LANDED_HYSTERESIS_S:
                self.landed = True
                self._landed_since = t_s
                self._say(6, "Landing detected")
        else:
            self._on_ground_since = None
            if self.landed and self.armed:
                self.landed = False
                self._took_off = True

        if self.armed:
            if self.landed and self._took_off and t_s - self._landed_since >= p["COM_DISARM_LAND"]:
                self._disarm("landing")  # PX4: "Disarmed by landing"
            elif (self.landed and not self._took_off and self.mode != TAKEOFF
                  and p["COM_DISARM_PRFLT"] > 0
                  and t_s - self._armed_at >= p["COM_DISARM_PRFLT"]):
                self._disarm("auto preflight disarming")  # as PX4 says it

        # offboard watchdog, as PX4 v1.16 with no RC: COM_OF_LOSS_T without setpoints ->
        # "Failsafe activated", then COM_OBL_RC_ACT: 0 (the default) POSCTL and a descent
        # at once to the ground (no LANDING state), then the auto-disarm; 4 AUTO.LAND;
        # 5 AUTO.LOITER (Hold) where the vehicle is
        if self.mode == OFFBOARD and self.armed:  # disarmed on the ground it waits in it
            last = self._last_setpoint_t if self._last_setpoint_t is not None else -math.inf
            if t_s - last > p["COM_OF_LOSS_T"]:
                self._say(2, "Failsafe activated")  # CRITICAL, as PX4 v1.16
                action = int(p["COM_OBL_RC_ACT"])
                if action == 5:
                    self._enter(LOITER)
                elif action == 4:
                    self._enter(LAND)
                else:
                    self._enter(POSCTL)
                    self.failsafe = self.armed and not self.landed

        if not self.armed:
            return AutopilotSetpoint(False, _NAN3, _NAN3, _NAN3, math.nan, 0.0)

        hold = self._hold_ned_m
        if self.mode == OFFBOARD and self._offboard_sp is not None:
            sp = self._offboard_sp
            return AutopilotSetpoint(True, sp.pos_ned_m, self._limit_vel(sp.vel_ned_m_s),
                                     sp.acc_ned_m_s2, sp.yaw_rad, sp.yaw_rate_rad_s)
        if self.mode == TAKEOFF:
            err = self._takeoff_target_d_m - pos_ned_m[2]
            if abs(err) < TAKEOFF_DONE_TOLERANCE_M and not self.landed:
                self._hold_ned_m = np.array([hold[0], hold[1], self._takeoff_target_d_m])
                self._say(6, "Takeoff finished, holding")
                self.mode = LOITER
                return self._hold()
            vz = float(np.clip(1.0 * err, -p["MPC_TKO_SPEED"], p["MPC_TKO_SPEED"]))
            return AutopilotSetpoint(True, np.array([hold[0], hold[1], np.nan]),
                                     np.array([np.nan, np.nan, vz]), _NAN3,
                                     self._hold_yaw_rad, math.nan)
        if self.mode == LAND or self.failsafe:
            if on_ground:
                # touched down: hold where it is, as PX4's land detector drops the
                # horizontal control at ground contact (a vehicle that slid a little
                # would otherwise tilt back towards the hold point, lift a few cm on the
                # extra thrust, and never rest long enough to be detected as landed)
                self._hold_ned_m[0:2] = pos_ned_m[0:2]
                hold = self._hold_ned_m
            return AutopilotSetpoint(True, np.array([hold[0], hold[1], np.nan]),
                                     np.array([np.nan, np.nan, p["MPC_LAND_SPEED"]]), _NAN3,
                                     self._hold_yaw_rad, math.nan)
        if self.landed and not self._took_off:
            # armed on the ground in a hold mode: idle, as PX4 does until takeoff
            return AutopilotSetpoint(True, _NAN3, np.array([0.0, 0.0, 0.5]), _NAN3,
                                     self._hold_yaw_rad, math.nan)
        return self._hold()

    def _hold(self) -> AutopilotSetpoint:
        return AutopilotSetpoint(True, self._hold_ned_m.copy(), _NAN3, _NAN3,
                                 self._hold_yaw_rad, math.nan)

    def _limit_vel(self, vel: NDArray[np.float64]) -> NDArray[np.float64]:
        p = self.params
        v = vel.copy()
        if np.all(np.isfinite(v[0:2])):
            n = math.hypot(v[0], v[1])
            if n > p["MPC_XY_VEL_MAX"]:
                v[0:2] *= p["MPC_XY_VEL_MAX"] / n
        if math.isfinite(v[2]):
            v[2] = min(max(v[2], -p["MPC_Z_VEL_MAX_UP"]), p["MPC_Z_VEL_MAX_DN"])
        return v
