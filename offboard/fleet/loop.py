"""The fleet's loop: one flight's shared state and the duties of every pass.

:meth:`FleetLoop.spin` waits for input on the injected clock, reads every link, sends
the service's heartbeats, checks link liveness (and, while setpoints stream, that each
vehicle is still in the mode the service put it in) and runs a tick
(:class:`~offboard.fleet.tick.TickPipeline`: observe -> estimate -> plan -> safety ->
send -> record, then the metrics) on a fixed schedule of vehicle time. The live view is
fed separately, four times a second of wall time, in every phase.

:meth:`FleetLoop.wait` spins until a condition holds, with a timeout in vehicle time;
the sequencer (:mod:`offboard.fleet.sequencer`) and the safe stop
(:mod:`offboard.fleet.safe_stop`) drive the flight through it and through the state kept
here: the phase, the result, the lost and released vehicles, what the tick streams.

The loop commands the vehicles of ``commanded`` (all of them, unless told otherwise). An
agent (:mod:`offboard.agents`) commands its own vehicle only; its other links are its
neighbours, heard over the network: their states go into every tick, they are sent
nothing, and one lost in the mission (its agent gone) is flown round as a vehicle no one
commands, while before the mission it ends the flight as a lost vehicle does.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from offboard.clock import WallClock
from offboard.estimation.world import WorldEstimator
from offboard.fleet.clock import FleetClock
from offboard.fleet.errors import FleetError, LeftOffboard, StopRequested
from offboard.fleet.metrics import FlightMetrics
from offboard.fleet.result import FlightResult
from offboard.fleet.tick import Recorder, TickPipeline
from offboard.fleet.view import FleetSnapshot, VehicleView
from offboard.link.base import (
    CommandError,
    LandedState,
    LinkLost,
    Mode,
    PendingCommand,
    VehicleLink,
)
from offboard.mission import Mission
from offboard.safety.layer import SafetyLayer

__all__ = ["FleetLoop"]

_LANDED_NAMES = {LandedState.UNDEFINED: "?", LandedState.ON_GROUND: "on ground",
                 LandedState.IN_AIR: "in air", LandedState.TAKEOFF: "taking off",
                 LandedState.LANDING: "landing"}


class FleetLoop:
    """The loop of one flight of ``links`` (one per mission vehicle, in order).

    ``wall`` is the wall clock; ``speed`` is how fast the vehicles' time runs against it
    (a simulator's ``--speed``), which scales the wall-time timeouts. The tick pipeline
    is built here, on the fleet's ``lost`` array, with ``safety``, ``metrics`` and
    ``world_estimator``.
    """

    HEARTBEAT_PERIOD_S = 1.0
    VIEW_PERIOD_S = 0.25
    # the phases in which a neighbour lost (not commanded here) does not end the flight
    FLY_ROUND_LOST_IN = ("mission", "spread", "unreachable", "hold", "land", "abort",
                         "aborted", "done")

    def __init__(self, mission: Mission, links: Sequence[VehicleLink], wall: WallClock,
                 speed: float, recorder: Recorder | None, safety: SafetyLayer,
                 metrics: FlightMetrics, world_estimator: WorldEstimator, planner_name: str,
                 on_update: Callable[[FleetSnapshot], None] | None = None,
                 commanded: Sequence[bool] | None = None,
                 clock_of: Sequence[int] | None = None) -> None:
        self.mission = mission
        self.links = list(links)
        self.recorder = recorder
        self.speed = speed
        self.wall = wall
        self.clock = FleetClock(self.wall, self.links, clock_of)
        self._on_update = on_update
        self.view_error = ""  # why the view was turned off, if it failed
        self.n = len(self.links)
        self.names = tuple(v.name for v in mission.vehicles)
        self.phase = "init"
        self.result = FlightResult(False, "not flown")
        self.safety = safety
        self.metrics = metrics
        self.slots = mission.final_slots_ned_m()
        self.stop_requested = False
        self.lost = np.zeros(self.n, dtype=bool)
        self.commanded = (np.ones(self.n, dtype=bool) if commanded is None
                          else np.array(commanded, dtype=bool))
        if self.commanded.shape != (self.n,) or not self.commanded.any():
            raise ValueError("the loop must command at least one of its vehicles")
        # after every pass (an agent announces its state to its neighbours here)
        self.on_pass: Callable[[], None] | None = None
        # vehicles that left offboard in the mission: sent nothing more (but heartbeats)
        self.released = np.zeros(self.n, dtype=bool)
        self.last_state: list[str] = [""] * self.n  # a lost vehicle's last known state
        self.tick = TickPipeline(self.names, self.links, self.clock, self.wall,
                                 world_estimator, safety, metrics, self.lost, recorder,
                                 planner_name)
        self.streaming = False  # whether a tick runs (and setpoints go out)
        self.stream_mode = "zero"  # "zero" | "plan" | "spread"
        self.mission_t0 = math.nan  # vehicle time the mission phase began
        self.mission_end_t = math.nan  # ... and ended (its goal, or the stop)
        self._hb_due: list[float] | None = None  # when each link's next heartbeat goes out
        self._last_view = -math.inf
        self._next_tick_t = -math.inf
        self._poll_started = 0.0
        self._t_cache: float | None = None

    # ------------------------------------------------------------------ state
    def set_phase(self, phase: str, detail: str = "") -> None:
        self.phase = phase
        if self.recorder is not None:
            self.recorder.phase(self.wall.time_ns(), phase, detail)
        self.update_view(force=True)

    def vehicle_time_s(self) -> float:
        """Fleet vehicle time, computed once per pass of the loop."""
        if self._t_cache is None:
            self._t_cache = self.clock.vehicle_s(~self.lost)
        return self._t_cache

    def wall_timeout(self, vehicle_s: float) -> float:
        return vehicle_s / self.speed

    # ------------------------------------------------------------------ the loop
    def spin(self, timeout_wall_s: float = 0.005) -> None:
        """One pass of every duty; waits up to ``timeout_wall_s`` for input first.

        Only the links with input (when the clock can tell) or a command waiting for its
        ACK are read. Each link's heartbeat goes out once a second, the links staggered
        over the second so that no pass sends them all.
        """
        fds = [lk.fileno() for lk in self.links]
        readable = self.wall.wait(timeout_wall_s, [fd for fd in fds if fd is not None])
        now = self.wall.monotonic_s()
        self._poll_started = self.wall.perf_s()  # a tick's latency counts from telemetry in
        ready = None if readable is None else set(readable)
        for i, link in enumerate(self.links):
            if not self.lost[i] and (ready is None or fds[i] is None or fds[i] in ready
                                     or link.busy):
                link.poll(now)
        self._t_cache = None
        self.clock.observe()
        if self._hb_due is None:
            step = self.HEARTBEAT_PERIOD_S / self.n
            self._hb_due = [now + k * step for k in range(self.n)]
            self._hb_due[0] = now
        for i, link in enumerate(self.links):
            if now >= self._hb_due[i]:
                nxt = self._hb_due[i] + self.HEARTBEAT_PERIOD_S
                self._hb_due[i] = nxt if nxt > now else now + self.HEARTBEAT_PERIOD_S
                if not self.lost[i]:
                    link.send_heartbeat()
        self._check_links(now)
        if self.phase in ("prestream", "mission", "spread"):
            self._check_offboard()
        t = self.vehicle_time_s()
        if self.streaming and t >= self._next_tick_t - 1e-4:
            # a fixed schedule in vehicle time: telemetry stamps are whole milliseconds, so
            # "t - last >= period" would reject exact steps by rounding and drift late
            period = 1.0 / self.mission.planner.rate_hz
            self._next_tick_t = max(self._next_tick_t + period, t + 0.5 * period)
            self.tick.run(t, self.stream_mode == "plan", self._poll_started,
                          spread=self.stream_mode == "spread")
        if self.on_pass is not None:
            self.on_pass()
        if now - self._last_view >= self.VIEW_PERIOD_S:
            self.update_view()
        if self.stop_requested:
            raise StopRequested("stop requested (Ctrl-C)")

    def describe(self, i: int) -> str:
        """Vehicle ``i``'s state in a message: armed, landed state, mode, where it is."""
        tel = self.links[i].telemetry
        if tel.last_rx_wall_s == -math.inf:
            return "(nothing received from it)"
        last = self.tick.last_fleet
        pos = last.pos_ned_m[i] if last is not None else None
        where = ("" if pos is None or not np.all(np.isfinite(pos))
                 else f", at {pos[0]:.1f} {pos[1]:.1f} {pos[2]:.1f} m NED")
        height = tel.home_local_ned_m[2] - tel.pos_local_ned_m[2]
        if math.isfinite(height):
            where += f", {height:.2f} m above home"
        return (f"{'armed' if tel.armed else 'disarmed'}, "
                f"{_LANDED_NAMES[tel.landed_state]}, mode {tel.mode_name}{where}")

    def _check_links(self, now: float) -> None:
        """A vehicle is lost when no valid frame of it came for ``link_timeout_s`` (wall time
        at the vehicles' speed). Any frame counts (telemetry streams at tens of Hz), so
        packet loss alone does not end a flight; a vehicle that sends only heartbeats is
        judged on those."""
        timeout = max(self.wall_timeout(self.mission.link_timeout_s), 0.5)
        for i, link in enumerate(self.links):
            last = link.telemetry.last_rx_wall_s
            if self.lost[i] or last == -math.inf:
                continue
            gone: str | None = getattr(link, "gone", None)  # a neighbour's agent left
            if gone is None and now - last <= timeout:
                continue
            self.lost[i] = True
            self._t_cache = None
            self.last_state[i] = self.describe(i)
            self.result.lost_vehicles.append(link.name)
            why = (f"{link.name}: link lost (no valid frame for {timeout:.1f} s; last known: "
                   f"{self.last_state[i]})" if gone is None
                   else f"{link.name}: {gone} (last known: {self.last_state[i]})")
            if self.commanded[i] or self.phase not in self.FLY_ROUND_LOST_IN:
                raise LinkLost(why)
            if self.recorder is not None:
                self.recorder.phase(self.wall.time_ns(), self.phase,
                                    why + "; flown round as a vehicle no one commands")

    def _check_offboard(self) -> None:
        """A vehicle that leaves offboard in the mission (or, before it, the mode its
        takeoff ended in) was switched by its pilot or by its autopilot's own failsafe:
        whoever did it flies it now, so the service sends it nothing more (no setpoint,
        no mode, no landing) and lands the rest; it is reported, and counted as left
        armed while it is."""
        for i, lk in enumerate(self.links):
            if self.lost[i] or self.released[i] or not self.commanded[i]:
                continue
            if not lk.telemetry.armed:  # a kill switch, or the autopilot's own disarm
                self.released[i] = True
                raise LeftOffboard(f"{lk.name}: disarmed in the {self.phase} "
                                   f"({self.describe(i)}); the service lands the others")
            mission = self.phase in ("mission", "spread")
            expected = (Mode.OFFBOARD if mission or not lk.takeoff_ends_in_hold
                        else Mode.HOLD)  # (ArduPilot takes off in GUIDED, our OFFBOARD)
            if lk.telemetry.mode == expected:
                continue
            self.released[i] = True
            left = "offboard" if mission else "its hold before offboard"
            raise LeftOffboard(f"{lk.name}: left {left} for mode {lk.telemetry.mode_name} "
                               f"({self.describe(i)}); the service sends it nothing more "
                               f"and lands the others")

    # ------------------------------------------------------------------ waiting
    def wait(self, what: str, done: Callable[[], bool], timeout_vehicle_s: float,
             wall_floor_s: float = 5.0, behind: Callable[[], list[int]] | None = None) -> None:
        """Spin until ``done()``; the timeout is in vehicle time, with a wall-time floor.
        ``behind`` gives the vehicles not there yet, which a timeout names with their state."""
        t0 = self.vehicle_time_s()
        w0 = self.wall.monotonic_s()
        wall_limit = self.wall_timeout(timeout_vehicle_s) + wall_floor_s
        while not done():
            self.spin()
            late = None
            if (self.vehicle_time_s() - t0 > timeout_vehicle_s
                    and self.wall.monotonic_s() - w0 > self.wall_timeout(timeout_vehicle_s)):
                late = f"timed out after {timeout_vehicle_s:.0f} s waiting for {what}"
            elif self.wall.monotonic_s() - w0 > wall_limit:
                late = f"timed out waiting for {what} ({wall_limit:.0f} s wall)"
            if late is not None:
                if behind is not None:
                    late += ": " + "; ".join(
                        f"{self.links[i].name} {self.describe(i)}" for i in behind())
                raise FleetError(late)

    def command_all(self, what: str, send: Callable[[VehicleLink], PendingCommand]) -> None:
        """Send to every reachable vehicle and wait for every ACK; raise on any refusal."""
        idx = [i for i in range(self.n) if not self.lost[i] and self.commanded[i]]
        pending = [(i, send(self.links[i])) for i in idx]
        self.wait(what, lambda: all(pc.done for _, pc in pending), 10.0, wall_floor_s=5.0)
        errors = [pc.error for _, pc in pending if pc.error]
        if errors:
            raise CommandError("; ".join(e for e in errors if e))

    # ------------------------------------------------------------------ the live view
    def update_view(self, force: bool = False, outcome: str = "") -> None:
        if self._on_update is None:
            return
        now = self.wall.monotonic_s()
        if not force and now - self._last_view < self.VIEW_PERIOD_S:
            return
        self._last_view = now
        if self.clock.started and not np.all(np.isnan(self.tick.origins_ned_m)):
            pos = self.tick.positions(self.vehicle_time_s())
        else:
            pos = np.full((self.n, 3), np.nan)
        views = []
        for i, link in enumerate(self.links):
            tel = link.telemetry
            p = pos[i]
            views.append(VehicleView(
                link.name, tel.mode_name, tel.armed, (float(p[0]), float(p[1]), float(p[2])),
                float(np.linalg.norm(p - self.slots[i])), bool(self.lost[i]),
                _LANDED_NAMES[tel.landed_state]
                + ("" if tel.landed_reported else " (derived)"),
                tel.last_status_text))
        t = self.vehicle_time_s() if self.clock.started else math.nan
        if not math.isnan(self.mission_t0):
            t -= self.mission_t0
        m = self.metrics
        try:
            self._on_update(FleetSnapshot(self.phase, t, tuple(views), m.min_separation_m,
                                          m.min_obstacle_clearance_m, m.formation_error_m,
                                          outcome=outcome,
                                          fallbacks=self.safety.guard.stats.fallbacks))
        except Exception as exc:  # a display never stops the flight or its safe stop
            self._on_update = None
            self.view_error = f"{type(exc).__name__}: {exc}"
