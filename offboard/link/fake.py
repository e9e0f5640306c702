"""An in-process fake link: a kinematic PX4-like vehicle with no sockets.

It follows the same rules as the simulator where sequencing depends on them (ACKs,
OFFBOARD needs a setpoint stream, offboard-loss Hold, landing and auto-disarm) and
has knobs for the faults a fleet must survive: a vehicle that refuses to arm, one
that refuses OFFBOARD, and one whose link goes silent at a given time. Time comes
from an injected clock, so tests run without sleeping.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from offboard.link.base import (
    LANDED_FROM_AUTOPILOT,
    CommandResult,
    LandedState,
    Mode,
    PendingCommand,
    Telemetry,
)
from offboard.link.flavours import PX4, wrong_autopilot

__all__ = ["FakeClock", "FakeFaults", "FakeLink"]


class FakeClock:
    """A :class:`~offboard.clock.WallClock` for tests: time moves only in ``wait``/``sleep``."""

    real_time = False

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = t0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(dt, 1e-4)

    def monotonic_s(self) -> float:
        return self.t

    def time_ns(self) -> int:
        return int(round(self.t * 1e9))

    def perf_s(self) -> float:
        return self.t

    def wait(self, timeout_s: float, fds: object = ()) -> None:
        self.sleep(timeout_s)
        return None


@dataclass
class FakeFaults:
    refuse_arm: bool = False
    refuse_offboard: bool = False
    link_lost_at_s: float = math.inf  # vehicle time after which nothing comes back
    ignore_commands: bool = False  # never ACK (a command timeout)
    heartbeat_only: bool = False  # report only once a second, as with heartbeats alone
    no_heartbeat_after_s: float = math.inf  # vehicle time from which heartbeats stop (not the rest)
    loss: float = 0.0  # probability that a poll's telemetry update is lost
    armed_at_start: bool = False  # already armed and flying when the service connects
    ready_at_s: float = 0.0  # vehicle time from which it reports it can arm
    not_ready_reason: str = "PreArm: fake check failing"  # its STATUSTEXT until then
    autopilot_id: int = 12  # what its HEARTBEAT says (12 PX4, 3 ArduPilot)
    # its takeoff ends this far below the altitude asked (as PX4's does within
    # NAV_MC_ALT_RAD), and in this mode (LAND: a failsafe during the takeoff)
    takeoff_short_m: float = 0.0
    takeoff_ends_in: Mode = Mode.HOLD
    # vehicle time from which it is switched, once and in the air, to ``switched_to``
    # (OTHER: its pilot's position mode, holding where it is), as by a pilot or a failsafe
    switched_at_s: float = math.inf
    switched_to: Mode = Mode.OTHER
    disarms_at_s: float = math.inf  # vehicle time at which it disarms (a kill switch)


@dataclass
class _State:
    pos: NDArray[np.float64]
    vel: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    armed: bool = False
    mode: Mode = Mode.HOLD
    landed: bool = True
    landed_since: float = 0.0
    target_d: float = 0.0
    vel_sp: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    last_sp_t: float = -math.inf
    hold_pos: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


class FakeLink:
    """A vehicle spawned at ``spawn_ned_m`` (world NED), flown in vehicle time = wall x speed.

    ``clock`` is a function giving wall seconds (``FakeClock.now``).
    """

    def __init__(self, name: str, sysid: int, spawn_ned_m: tuple[float, float, float],
                 clock: Callable[[], float], speed: float = 1.0,
                 faults: FakeFaults | None = None, time_constant_s: float = 0.3,
                 seed: int = 0) -> None:
        self.name = name
        self.sysid = sysid
        self.autopilot = PX4.name
        self.takeoff_ends_in_hold = True
        self.telemetry = Telemetry()
        self.faults = faults or FakeFaults()
        self.commands: list[tuple[str, float]] = []  # (description, vehicle time) log
        self.velocity_setpoints = 0
        self.setpoints_when_left: int | None = None  # velocity_setpoints when switched
        self._clock = clock
        self._speed = speed
        self._tau = time_constant_s
        self._home = np.array(spawn_ned_m, dtype=float)
        self._s = _State(pos=self._home.copy(), hold_pos=self._home.copy())
        self._t0_wall: float | None = None
        self._t = 0.0
        self._replies: list[tuple[float, PendingCommand, int]] = []
        self.is_open = False
        self._rng = np.random.default_rng(seed)
        self._last_hb_t = -math.inf
        if self.faults.armed_at_start:
            self._s.armed, self._s.landed, self._s.mode = True, False, Mode.HOLD
            self._s.pos[2] = self._home[2] - 3.0
            self._s.hold_pos = self._s.pos.copy()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        self.is_open = True
        self._t0_wall = self._clock()

    def close(self) -> None:
        self.is_open = False

    def fileno(self) -> int | None:
        return None

    @property
    def busy(self) -> bool:
        return False

    @property
    def vehicle_time_s(self) -> float:
        return self._t

    @property
    def true_pos_ned_m(self) -> NDArray[np.float64]:
        return self._s.pos.copy()

    @property
    def armed(self) -> bool:
        return self._s.armed

    def _silent(self) -> bool:
        return self._t >= self.faults.link_lost_at_s

    # ------------------------------------------------------------------ commands
    def _reply(self, desc: str, result: CommandResult) -> PendingCommand:
        pc = PendingCommand(0, (), desc, attempts=1)
        self.commands.append((desc, self._t))
        if self._silent() or self.faults.ignore_commands:
            pc.error = f"{self.name}: {desc}: no COMMAND_ACK after 20 attempts"
            return pc
        pc.result = result
        if result != CommandResult.ACCEPTED:
            pc.error = f"{self.name}: {desc} refused: {result.name}"
        return pc

    def arm(self, arm: bool) -> PendingCommand:
        s = self._s
        if arm:
            if self.faults.refuse_arm:
                return self._reply("arm", CommandResult.DENIED)
            if self._t < self.faults.ready_at_s:
                return self._reply("arm", CommandResult.TEMPORARILY_REJECTED)
            if not s.landed:
                return self._reply("arm", CommandResult.DENIED)
            s.armed = True
            s.hold_pos = s.pos.copy()
            return self._reply("arm", CommandResult.ACCEPTED)
        if not s.landed:
            return self._reply("disarm", CommandResult.DENIED)
        s.armed = False
        return self._reply("disarm", CommandResult.ACCEPTED)

    def set_mode(self, mode: Mode) -> PendingCommand:
        s = self._s
        if mode == Mode.OFFBOARD:
            if self.faults.refuse_offboard or self._t - s.last_sp_t > 0.5:
                return self._reply("set mode offboard", CommandResult.TEMPORARILY_REJECTED)
        if mode == Mode.LAND:
            return self.land()
        if not self._silent():
            s.mode = mode
            s.hold_pos = s.pos.copy()
        return self._reply(f"set mode {mode.value}", CommandResult.ACCEPTED)

    def takeoff(self, alt_rel_m: float) -> PendingCommand:
        s = self._s
        if not s.armed:
            return self._reply("takeoff", CommandResult.DENIED)
        if not self._silent():
            s.mode = Mode.TAKEOFF
            s.target_d = self._home[2] - alt_rel_m + self.faults.takeoff_short_m
        return self._reply(f"takeoff to {alt_rel_m:.1f} m", CommandResult.ACCEPTED)

    def land(self) -> PendingCommand:
        s = self._s
        if not s.armed:
            return self._reply("land", CommandResult.DENIED)
        if not self._silent():
            s.mode = Mode.LAND
            s.hold_pos = s.pos.copy()
        return self._reply("land", CommandResult.ACCEPTED)

    def request_home(self) -> PendingCommand:
        return self._reply("request HOME_POSITION", CommandResult.ACCEPTED)

    def request_streams(self) -> list[PendingCommand]:
        return [self._reply("stream telemetry", CommandResult.ACCEPTED)]

    def wrong_autopilot(self) -> str | None:
        return wrong_autopilot(self.autopilot, PX4.autopilot_id, self.faults.autopilot_id)

    def fall_back_streams(self, refused: Sequence[PendingCommand]) -> list[str]:
        return []

    def missing_streams(self) -> list[str]:
        return []

    def readiness(self) -> str | None:
        if self._t < self.faults.ready_at_s:
            return f'pre-arm checks failing (it says: "{self.faults.not_ready_reason}")'
        return None

    def set_mode_before_arm(self) -> PendingCommand | None:
        return None

    def send_heartbeat(self) -> None:
        pass

    def send_velocity(self, vel_ned_m_s: Sequence[float], yaw_rad: float) -> None:
        if self._silent():
            return
        self.velocity_setpoints += 1
        s = self._s
        s.vel_sp = np.asarray(vel_ned_m_s, dtype=float).copy()
        s.last_sp_t = self._t

    def local_origin_ned_m(self) -> NDArray[np.float64] | None:
        return self._home.copy() if self.telemetry.home_received else None

    # ------------------------------------------------------------------ time
    def poll(self, now_wall_s: float) -> None:
        if self._t0_wall is None:
            return
        t_new = (now_wall_s - self._t0_wall) * self._speed
        dt = t_new - self._t
        while dt > 1e-9:
            h = min(dt, 0.02)
            self._step(h)
            dt -= h
        if self._silent():
            return
        if self.faults.loss > 0.0 and self._rng.random() < self.faults.loss:
            return  # this update's frames were lost on the way
        s, tel = self._s, self.telemetry
        if self.faults.heartbeat_only:  # everything it says comes once a second
            if self._t - self._last_hb_t < 1.0:
                return
            self._last_hb_t = self._t
        tel.last_rx_wall_s = now_wall_s
        if self._t < self.faults.no_heartbeat_after_s:
            tel.heartbeat_wall_s = now_wall_s
        tel.armed = s.armed
        tel.mode = s.mode
        tel.mode_name = f"fake:{s.mode.value}"
        tel.healthy = True
        tel.home_received = True
        tel.landed_source = LANDED_FROM_AUTOPILOT  # it reports its landed state, as PX4
        tel.landed_state = (LandedState.ON_GROUND if s.landed
                            else LandedState.TAKEOFF if s.mode == Mode.TAKEOFF
                            else LandedState.LANDING if s.mode == Mode.LAND
                            else LandedState.IN_AIR)
        tel.time_boot_ms = int(self._t * 1000)
        tel.local_time_boot_ms = tel.time_boot_ms
        tel.pos_local_ned_m = s.pos - self._home
        tel.vel_ned_m_s = s.vel.copy()
        tel.yaw_rad = 0.0

    def _step(self, h: float) -> None:
        s = self._s
        self._t += h
        if not s.armed:
            s.vel[:] = 0.0
            return
        if s.mode == Mode.OFFBOARD and self._t - s.last_sp_t > 1.0:
            s.mode = Mode.HOLD  # offboard loss failsafe, as PX4 after COM_OF_LOSS_T
            s.hold_pos = s.pos.copy()
        if self._t >= self.faults.disarms_at_s:
            s.armed = False
            return
        if (self.setpoints_when_left is None and not s.landed
                and self._t >= self.faults.switched_at_s):
            s.mode = self.faults.switched_to
            s.hold_pos = s.pos.copy()
            self.setpoints_when_left = self.velocity_setpoints
        if s.mode == Mode.OFFBOARD:
            target = s.vel_sp
        elif s.mode == Mode.TAKEOFF:
            err = s.target_d - s.pos[2]
            target = np.array([0.0, 0.0, float(np.clip(err, -2.0, 2.0))])
            if abs(err) < 0.05:
                s.mode = self.faults.takeoff_ends_in
                s.hold_pos = np.array([s.pos[0], s.pos[1], s.target_d])
        elif s.mode == Mode.LAND:
            target = np.array([0.0, 0.0, 1.0])
        else:
            target = np.clip(1.0 * (s.hold_pos - s.pos), -3.0, 3.0)
        s.vel += (target - s.vel) * min(1.0, h / self._tau)
        s.pos += s.vel * h
        ground = self._home[2]
        if s.pos[2] >= ground:
            s.pos[2] = ground
            s.vel[2] = min(s.vel[2], 0.0)
            if not s.landed and s.mode in (Mode.LAND, Mode.HOLD) and s.vel[2] >= -1e-6:
                s.landed = True
                s.landed_since = self._t
                s.vel[:] = 0.0
        elif s.pos[2] < ground - 0.05:
            s.landed = False
        if s.landed and s.armed and s.mode == Mode.LAND and self._t - s.landed_since >= 2.0:
            s.armed = False  # auto-disarm 2 s after landing
