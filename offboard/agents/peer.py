"""A neighbour as a link: what an agent knows of another agent's vehicle, from the network.

An agent's fleet (:class:`~offboard.fleet.Fleet`) has one link per mission vehicle, as the
service's has. Its own vehicle's is a MAVLink link; each other vehicle's is a
:class:`PeerLink`, whose telemetry is that vehicle's latest announced state
(:class:`~offboard.agents.messages.State`, heard through
:class:`~offboard.agents.network.AgentNetwork`). The agent commands none of them: a
neighbour's commands are its own agent's, so a PeerLink takes every command as done and
sends nothing.

Time. A state is stamped on its sender's clock; the agents' clocks are one (in lockstep
the simulation's, on companion computers the system clocks, synchronised as the
autopilots' are by GPS). A PeerLink's stamps are put on the agent's own vehicle's clock:
the state's position is ``age`` old, ``age`` being the agent's time now less the stamp,
so the tick carries it forward by its velocity for that long
(:class:`~offboard.estimation.fleet_state.FleetStateEstimator`), as it carries a
vehicle's own telemetry.

Liveness. A neighbour is heard as long as its states come (the loop's link timeout, as
for a vehicle), and is gone at once when its agent's liveliness token goes or it
announces that it has lost its autopilot (:attr:`PeerLink.gone`).

A gone neighbour's vehicle is no longer commanded by anyone: its autopilot flies on the
last setpoint until its offboard watchdog fires (PX4's ``COM_OF_LOSS_T``, 1 s by
default; ArduPilot's GUIDED stops after 3 s), then its failsafe. Its telemetry from then
on is that **last plan**: its last announced state carried at its velocity for
:data:`LOST_COAST_S` from the state's stamp, then braked at :data:`LOST_BRAKING_M_S2` to
rest, where it stays; the fleet keeps clear of it as of a vehicle no one commands.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from offboard.agents.messages import Kind, Phase, State
from offboard.agents.network import AgentNetwork
from offboard.link.base import (
    CommandResult,
    LandedState,
    Mode,
    PendingCommand,
    Telemetry,
    VehicleLink,
)

__all__ = ["PeerLink", "PeerHub", "LOST_COAST_S", "LOST_BRAKING_M_S2", "vehicle_now_ms"]

Array = NDArray[np.float64]
LOST_COAST_S = 1.0  # PX4's COM_OF_LOSS_T default: the last setpoint is flown this long
LOST_BRAKING_M_S2 = 2.0  # then a stop no harder than this (PX4's MPC_ACC_HOR is 3)


FRAME_LAG_MAX_S = 0.1  # a vehicle's time is carried this far past its last frame at most


def vehicle_now_ms(tel: Telemetry, now_wall_s: float, speed: float = 1.0) -> float:
    """A vehicle's time now (ms on its clock): its last frame's ``time_boot_ms`` plus the
    wall time since that frame came (at ``speed``; :data:`FRAME_LAG_MAX_S` at most). The
    last frame's stamp alone is up to a telemetry period old, which at 5 m/s puts a
    state stamped from it 0.1 m off."""
    if not math.isfinite(tel.last_rx_wall_s):
        return float(tel.time_boot_ms)  # (no frame yet)
    since_s = min(max(0.0, now_wall_s - tel.last_rx_wall_s), FRAME_LAG_MAX_S / speed)
    return tel.time_boot_ms + since_s * speed * 1000.0


def _done(what: str) -> PendingCommand:
    pc = PendingCommand(0, (), f"{what} (the neighbour's own agent commands it)")
    pc.result = CommandResult.ACCEPTED
    return pc


class PeerHub:
    """Takes in the network once per pass of the loop and brings every :class:`PeerLink`
    up to date; ``own`` is the agent's own vehicle's link (the clock the peers' stamps
    are put on), whose time runs ``speed`` times the network's (a simulator's
    ``--speed``)."""

    def __init__(self, network: AgentNetwork, own: VehicleLink, speed: float = 1.0) -> None:
        self.network = network
        self.own = own
        self.speed = float(speed)
        self.peers: dict[str, PeerLink] = {}
        self._last_pump = -math.inf

    def add(self, peer: PeerLink) -> None:
        self.peers[peer.name] = peer

    def pump(self, now_wall_s: float) -> None:
        if now_wall_s == self._last_pump:
            return
        self._last_pump = now_wall_s
        self.network.poll()
        now_ns = self.network.now_ns()
        own_ms = vehicle_now_ms(self.own.telemetry, now_wall_s, self.speed)
        for name, peer in self.peers.items():
            nb = self.network.neighbours.get(name)
            if nb is None:
                continue
            peer.update(nb.get(Kind.STATE), nb.get(Kind.PHASE), now_wall_s, now_ns, own_ms,
                        self.speed)
            if peer.gone is None:
                if nb.lost_autopilot is not None:
                    peer.gone = f"its agent lost its autopilot ({nb.lost_autopilot})"
                elif nb.seen_alive and not nb.alive and peer.phase != "landed":
                    # (one that said it has landed and disarmed has left, not been lost)
                    peer.gone = "its agent left the network (its liveliness token is gone)"
            if peer.gone is not None:
                peer.fly_last_plan(now_ns, own_ms, self.speed)


class PeerLink:
    """Vehicle ``name`` as its agent announces it (see the module's text). ``origin_ned_m``
    is the local-frame origin the fleet gives it (its spawn point, or none): the
    announced world position less it is the telemetry's local position."""

    takeoff_ends_in_hold = False
    busy = False

    def __init__(self, name: str, sysid: int, autopilot: str, hub: PeerHub,
                 origin_ned_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.name = name
        self.sysid = sysid
        self.autopilot = autopilot
        self.hub = hub
        self.origin_ned_m = np.array(origin_ned_m, dtype=float)
        self.telemetry = Telemetry()
        self.telemetry.landed_source = "announced by its agent"
        self.phase = ""  # the neighbour's announced phase ("" before one came)
        self.t_start_ns = 0
        self.gone: str | None = None  # why its agent is gone, once it is
        self._state_seq = -1
        self._stamp_ns = 0
        #: the last state heard as it came (world NED position, not carried forward) and
        #: its stamp on the own vehicle's clock (ms; NaN before one came): what a measured
        #: separation pairs with the own vehicle's position at that instant
        self.heard_pos_ned_m = np.full(3, np.nan)
        self.heard_ms = np.nan
        self._last: tuple[Array, Array, int] | None = None  # a gone neighbour's last state
        hub.add(self)

    # --------------------------------------------------------------- the network's word
    def update(self, state: object, phase: object, now_wall_s: float, now_ns: int,
               own_ms: float, speed: float = 1.0) -> None:
        tel = self.telemetry
        if phase is not None:
            body = phase.body  # type: ignore[attr-defined]
            assert isinstance(body, Phase)
            self.phase, self.t_start_ns = body.phase, body.t_start_ns
        if state is None or self.gone is not None:
            return
        header, body = state.header, state.body  # type: ignore[attr-defined]
        assert isinstance(body, State)
        fresh = header.seq != self._state_seq
        if fresh:
            self._state_seq = header.seq
            tel.heartbeat_wall_s = tel.last_rx_wall_s = now_wall_s
            tel.armed = body.armed
            tel.mode = (Mode.OFFBOARD if body.offboard
                        else Mode.HOLD if body.in_air else Mode.OTHER)
            tel.mode_name = f"agent:{self.phase or '?'}"
            tel.landed_state = LandedState.IN_AIR if body.in_air else LandedState.ON_GROUND
            tel.pos_local_ned_m = np.array(body.pos_ned_m, dtype=float) - self.origin_ned_m
            tel.vel_ned_m_s = np.array(body.vel_ned_m_s, dtype=float)
            tel.yaw_rad = body.yaw_rad
            tel.healthy = True
            self._stamp_ns = header.stamp_ns
        # the state's stamp on the own vehicle's clock: its age now (in vehicle time),
        # back from own_ms
        age_ms = max(0.0, (now_ns - self._stamp_ns) * 1e-6) * speed
        tel.time_boot_ms = self.hub.own.telemetry.time_boot_ms
        tel.local_time_boot_ms = int(round(own_ms - age_ms))
        if fresh:
            self.heard_pos_ned_m = np.array(body.pos_ned_m, dtype=float)
            self.heard_ms = own_ms - age_ms

    def fly_last_plan(self, now_ns: int, own_ms: float, speed: float = 1.0) -> None:
        """The telemetry of a gone neighbour: where its last plan has it now (see the
        module's text), stamped now."""
        tel = self.telemetry
        if self._state_seq < 0:
            return  # never heard: nothing to keep clear of
        if self._last is None:
            self._last = (tel.pos_local_ned_m.copy(), np.nan_to_num(tel.vel_ned_m_s),
                          self._stamp_ns)
        p0, v0, t0 = self._last
        t = max(0.0, (now_ns - t0) * 1e-9) * speed  # vehicle seconds since its last state
        speed = float(np.linalg.norm(v0))
        if t <= LOST_COAST_S or speed == 0.0:
            pos, vel = p0 + v0 * min(t, LOST_COAST_S), v0 if t <= LOST_COAST_S else 0.0 * v0
        else:
            stop_s = speed / LOST_BRAKING_M_S2
            tb = min(t - LOST_COAST_S, stop_s)
            unit = v0 / speed
            pos = (p0 + v0 * LOST_COAST_S
                   + unit * (speed * tb - 0.5 * LOST_BRAKING_M_S2 * tb * tb))
            vel = unit * (speed - LOST_BRAKING_M_S2 * tb)
        tel.pos_local_ned_m = pos
        tel.vel_ned_m_s = vel
        tel.time_boot_ms = self.hub.own.telemetry.time_boot_ms
        tel.local_time_boot_ms = int(round(own_ms))

    # --------------------------------------------------------------- VehicleLink
    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def poll(self, now_wall_s: float) -> None:
        self.hub.pump(now_wall_s)

    def fileno(self) -> int | None:
        return None

    def send_heartbeat(self) -> None:
        pass

    def arm(self, arm: bool) -> PendingCommand:
        return _done("arm" if arm else "disarm")

    def set_mode(self, mode: Mode) -> PendingCommand:
        return _done(f"mode {mode.value}")

    def takeoff(self, alt_rel_m: float) -> PendingCommand:
        return _done("takeoff")

    def land(self) -> PendingCommand:
        return _done("land")

    def request_home(self) -> PendingCommand:
        return _done("home position")

    def wrong_autopilot(self) -> str | None:
        return None

    def request_streams(self) -> list[PendingCommand]:
        return []

    def fall_back_streams(self, refused: Sequence[PendingCommand]) -> list[str]:
        return []

    def missing_streams(self) -> list[str]:
        return []

    def readiness(self) -> str | None:
        return None

    def set_mode_before_arm(self) -> PendingCommand | None:
        return None

    def send_velocity(self, vel_ned_m_s: Sequence[float], yaw_rad: float) -> None:
        pass

    def local_origin_ned_m(self) -> Array | None:
        return self.origin_ned_m.copy()
