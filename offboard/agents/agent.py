"""One vehicle's agent: the service's fleet, commanding one vehicle, its neighbours heard.

:class:`Agent` flies vehicle ``name`` of a mission as ``offboard fly`` flies the whole
fleet, with the same loop, tick, planner, safety layer and recording
(:class:`~offboard.fleet.Fleet`), over a link to that vehicle's autopilot only. Every
other vehicle is a :class:`~offboard.agents.peer.PeerLink`: its state as its agent
announces it over the network (:class:`~offboard.agents.network.AgentNetwork`). The
agent sends its own vehicle's state at the planner's rate and its phase when it changes
(and every 0.1 s again, for a message lost).

**The sequence without a centre** (:class:`AgentSequencer`). Each agent takes its own
vehicle through the service's sequence and, at each step the fleet takes together,
announces it and waits until every neighbour has announced it too:

| step | announced when its vehicle is | waits for every neighbour to have announced |
|---|---|---|
| ready | streaming and able to arm | ``ready`` (up to ``ready_timeout_s``) |
| armed | armed | ``armed`` (30 s) |
| airborne | at the takeoff altitude | ``airborne`` (30 s) |
| mission | in offboard | ``mission`` (10 s), then the agreed start |
| holding | at the goal (the whole fleet's) | nothing: each agent lands its own |
| landing | landing | nothing |

A neighbour that announces ``failed``, or is lost (no state for the mission's
``link_timeout_s``, its liveliness token gone, its autopilot lost) before the mission
starts ends the agent's flight: its own vehicle holds and lands, as the service's safe
stop does (the rule: no fleet flies a mission that not every vehicle started). One lost
in the mission is flown round as a vehicle no one commands, on its last plan
(:mod:`offboard.agents.peer`), and the goal is judged on the others.

**The start.** The mission starts at one instant for every agent: each proposes a start
``START_LEAD_S`` (plus twice the delay budget) ahead when its vehicle is in offboard,
and all start at the latest proposal, which each knows once every neighbour has
announced the mission (phases are sent again every 0.1 s, so a lost one costs little).
Vehicles that started apart would meet one another hovering, at the start, where the
pair rule expects both to give way.

**Plans.** A planner that can decide for one vehicle (``dmpc``: ``bind_agent``) does:
its own vehicle's QP against the neighbours' plans as they sent them
(:class:`~offboard.agents.messages.Trajectory`, ``prediction``), each sampled at the
decision's instants on the agents' shared clock and at rest past its end; a neighbour
that has sent no plan yet is carried at its state's velocity for up to
:data:`STATE_REACH_S`, then at rest. A neighbour's plan of the same decision round as
the agent's own (stamped within :data:`SAME_ROUND_S` of it) is split about the pair's
midpoint; one of another round (lost, late) or a state alone is kept ``R`` off whole,
since its agent split another pair of plans. Each plan it commits is sent on. The reactive
planners (``nsb`` and the others) compute the whole fleet's velocities from the
neighbours' states and the agent flies its own.

**Delay.** A neighbour's state is ``age`` old when it is used (it is stamped at its
telemetry's sample); the tick carries it forward by its velocity for up to
``delay_budget_s``, two lost states and a vehicle's own telemetry's 0.1 s more, and
the safety filter's response time is
``delay_budget_s`` longer: every stopping distance it keeps allows for a neighbour that
reacts that much later.

**The separation bound** is judged on measurements, not on that estimate: each
neighbour's state as it came, against the agent's own vehicle's position at the state's
stamp (its own telemetry, kept for :data:`OWN_HISTORY_S`). A state carried 300 ms
forward is a guess by the neighbour's acceleration times 45 ms²; judged on it, a pair
2.26 m apart in truth read 2.16 m, under a 2.25 m bound. Measured, the least
separation is known as late as the delay, and is as exact as the telemetry.
"""

from __future__ import annotations

from bisect import bisect_right
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from offboard.agents.messages import PHASES, Kind, Phase, State, Trajectory
from offboard.agents.network import AgentNetwork
from offboard.agents.peer import PeerHub, PeerLink, vehicle_now_ms
from offboard.clock import WallClock
from offboard.fleet import Fleet, FleetError, FlightResult
from offboard.fleet.loop import FleetLoop
from offboard.fleet.safe_stop import SafeStop
from offboard.fleet.sequencer import Sequencer
from offboard.fleet.tick import Recorder
from offboard.link.base import Mode, VehicleLink
from offboard.mission import Mission
from offboard.planning.base import Planner
from offboard.safety.layer import SafetyLayer

__all__ = ["Agent", "AgentSequencer", "ANNOUNCED", "BARRIERS", "Picture", "sample"]

Array = NDArray[np.float64]

#: the phase an agent announces at each step of the sequence
ANNOUNCED = {"ready": "ready", "armed": "armed", "airborne": "airborne",
             "offboard": "mission", "goal": "holding", "landing": "landing"}
#: the steps at which an agent waits for its neighbours, with the wait's vehicle time
BARRIERS = {"armed": 30.0, "airborne": 30.0, "offboard": 10.0}
DEFAULT_DELAY_BUDGET_S = 0.1
PHASE_RESEND_S = 0.1  # the phase again, for one lost (a few dozen bytes)
START_LEAD_S = 1.0  # a proposed mission start is this far ahead (and twice the delay budget)
STATE_REACH_S = 1.0  # a neighbour with no plan yet: its state carried this long at most
SAME_ROUND_S = 0.25  # two plans stamped this close took over at one decision instant
OWN_HISTORY_S = 5.0  # the own vehicle's positions kept, to pair with neighbours' states
OWN_REACH_S = 0.2  # a neighbour's state newer than the own last: the own carried this far


@dataclass(frozen=True)
class Picture:
    """What the agent knew of its neighbours at its last pass, for a planner that may
    read it from another thread: the pass's vehicle time and network time, and each
    neighbour's plan (stamp, trajectory) and state (stamp, position, velocity)."""

    t_s: float
    now_ns: int
    speed: float
    plans: dict[int, tuple[int, Trajectory]] = field(default_factory=dict)
    states: dict[int, tuple[int, Array, Array]] = field(default_factory=dict)


def _finite(v: Array) -> Array:
    """``v`` with NaN (unknown) as 0, as ``np.nan_to_num``; ``v`` itself when it is all
    finite (the usual case, at a fraction of the cost: this runs at every pass)."""
    return v if np.isfinite(v).all() else np.nan_to_num(v)


def sample(traj: Trajectory, since_s: Array) -> Array:
    """(K, 6) a plan's position and velocity ``since_s`` seconds after its first sample
    (linear between samples; its first before it, at rest at its last past its end)."""
    n = len(traj.pos_ned_m)
    u = np.clip(np.asarray(since_s, dtype=float) / traj.dt_s, 0.0, None)
    k = np.minimum(np.floor(u).astype(int), n - 1)
    k1 = np.minimum(k + 1, n - 1)
    f = (u - k)[:, None]
    pos = traj.pos_ned_m[k] * (1.0 - f) + traj.pos_ned_m[k1] * f
    vel = traj.vel_ned_m_s[k] * (1.0 - f) + traj.vel_ned_m_s[k1] * f
    vel[u >= n - 1] = 0.0
    return np.concatenate([pos, vel], axis=1)


class AgentSequencer(Sequencer):
    """The service's sequence for the agent's own vehicle, met with the neighbours' at
    each step (see :mod:`offboard.agents.agent`)."""

    def __init__(self, loop: FleetLoop, landing: SafeStop, agent: Agent) -> None:
        super().__init__(loop, landing)
        self.agent = agent

    def reached(self, step: str) -> None:
        phase = ANNOUNCED[step]
        agent = self.agent
        start = 0
        if step == "offboard":  # the mission's start, proposed ahead
            lead_s = START_LEAD_S + 2.0 * agent.delay_budget_s
            start = agent.network.now_ns() + int(round(lead_s / self.loop.speed * 1e9))
        agent.announce(phase, start)
        if step == "ready":
            timeout = self.loop.mission.ready_timeout_s
        elif step in BARRIERS:
            timeout = BARRIERS[step]
        else:
            return
        rank = PHASES.index(phase)
        loop = self.loop

        def behind() -> list[int]:
            out = []
            for i, peer in self.agent.peers.items():
                if peer.phase == "failed":
                    raise FleetError(f"{peer.name}: its agent failed; this agent does not "
                                     f"go on without it")
                if loop.lost[i]:
                    continue  # (a loss before the mission has ended the flight already)
                if not peer.phase or PHASES.index(peer.phase) < rank:
                    out.append(i)
            return out

        loop.wait(f"every neighbour {phase}", lambda: not behind(), timeout,
                  wall_floor_s=max(5.0, timeout),
                  behind=lambda: [i for i in behind()])
        if step == "offboard":
            self._start_together(start)

    def _start_together(self, own_ns: int) -> None:
        """Wait for the agreed start: the latest of every agent's proposal, which each
        agent knows once every neighbour has announced the mission (each proposes a
        start ahead by more than the phase takes to arrive, so that all start at once)."""
        agent, loop = self.agent, self.loop
        peers = [p for i, p in agent.peers.items() if not loop.lost[i]]
        loop.wait("every neighbour's proposed start",
                  lambda: all(p.phase != "mission" or p.t_start_ns > 0 for p in peers), 10.0)
        agreed = max([own_ns] + [p.t_start_ns for p in peers if p.phase == "mission"])
        agent.start_ns = agreed
        late_s = (agent.network.now_ns() - agreed) * 1e-9
        if late_s > 0.0 and loop.recorder is not None:
            loop.recorder.phase(loop.wall.time_ns(), "offboard",
                                f"the agreed mission start was {late_s:.2f} s ago: starting now")
        loop.wait("the agreed mission start", lambda: agent.network.now_ns() >= agreed,
                  START_LEAD_S + 10.0)


class Agent:
    """The agent of vehicle ``name`` of ``mission`` (see the module's text): ``link`` is
    its autopilot's, ``network`` its end of the agents' network; ``clock``, ``speed``,
    ``recorder`` and ``planner`` as :class:`~offboard.fleet.Fleet`'s."""

    def __init__(self, mission: Mission, name: str, link: VehicleLink, network: AgentNetwork,
                 planner: Planner, recorder: Recorder | None = None,
                 clock: WallClock | None = None, speed: float = 1.0,
                 delay_budget_s: float = DEFAULT_DELAY_BUDGET_S,
                 enforce_budget: bool = False) -> None:
        names = [v.name for v in mission.vehicles]
        if name not in names:
            raise ValueError(f"no vehicle {name!r} in the mission (it has {', '.join(names)})")
        if delay_budget_s < 0.0:
            raise ValueError("the delay budget cannot be negative")
        self.mission = mission
        self.name = name
        self.index = me = names.index(name)
        self.network = network
        self.delay_budget_s = float(delay_budget_s)
        self.hub = PeerHub(network, link, speed)
        self.peers: dict[int, PeerLink] = {}
        links: list[VehicleLink] = []
        for v in mission.vehicles:
            if v.index == me:
                links.append(link)
                continue
            origin = v.spawn_ned_m if mission.frame == "spawn" else (0.0, 0.0, 0.0)
            peer = PeerLink(v.name, v.sysid, v.autopilot, self.hub, origin)
            self.peers[v.index] = peer
            links.append(peer)
        base = SafetyLayer.for_mission(mission)
        fp = replace(base.filter_params,
                     response_s=base.filter_params.response_s + self.delay_budget_s)
        s = mission.safety
        safety = SafetyLayer(tuple(names), s.v_max_m_s, s.max_setpoint_step_m_s,
                             s.max_fallbacks, s.d_safe_obstacle_m, s.d_safe_vehicle_m, fp,
                             s.evasion, s.liveness)
        self.fleet = Fleet(mission, links, planner, recorder=recorder, speed=speed, clock=clock,
                           enforce_budget=enforce_budget,
                           commanded=[i == me for i in range(len(names))],
                           clock_of=[i if i == me else me for i in range(len(names))],
                           sequencer=lambda loop, stop: AgentSequencer(loop, stop, self),
                           safety=safety)
        loop = self.fleet.loop
        # a neighbour's state is carried forward up to the budget and two lost states more,
        # on top of what its own telemetry's age may be (a vehicle's own, 0.1 s): a state
        # is stamped at its telemetry's sample
        est = loop.tick.fleet_estimator
        est.max_extrapolation_s = (est.max_extrapolation_s + self.delay_budget_s
                                   + 2.0 / mission.planner.rate_hz)
        loop.on_pass = self._on_pass
        self._own_track: deque[tuple[float, Array, Array]] = deque()  # (t, pos, vel)
        self._own_t: deque[float] = deque()  # ... and its instants alone, for a search
        self.fleet.metrics.separation_of = self.measured_separation
        self.phase = "connecting"
        self.t_start_ns = 0  # the mission start this agent proposes (0: none yet)
        self.start_ns = 0  # ... and the one agreed
        self._phase_sent_at = -np.inf
        self._state_due = -np.inf
        self.on_pass: Callable[[Agent], None] | None = None  # tests: after each pass
        self.picture = Picture(0.0, 0, speed)
        self._lost_said = False
        self._plans_out: list[tuple[float, float, Array]] = []
        self._last_plan: tuple[int, Trajectory] | None = None  # (stamp, plan) sent last
        self._plan_sent_at = -np.inf
        bind = getattr(planner, "bind_agent", None)
        # the neighbours' picture is taken at each pass for a planner that reads it
        self._pictured = bind is not None
        if bind is not None:  # its neighbours' plans read once they have come
            bind(me, self.others_plans, self._plan_out,
                 lag_s=self.delay_budget_s + 2.0 / mission.planner.rate_hz)

    @property
    def link(self) -> VehicleLink:
        return self.fleet.links[self.index]

    def announce(self, phase: str, t_start_ns: int | None = None) -> None:
        """Say ``phase`` to the neighbours now, and again every :data:`PHASE_RESEND_S`
        (with the mission start this agent proposes, if it has given one)."""
        if phase not in PHASES:
            raise ValueError(f"unknown phase {phase!r}")
        self.phase = phase
        if t_start_ns is not None:
            self.t_start_ns = t_start_ns
        self._phase_sent_at = self.fleet.loop.wall.monotonic_s()
        self.network.send_phase(Phase(phase, self.t_start_ns))

    # ------------------------------------------------------------------ plans
    def others_plans(self, t_s: float, times_s: Array,
                     round_t0_s: float = np.nan) -> tuple[Array, NDArray[np.bool_]]:
        """Every vehicle's plan at vehicle times ``times_s`` as last known (see the
        module's text): (V, K, 6) NED position and velocity, NaN where nothing is
        known and in the agent's own row; and which are not of the round whose plans
        took over at vehicle time ``round_t0_s`` (V,): a plan stamped more than
        :data:`SAME_ROUND_S` from it, or none but a state. (May run on the planner's
        thread: it reads the last pass's :class:`Picture` only.)"""
        pic = self.picture
        times = np.asarray(times_s, dtype=float)
        n = len(self.mission.vehicles)
        out = np.full((n, len(times), 6), np.nan)
        stale = np.zeros(n, dtype=bool)
        # each instant on the network's clock, seconds after the picture was taken
        after_s = (times - pic.t_s) / pic.speed
        round_ns = pic.now_ns + (round_t0_s - pic.t_s) / pic.speed * 1e9
        for j in self.peers:
            stale[j] = True
            if j in pic.plans:
                stamp, traj = pic.plans[j]
                out[j] = sample(traj, (pic.now_ns - stamp) * 1e-9 + after_s)
                stale[j] = not abs(stamp - round_ns) <= SAME_ROUND_S * 1e9
            elif j in pic.states:
                stamp, pos, vel = pic.states[j]
                ahead = np.clip((pic.now_ns - stamp) * 1e-9 + after_s, 0.0, STATE_REACH_S)
                out[j, :, :3] = pos[None] + vel[None] * ahead[:, None]
                out[j, :, 3:] = np.where((ahead < STATE_REACH_S)[:, None], vel[None], 0.0)
        return out, stale

    def _plan_out(self, t0_s: float, dt_s: float, track: Array) -> None:
        self._plans_out.append((t0_s, dt_s, track))  # sent at the next pass

    def _take_picture(self, t_s: float) -> None:
        net = self.network
        loop = self.fleet.loop
        speed = loop.speed
        own_now_ms = vehicle_now_ms(self.link.telemetry, loop.wall.monotonic_s(), speed)
        plans: dict[int, tuple[int, Trajectory]] = {}
        states: dict[int, tuple[int, Array, Array]] = {}
        for j, peer in self.peers.items():
            nb = net.neighbours.get(peer.name)
            if nb is None:
                continue
            if peer.gone is None:
                r = nb.get(Kind.PREDICTION)
                if r is not None and isinstance(r.body, Trajectory):
                    plans[j] = (r.header.stamp_ns, r.body)
            tel = peer.telemetry
            if tel.last_rx_wall_s > -np.inf:
                # its position's instant, from its age on the own vehicle's clock
                age_ms = own_now_ms - tel.local_time_boot_ms
                states[j] = (net.now_ns() - int(round(age_ms * 1e6 / speed)),
                             peer.origin_ned_m + tel.pos_local_ned_m,
                             _finite(tel.vel_ned_m_s))
        self.picture = Picture(t_s, net.now_ns(), speed, plans, states)

    def _send_plans(self, t_s: float) -> None:
        """The plans the planner committed since the last pass; the newest again every
        :data:`PHASE_RESEND_S` while the mission lasts (a plan lost costs its neighbours
        a decision against an older one)."""
        loop = self.fleet.loop
        speed = loop.speed
        out, self._plans_out = self._plans_out, []  # (appended by the planner's thread)
        now = loop.wall.monotonic_s()
        for t0_s, dt_s, track in out:
            stamp = self.network.now_ns() + int(round((t0_s - t_s) / speed * 1e9))
            self._last_plan = (stamp, Trajectory(dt_s / speed, track[:, :3], track[:, 3:]))
            self.network.send_prediction(self._last_plan[1], stamp)
            self._plan_sent_at = now
        if (not out and self._last_plan is not None and loop.phase == "mission"
                and now - self._plan_sent_at >= PHASE_RESEND_S / max(speed, 1e-9)):
            self.network.send_prediction(self._last_plan[1], self._last_plan[0])
            self._plan_sent_at = now

    # ------------------------------------------------------------------ separation
    def _keep_own(self) -> None:
        """The own vehicle's latest position, world NED, on the fleet's clock."""
        loop = self.fleet.loop
        tel = self.link.telemetry
        origin = loop.tick.origins_ned_m[self.index]
        if tel.local_time_boot_ms <= 0 or not np.all(np.isfinite(origin)):
            return
        t = loop.clock.one_to_fleet_s(self.index, tel.local_time_boot_ms)
        track = self._own_track
        if t != t or (track and t <= track[-1][0]):
            return
        pos = origin + tel.pos_local_ned_m
        if np.isfinite(pos).all():
            track.append((t, pos, _finite(tel.vel_ned_m_s)))
            self._own_t.append(t)
        while track and track[0][0] < t - OWN_HISTORY_S:
            track.popleft()
            self._own_t.popleft()

    def own_position_at(self, t_s: float) -> Array | None:
        """The own vehicle's position at fleet time ``t_s``: between its telemetry's
        samples, or carried by its velocity up to :data:`OWN_REACH_S` past the last;
        None outside that."""
        track = self._own_track
        if not track or t_s < track[0][0] or t_s > track[-1][0] + OWN_REACH_S:
            return None
        if t_s >= track[-1][0]:
            t, pos, vel = track[-1]
            return pos + vel * (t_s - t)
        k = bisect_right(self._own_t, t_s)  # track[k-1] at or before t_s, track[k] after
        (t0, p0, _), (t1, p1, _) = track[k - 1], track[k]
        return p0 + (p1 - p0) * ((t_s - t0) / (t1 - t0))

    def measured_separation(self, t_s: float, pos: Array, idx: NDArray[np.intp]) -> float:
        """The least distance from the own vehicle to neighbours ``idx`` (the airborne
        ones), each as its last state came, paired with the own vehicle's position at
        that state's stamp (see the module's text); inf where none pairs."""
        self._keep_own()
        if self.index not in idx:
            return np.inf
        clock = self.fleet.loop.clock
        best = np.inf
        for j in idx:
            peer = self.peers.get(int(j))
            if peer is None or peer.heard_ms != peer.heard_ms:
                continue
            own = self.own_position_at(clock.one_to_fleet_s(self.index, peer.heard_ms))
            if own is not None:
                best = min(best, float(np.linalg.norm(peer.heard_pos_ned_m - own)))
        return best

    # ------------------------------------------------------------------ each pass
    def _on_pass(self) -> None:
        loop = self.fleet.loop
        now = loop.wall.monotonic_s()
        self.hub.pump(now)  # (the peers' polls pump it; a gone one is not polled)
        if loop.clock.started:
            self._keep_own()
            t_v = loop.vehicle_time_s()
            if self._pictured:
                self._take_picture(t_v)
            if self._plans_out or self._last_plan is not None:
                self._send_plans(t_v)
        if loop.lost[self.index] and not self._lost_said:  # its own autopilot's link
            self._lost_said = True
            self.network.send_autopilot_lost(
                f"no frame from {self.name} for {loop.mission.link_timeout_s:g} s")
        if loop.phase in ("abort", "aborted", "refused") and self.phase != "failed":
            self.announce("failed")
        elif now - self._phase_sent_at >= PHASE_RESEND_S / max(loop.speed, 1e-9):
            self.announce(self.phase)
        t = loop.vehicle_time_s()
        origin = loop.tick.origins_ned_m[self.index]
        if t >= self._state_due and np.all(np.isfinite(origin)):
            period = 1.0 / loop.mission.planner.rate_hz
            self._state_due = max(self._state_due + period, t + 0.5 * period)
            tel = self.link.telemetry
            pos = origin + tel.pos_local_ned_m
            if np.isfinite(pos).all():
                vel = _finite(tel.vel_ned_m_s)
                yaw = tel.yaw_rad if np.isfinite(tel.yaw_rad) else 0.0
                # stamped at the instant the position describes (the schema's stamp):
                # the telemetry's sample, older than the vehicle's latest frame
                age_s = 0.0
                if tel.local_time_boot_ms > 0:
                    age_s = max(0.0, vehicle_now_ms(tel, now, loop.speed)
                                - tel.local_time_boot_ms) * 1e-3
                stamp = self.network.now_ns() - int(round(age_s / loop.speed * 1e9))
                self.network.send_state(State(
                    (float(pos[0]), float(pos[1]), float(pos[2])),
                    (float(vel[0]), float(vel[1]), float(vel[2])), float(yaw),
                    armed=tel.armed, in_air=tel.in_air, offboard=tel.mode == Mode.OFFBOARD),
                    stamp)
        if self.on_pass is not None:
            self.on_pass(self)

    def run(self) -> FlightResult:
        """Fly this agent's share of the mission; its vehicle is never left armed on
        purpose. The network is left (the liveliness token withdrawn) at the end."""
        try:
            result = self.fleet.run()
            self.announce("landed" if result.success else "failed")
            return result
        finally:
            self.network.close()
