"""The MAVLink boundary's domain side: telemetry snapshots, pending commands, the link protocol.

The fleet talks to vehicles only through :class:`VehicleLink`. The real implementation
is :class:`offboard.link.mavlink_link.MavlinkLink` (pymavlink over UDP); the in-process
:class:`offboard.link.fake.FakeLink` lets sequencing and planner logic be tested
without sockets. Translation between wire and domain happens in the link only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Mode",
    "LandedState",
    "CommandResult",
    "Telemetry",
    "PendingCommand",
    "CommandError",
    "LinkLost",
    "VehicleLink",
    "Detection",
    "LANDED_FROM_AUTOPILOT",
]


LANDED_FROM_AUTOPILOT = "EXTENDED_SYS_STATE"


class Mode(Enum):
    """Flight modes the fleet asks for; each flavour maps them to its own modes."""

    HOLD = "hold"
    OFFBOARD = "offboard"
    LAND = "land"
    TAKEOFF = "takeoff"
    OTHER = "other"


class LandedState(Enum):
    """Whether a vehicle is on the ground or in the air: its autopilot's own word
    (MAVLink's EXTENDED_SYS_STATE.landed_state, translated by the link), or what the link
    derives where that does not come. UNDEFINED: not known (also any state the link does
    not know)."""

    UNDEFINED = "undefined"
    ON_GROUND = "on ground"
    IN_AIR = "in air"
    TAKEOFF = "taking off"
    LANDING = "landing"


class CommandResult(Enum):
    """How a vehicle answered a command (MAVLink's COMMAND_ACK.result, translated by the
    link). OTHER: an answer the service does not know, taken as a refusal."""

    ACCEPTED = "accepted"
    TEMPORARILY_REJECTED = "temporarily rejected"
    DENIED = "denied"
    UNSUPPORTED = "unsupported"
    FAILED = "failed"
    IN_PROGRESS = "in progress"
    CANCELLED = "cancelled"
    OTHER = "other"


class CommandError(RuntimeError):
    """A command was refused (DENIED, TEMPORARILY_REJECTED, ...) or never ACKed."""


class LinkLost(RuntimeError):
    """No heartbeat from a vehicle within the link timeout."""


@dataclass(frozen=True)
class Detection:
    """One OBSTACLE_DISTANCE_3D: position relative to the vehicle, body FRD, metres.

    With it, the vehicle's pose as its telemetry last gave it when the detection came:
    attitude (roll, pitch, yaw) and its rates, stamped ``att_time_boot_ms``, and local
    NED position and velocity, stamped ``pos_time_boot_ms`` (NaN and -1 before the
    first ATTITUDE and LOCAL_POSITION_NED).
    """

    time_boot_ms: int
    obstacle_id: int
    rel_frd_m: tuple[float, float, float]
    max_distance_m: float
    euler_rad: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ATTITUDE's rollspeed, ...
    att_time_boot_ms: int = -1
    pos_local_ned_m: tuple[float, ...] = (math.nan, math.nan, math.nan)
    vel_ned_m_s: tuple[float, ...] = (math.nan, math.nan, math.nan)
    pos_time_boot_ms: int = -1


@dataclass
class Telemetry:
    """Latest state reported by one vehicle. Updated by the link's ``poll``.

    Positions are the vehicle's own local NED (MAVLink LOCAL_POSITION_NED); the fleet
    puts them into the common frame using ``local_origin_ned_m``. The link translates
    the wire's codes (base_mode bits, custom modes, landed states) into the service's
    own values here; none of them is carried raw.
    """

    heartbeat_wall_s: float = -math.inf
    last_rx_wall_s: float = -math.inf
    armed: bool = False
    mode: Mode = Mode.OTHER
    mode_name: str = "?"  # the flavour's name of the mode ("px4:offboard", "ardupilot:RTL")
    healthy: bool = False
    home_received: bool = False
    landed_state: LandedState = LandedState.UNDEFINED
    time_boot_ms: int = 0
    local_time_boot_ms: int = -1
    pos_local_ned_m: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    vel_ned_m_s: NDArray[np.float64] = field(default_factory=lambda: np.full(3, np.nan))
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    att_time_boot_ms: int = -1
    global_lat_lon_alt: tuple[float, float, float] | None = None
    home_lat_lon_alt: tuple[float, float, float] | None = None
    home_local_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    status_texts: list[str] = field(default_factory=list)
    status_times: list[float] = field(default_factory=list)  # wall time of each text
    detections: list[Detection] = field(default_factory=list)
    prearm_ok: bool | None = None  # SYS_STATUS prearm bit; None where it is not reported
    # where landed_state comes from: LANDED_FROM_AUTOPILOT, or LANDED_DERIVED from the
    # armed state, the height above home and the vertical speed
    landed_source: str = "derived (armed, height above home, vertical speed)"

    @property
    def landed_reported(self) -> bool:
        """True once the landed state is the autopilot's own (EXTENDED_SYS_STATE)."""
        return self.landed_source == LANDED_FROM_AUTOPILOT

    @property
    def last_status_text(self) -> str:
        return self.status_texts[-1] if self.status_texts else ""

    def texts_since(self, wall_s: float) -> list[str]:
        """The vehicle's STATUSTEXTs received at or after ``wall_s``."""
        return [t for t, w in zip(self.status_texts, self.status_times) if w >= wall_s]

    @property
    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF,
                                     LandedState.LANDING)

    @property
    def on_ground(self) -> bool:
        return self.landed_state == LandedState.ON_GROUND


@dataclass
class PendingCommand:
    """A command in flight. ``done`` once ACKed (``result``) or failed (``error``).

    ``command`` and ``params`` are the link's own (what it sends, and sends again); the
    fleet reads ``result``, ``error`` and ``description``.
    """

    command: int
    params: tuple[float, ...]
    description: str
    sent_wall_s: float = 0.0
    first_sent_wall_s: float = 0.0
    attempts: int = 0
    result: CommandResult | None = None
    error: str | None = None

    @property
    def done(self) -> bool:
        return self.result is not None or self.error is not None

    @property
    def ok(self) -> bool:
        return self.result == CommandResult.ACCEPTED


class VehicleLink(Protocol):
    """One vehicle. ``open`` binds/connects; ``poll`` reads what has arrived."""

    name: str
    sysid: int
    telemetry: Telemetry
    autopilot: str  # the flavour the mission names: "px4" | "ardupilot"
    # the autopilot ends a NAV_TAKEOFF itself, by leaving Mode.TAKEOFF for Mode.HOLD
    takeoff_ends_in_hold: bool

    @property
    def busy(self) -> bool:
        """True while a command waits for its ACK (poll the link even without input)."""
        ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def poll(self, now_wall_s: float) -> None: ...

    def fileno(self) -> int | None: ...

    def send_heartbeat(self) -> None: ...

    def arm(self, arm: bool) -> PendingCommand: ...

    def set_mode(self, mode: Mode) -> PendingCommand: ...

    def takeoff(self, alt_rel_m: float) -> PendingCommand: ...

    def land(self) -> PendingCommand: ...

    def request_home(self) -> PendingCommand: ...

    def wrong_autopilot(self) -> str | None:
        """None when the vehicle's HEARTBEAT names the autopilot of the mission's flavour;
        else what the HEARTBEAT says and what the mission says."""
        ...

    def request_streams(self) -> list[PendingCommand]:
        """Ask for every telemetry message the fleet reads, at its rate."""
        ...

    def fall_back_streams(self, refused: Sequence[PendingCommand]) -> list[str]:
        """Ask another way (REQUEST_DATA_STREAM) for the messages whose requests of
        :meth:`request_streams` were ``refused``; returns the names of those it cannot
        ask for another way."""
        ...

    def missing_streams(self) -> list[str]:
        """The required messages that have not arrived yet, with the rate asked."""
        ...

    def readiness(self) -> str | None:
        """None when the vehicle says it can arm; else why not (in its own words if any)."""
        ...

    def set_mode_before_arm(self) -> PendingCommand | None:
        """Put the vehicle in the mode its autopilot arms and takes off in, if it has one."""
        ...

    def send_velocity(self, vel_ned_m_s: Sequence[float], yaw_rad: float) -> None:
        """Velocity (3,) world NED in m/s and yaw in rad (NaN: hold heading)."""
        ...

    def local_origin_ned_m(self) -> NDArray[np.float64] | None:
        """World NED of the vehicle's local-frame origin (None until HOME_POSITION)."""
        ...
