"""The fleet: the loop and the mission sequence, around the tick pipeline.

The loop (:meth:`Fleet.spin`) waits for input on the injected clock, reads every link,
sends the service's heartbeats, checks link liveness and, while setpoints stream, runs a
tick (:class:`~offboard.fleet.tick.TickPipeline`: observe -> estimate -> plan -> safety
-> send -> record, then the metrics) on a fixed schedule of vehicle time. The live view
is fed separately, four times a second of wall time, in every phase.

Sequencing (:meth:`Fleet.run`) is all or nothing: connect, wait for health, arm, take
off, pre-stream setpoints, enter offboard, run the mission, hold, land, disarm. If any
step fails for any vehicle, if a link is lost, if the planner faults or if the user
presses Ctrl-C, every airborne vehicle is put in Hold and landed, and every armed
vehicle on the ground is disarmed. A fleet in which a vehicle is already armed or
flying is refused before any command is sent, and left as it was.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from offboard.clock import SystemClock, WallClock
from offboard.domain import Goal, Route, World
from offboard.estimation import DeclaredWorld
from offboard.estimation.tracker import Tracker
from offboard.estimation.world import TrackedWorld, WorldEstimator
from offboard.fleet.clock import FleetClock
from offboard.fleet.errors import FleetError, LeftOffboard, StopRequested, TakeoverRefused
from offboard.fleet.metrics import FlightMetrics
from offboard.fleet.result import ArmedReport, FlightResult
from offboard.fleet.tick import Recorder, TickInputs, TickPipeline
from offboard.fleet.view import FleetSnapshot, VehicleView
from offboard.link.base import CommandError, LinkLost, Mode, PendingCommand, VehicleLink
from offboard.link.flavours import AUTOPILOT_NAMES
from offboard.mission import Mission, RouteConfig
from offboard.planning.base import Planner
from offboard.safety.layer import SafetyLayer
from offboard.safety.runner import InlineRunner, PlannerFault, PlannerRunner

__all__ = ["Fleet", "FlightResult", "ArmedReport", "TickInputs", "StopRequested", "FleetError",
           "TakeoverRefused", "LeftOffboard", "mission_world"]

Array = NDArray[np.float64]

_LANDED_NAMES = {0: "?", 1: "on ground", 2: "in air", 3: "taking off", 4: "landing"}
_RETRY_ARM_RESULTS = (1, 4)  # TEMPORARILY_REJECTED, FAILED: not ready yet
# A takeoff is over when the vehicle is in the air this close below the takeoff altitude
# (above home, in its own estimate): where the autopilot does not say so itself ...
TAKEOFF_HEIGHT_TOLERANCE_M = 0.3
# ... and where it does (it left its TAKEOFF mode for HOLD): PX4's NAV_MC_ALT_RAD
# default (0.8 m) and a margin for the estimate's drift in hover
TAKEOFF_HOLD_TOLERANCE_M = 1.0


def _route(r: RouteConfig) -> Route:
    return Route(np.array(r.waypoints_ned_m, dtype=float),
                 None if r.times_s is None else np.array(r.times_s, dtype=float))


def mission_world(mission: Mission) -> World:
    """The static part of the world a planner sees, from the mission."""
    if mission.goal.centre is not None:
        goal = Goal(mission.goal.radius_m, centre=_route(mission.goal.centre))
    else:
        goal = Goal(mission.goal.radius_m, vehicles=tuple(
            _route(v.route) for v in mission.vehicles if v.route is not None))
    s = mission.safety
    return World(obstacles=(), goal=goal, formation_offsets_ned_m=mission.offsets_array,
                 v_max_m_s=s.v_max_m_s, d_safe_obstacle_m=s.d_safe_obstacle_m,
                 d_safe_vehicle_m=s.d_safe_vehicle_m, no_fly_zones=mission.no_fly_zones,
                 terrain=mission.terrain)


def world_estimator_for(mission: Mission) -> WorldEstimator:
    """The mission's declared obstacles, with the tracks of what the vehicles sense beside
    them unless the mission turns tracking off."""
    declared = DeclaredWorld(mission_world(mission), mission.known_obstacles)
    if mission.tracking is None:
        return declared
    return TrackedWorld(declared, Tracker(mission.tracking))


class Fleet:
    """Sequences ``links`` (one per mission vehicle, in order) through ``mission``.

    ``clock`` is the wall clock (:class:`~offboard.clock.SystemClock` by default; the
    lockstep harness passes one that steps the simulation). ``speed`` is how fast the
    vehicles' time runs against it (a simulator's ``--speed``); it scales the wall-time
    timeouts. ``world_estimator`` replaces the declared-obstacle world.
    """

    HEARTBEAT_PERIOD_S = 1.0
    ARM_RETRY_S = 1.0  # vehicle time between arm attempts while the vehicle is not ready
    VIEW_PERIOD_S = 0.25

    def __init__(self, mission: Mission, links: Sequence[VehicleLink], planner: Planner,
                 recorder: Recorder | None = None, speed: float = 1.0,
                 clock: WallClock | None = None,
                 on_update: Callable[[FleetSnapshot], None] | None = None,
                 world_estimator: WorldEstimator | None = None) -> None:
        if len(links) != len(mission.vehicles):
            raise ValueError("one link per mission vehicle")
        self.mission = mission
        self.links = list(links)
        self.planner = planner
        self.recorder = recorder
        self.speed = speed
        self.wall: WallClock = clock if clock is not None else SystemClock()
        self.clock = FleetClock(self.wall, self.links)
        self._on_update = on_update
        self.view_error = ""  # why the view was turned off, if it failed
        self.n = len(self.links)
        self.names = tuple(v.name for v in mission.vehicles)
        self.phase = "init"
        self.result = FlightResult(False, "not flown")
        self.safety = SafetyLayer.for_mission(mission)
        self.guard = self.safety.guard
        self.metrics = FlightMetrics(mission)
        self.slots = mission.final_slots_ned_m()
        self._stop = False
        self._lost = np.zeros(self.n, dtype=bool)
        # vehicles that left offboard in the mission: sent nothing more (but heartbeats)
        self._released = np.zeros(self.n, dtype=bool)
        self._last_state: list[str] = [""] * self.n
        self.tick = TickPipeline(
            self.names, self.links, self.clock, self.wall,
            world_estimator if world_estimator is not None else world_estimator_for(mission),
            self.safety, self.metrics, self._lost, recorder, planner.name)
        self._hb_due: list[float] | None = None  # when each link's next heartbeat goes out
        self._last_view = -math.inf
        self._streaming = False
        self._stream_mode = "zero"  # "zero" | "plan" | "spread"
        self._next_tick_t = -math.inf
        self._mission_t0 = math.nan
        self._mission_end_t = math.nan
        self._poll_started = 0.0
        self._t_cache: float | None = None
        self._refused_streams: dict[str, list[str]] = {}

    # ------------------------------------------------------------------ control
    def request_stop(self) -> None:
        """Ask for a safe stop (Hold, land, disarm). Safe to call from a signal handler."""
        self._stop = True

    def _set_phase(self, phase: str, detail: str = "") -> None:
        self.phase = phase
        if self.recorder is not None:
            self.recorder.phase(self.wall.time_ns(), phase, detail)
        self._update_view(force=True)

    def vehicle_time_s(self) -> float:
        """Fleet vehicle time, computed once per pass of the loop."""
        if self._t_cache is None:
            self._t_cache = self.clock.vehicle_s(~self._lost)
        return self._t_cache

    def _wall_timeout(self, vehicle_s: float) -> float:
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
            if not self._lost[i] and (ready is None or fds[i] is None or fds[i] in ready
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
                if not self._lost[i]:
                    link.send_heartbeat()
        self._check_links(now)
        if self.phase in ("prestream", "mission", "spread"):
            self._check_offboard()
        t = self.vehicle_time_s()
        if self._streaming and t >= self._next_tick_t - 1e-4:
            # a fixed schedule in vehicle time: telemetry stamps are whole milliseconds, so
            # "t - last >= period" would reject exact steps by rounding and drift late
            period = 1.0 / self.mission.planner.rate_hz
            self._next_tick_t = max(self._next_tick_t + period, t + 0.5 * period)
            self.tick.run(t, self._stream_mode == "plan", self._poll_started,
                          spread=self._stream_mode == "spread")
        if now - self._last_view >= self.VIEW_PERIOD_S:
            self._update_view()
        if self._stop:
            raise StopRequested("stop requested (Ctrl-C)")

    def _describe(self, i: int) -> str:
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
                f"{_LANDED_NAMES.get(tel.landed_state, '?')}, mode {tel.mode_name}{where}")

    def _check_links(self, now: float) -> None:
        """A vehicle is lost when no valid frame of it came for ``link_timeout_s`` (wall time
        at the vehicles' speed). Any frame counts (telemetry streams at tens of Hz), so
        packet loss alone does not end a flight; a vehicle that sends only heartbeats is
        judged on those."""
        timeout = max(self._wall_timeout(self.mission.link_timeout_s), 0.5)
        for i, link in enumerate(self.links):
            last = link.telemetry.last_rx_wall_s
            if self._lost[i] or last == -math.inf:
                continue
            if now - last > timeout:
                self._lost[i] = True
                self._t_cache = None
                self._last_state[i] = self._describe(i)
                self.result.lost_vehicles.append(link.name)
                raise LinkLost(f"{link.name}: link lost (no valid frame for {timeout:.1f} s; "
                               f"last known: {self._last_state[i]})")

    def _check_offboard(self) -> None:
        """A vehicle that leaves offboard in the mission (or, before it, the mode its
        takeoff ended in) was switched by its pilot or by its autopilot's own failsafe:
        whoever did it flies it now, so the service sends it nothing more (no setpoint,
        no mode, no landing) and lands the rest; it is reported, and counted as left
        armed while it is."""
        for i, lk in enumerate(self.links):
            if self._lost[i] or self._released[i]:
                continue
            if not lk.telemetry.armed:  # a kill switch, or the autopilot's own disarm
                self._released[i] = True
                raise LeftOffboard(f"{lk.name}: disarmed in the {self.phase} "
                                   f"({self._describe(i)}); the service lands the others")
            mission = self.phase in ("mission", "spread")
            expected = (Mode.OFFBOARD if mission or not lk.takeoff_ends_in_hold
                        else Mode.HOLD)  # (ArduPilot takes off in GUIDED, our OFFBOARD)
            if lk.telemetry.mode == expected:
                continue
            self._released[i] = True
            left = "offboard" if mission else "its hold before offboard"
            raise LeftOffboard(f"{lk.name}: left {left} for mode {lk.telemetry.mode_name} "
                               f"({self._describe(i)}); the service sends it nothing more "
                               f"and lands the others")

    def _wait(self, what: str, done: Callable[[], bool], timeout_vehicle_s: float,
              wall_floor_s: float = 5.0, behind: Callable[[], list[int]] | None = None) -> None:
        """Spin until ``done()``; the timeout is in vehicle time, with a wall-time floor.
        ``behind`` gives the vehicles not there yet, which a timeout names with their state."""
        t0 = self.vehicle_time_s()
        w0 = self.wall.monotonic_s()
        wall_limit = self._wall_timeout(timeout_vehicle_s) + wall_floor_s
        while not done():
            self.spin()
            late = None
            if (self.vehicle_time_s() - t0 > timeout_vehicle_s
                    and self.wall.monotonic_s() - w0 > self._wall_timeout(timeout_vehicle_s)):
                late = f"timed out after {timeout_vehicle_s:.0f} s waiting for {what}"
            elif self.wall.monotonic_s() - w0 > wall_limit:
                late = f"timed out waiting for {what} ({wall_limit:.0f} s wall)"
            if late is not None:
                if behind is not None:
                    late += ": " + "; ".join(
                        f"{self.links[i].name} {self._describe(i)}" for i in behind())
                raise FleetError(late)

    def _command_all(self, what: str, send: Callable[[VehicleLink], PendingCommand]) -> None:
        """Send to every reachable vehicle and wait for every ACK; raise on any refusal."""
        idx = [i for i in range(self.n) if not self._lost[i]]
        pending = [(i, send(self.links[i])) for i in idx]
        self._wait(what, lambda: all(pc.done for _, pc in pending), 10.0, wall_floor_s=5.0)
        errors = [pc.error for _, pc in pending if pc.error]
        if errors:
            raise CommandError("; ".join(e for e in errors if e))

    # ------------------------------------------------------------------ the frame
    def _resolve_frame(self) -> None:
        if self.mission.frame == "spawn":
            self.tick.origins_ned_m[:] = [v.spawn_ned_m for v in self.mission.vehicles]
            return
        pend = {i: self.links[i].request_home() for i in range(self.n)}
        asked = {"at": self.wall.monotonic_s()}

        def have_all() -> bool:
            missing = [i for i in range(self.n) if self.links[i].local_origin_ned_m() is None]
            if not missing:
                return True
            for i in missing:
                if pend[i].error:
                    raise CommandError(pend[i].error)
            # an ACKed request whose HOME_POSITION was lost on the way: ask again
            if self.wall.monotonic_s() - asked["at"] >= max(self._wall_timeout(1.0), 0.2):
                asked["at"] = self.wall.monotonic_s()
                for i in missing:
                    if pend[i].done:
                        pend[i] = self.links[i].request_home()
            return False

        self._wait("HOME_POSITION from every vehicle", have_all, 20.0)
        for i in range(self.n):
            origin = self.links[i].local_origin_ned_m()
            assert origin is not None
            self.tick.origins_ned_m[i] = origin

    # ------------------------------------------------------------------ the live view
    def _update_view(self, force: bool = False, outcome: str = "") -> None:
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
                float(np.linalg.norm(p - self.slots[i])), bool(self._lost[i]),
                _LANDED_NAMES.get(tel.landed_state, "?")
                + ("" if tel.landed_reported else " (derived)"),
                tel.last_status_text))
        t = self.vehicle_time_s() if self.clock.started else math.nan
        if not math.isnan(self._mission_t0):
            t -= self._mission_t0
        m = self.metrics
        try:
            self._on_update(FleetSnapshot(self.phase, t, tuple(views), m.min_separation_m,
                                          m.min_obstacle_clearance_m, m.formation_error_m,
                                          outcome=outcome,
                                          fallbacks=self.guard.stats.fallbacks))
        except Exception as exc:  # a display never stops the flight or its safe stop
            self._on_update = None
            self.view_error = f"{type(exc).__name__}: {exc}"

    # ------------------------------------------------------------------ sequence
    def run(self) -> FlightResult:
        """Fly the mission. Returns the result; never leaves a vehicle armed on purpose."""
        opened: list[VehicleLink] = []
        self.result = FlightResult(True, "")
        touched = True
        try:
            try:
                for link in self.links:
                    link.open()
                    opened.append(link)
            except OSError as exc:
                raise FleetError(str(exc)) from exc
            runner = PlannerRunner if self.wall.real_time else InlineRunner
            self.tick.runner = runner(self.planner, self.mission.planner.budget_s,
                                      self.wall.perf_s)
            self._sequence()
            if self.result.success:
                self.result.reason = "mission complete: every vehicle reached the goal and landed"
            else:  # ended by the planner (goal unreachable): landed all the same
                self.result.reason += "; every vehicle held, landed and disarmed"
        except TakeoverRefused as exc:
            touched = False  # nothing was sent to any vehicle, and nothing will be
            self.result.fail(str(exc))
            self._set_phase("refused", str(exc))
        except (FleetError, CommandError, LinkLost, StopRequested, PlannerFault) as exc:
            self.result.fail(str(exc))
            if opened:
                self._safe_stop()
        except Exception as exc:  # a bug must not leave vehicles flying
            self.result.fail(f"internal error: {type(exc).__name__}: {exc}")
            if opened:
                self._safe_stop()
        finally:
            self._streaming = False
            if self.tick.runner is not None:
                left = self.tick.runner.close()
                if left is not None:
                    self.result.planner_left_running = left
            self._report_armed(touched)
            for link in opened:
                link.close()
            self._finish()
        return self.result

    def _report_armed(self, touched: bool) -> None:
        for i, lk in enumerate(self.links):
            if self._lost[i]:
                if "armed," in self._last_state[i] and "disarmed" not in self._last_state[i]:
                    self.result.left_armed.append(ArmedReport(
                        lk.name, True, f"link lost; last known: {self._last_state[i]}"))
            elif lk.telemetry.armed:
                why = "" if touched else "armed before the service connected; not touched: "
                if self._released[i]:
                    why = "left offboard, flown by its pilot or autopilot; not touched since: "
                self.result.left_armed.append(ArmedReport(lk.name, False,
                                                          why + self._describe(i)))

    def _check_identity(self) -> None:
        """Refuse, before any command, a vehicle whose HEARTBEAT names another autopilot
        than its mission flavour, and a fleet with a vehicle already armed or flying."""
        wrong = []
        for lk in self.links:
            got = lk.telemetry.autopilot_id
            if got != lk.autopilot_id:
                wrong.append(f"{lk.name} (system id {lk.sysid}): its HEARTBEAT says autopilot "
                             f"{AUTOPILOT_NAMES.get(got, got)} ({got}), the mission says "
                             f"{lk.autopilot} ({lk.autopilot_id})")
        if wrong:
            raise TakeoverRefused("; ".join(wrong) + "; refusing to fly (no command was sent)")
        busy = [lk.name for lk in self.links if lk.telemetry.armed or lk.telemetry.in_air]
        if busy:
            raise TakeoverRefused(f"{', '.join(busy)}: already armed or flying; refusing to "
                                  f"take over (no command was sent)")

    def _negotiate_streams(self) -> None:
        """Ask every vehicle for the telemetry the fleet reads (SET_MESSAGE_INTERVAL, and
        REQUEST_DATA_STREAM where that is refused). That each required message comes is
        part of readiness (an autopilot may hold some back until its estimator has an
        origin, as ArduPilot does LOCAL_POSITION_NED)."""
        pending = [(lk, lk.request_streams()) for lk in self.links]
        # one request at a time per link (an ACK names only the command), each done when
        # ACKed or after its last retry (MavlinkLink: 20 x 0.3 s): on a lossy link that
        # can take a while, and it always ends
        self._wait("the telemetry requests to be answered",
                   lambda: all(pc.done for _, pcs in pending for pc in pcs), 60.0,
                   wall_floor_s=60.0)
        for lk, pcs in pending:
            refused = [pc for pc in pcs if not pc.ok]
            if refused:
                self._refused_streams[lk.name] = [pc.error or pc.description for pc in refused]
                lk.fall_back_streams([int(pc.params[0]) for pc in refused if pc.params])

    def _not_ready(self, lk: VehicleLink) -> str | None:
        missing = lk.missing_streams()
        if missing:
            refused = self._refused_streams.get(lk.name)
            return (f"no {', '.join(missing)} has come"
                    + (f" ({'; '.join(refused)})" if refused else ""))
        return lk.readiness()

    def _wait_ready(self) -> None:
        """Wait until every vehicle streams what the fleet reads and reports it can arm,
        up to ``ready_timeout_s``; the error names what each vehicle still lacks."""
        timeout = self.mission.ready_timeout_s
        try:
            self._wait("every vehicle ready to arm",
                       lambda: all(self._not_ready(lk) is None for lk in self.links), timeout)
        except FleetError as exc:
            why = [f"{lk.name}: {self._not_ready(lk)}" for lk in self.links
                   if self._not_ready(lk) is not None]
            raise FleetError(f"{exc}: " + "; ".join(why)) from None

    def _arm_all(self) -> None:
        """Arm every vehicle. An arm refused as TEMPORARILY_REJECTED or FAILED (the
        vehicle is not ready after all) is sent again every second until
        ``ready_timeout_s``; DENIED or UNSUPPORTED, or the timeout, ends the run with the
        vehicle's own reason."""
        t0 = self.vehicle_time_s()
        pending = {i: self.links[i].arm(True) for i in range(self.n)}
        again_at: dict[int, float] = {}
        last_error: dict[int, str] = {}
        timeout = self.mission.ready_timeout_s

        def armed() -> bool:
            t = self.vehicle_time_s()
            for i, pc in list(pending.items()):
                if not pc.done:
                    continue
                if pc.error is not None:
                    if pc.result not in _RETRY_ARM_RESULTS or t - t0 > timeout:
                        raise CommandError(pc.error)
                    last_error[i] = pc.error
                    if i not in again_at:
                        again_at[i] = t + self.ARM_RETRY_S
                    if t >= again_at[i]:
                        del again_at[i]
                        pending[i] = self.links[i].arm(True)
            return all(pc.ok for pc in pending.values()) and all(
                lk.telemetry.armed for lk in self.links)

        try:
            self._wait("every vehicle armed", armed, timeout + 5.0)
        except FleetError as exc:
            raise FleetError(f"{exc}: " + "; ".join(last_error.values())) from None

    def _sequence(self) -> None:
        m = self.mission
        self._set_phase("connect")
        self._wait("a HEARTBEAT from every vehicle",
                   lambda: all(lk.telemetry.heartbeat_wall_s > -math.inf for lk in self.links),
                   15.0, wall_floor_s=15.0,
                   behind=lambda: [i for i, lk in enumerate(self.links)
                                   if lk.telemetry.heartbeat_wall_s == -math.inf])
        self._check_identity()
        self._set_phase("streams")
        self._negotiate_streams()
        self._set_phase("health")
        self._wait_ready()
        self._resolve_frame()
        before = [(lk, lk.set_mode_before_arm()) for lk in self.links]
        pcs = [(lk, pc) for lk, pc in before if pc is not None]
        if pcs:
            self._set_phase("mode")
            self._wait("the mode to arm in", lambda: all(pc.done for _, pc in pcs), 10.0)
            errors = [pc.error for _, pc in pcs if pc.error]
            if errors:
                raise CommandError("; ".join(errors))
        self._set_phase("arm")
        self._arm_all()
        self._set_phase("takeoff")
        alt = m.takeoff_alt_m
        self._command_all("takeoff", lambda lk: lk.takeoff(alt))

        took_off = [False] * self.n

        def is_up(i: int) -> bool:
            lk = self.links[i]
            tel = lk.telemetry
            height = tel.home_local_ned_m[2] - tel.pos_local_ned_m[2]  # above home
            if not lk.takeoff_ends_in_hold:  # (ArduPilot) the height alone tells
                return tel.in_air and height >= alt - TAKEOFF_HEIGHT_TOLERANCE_M
            if tel.mode == Mode.TAKEOFF:
                took_off[i] = True
                return False
            if took_off[i] and tel.mode != Mode.HOLD:
                raise FleetError(f"{lk.name}: left its takeoff for mode {tel.mode_name} "
                                 f"({self._describe(i)})")
            # the autopilot's own judgement that the altitude is reached, which an
            # estimate wandering a few decimetres keeps (PX4 SIH hovers 2.5-2.9 m
            # above home after a takeoff to 3 m); a stale HOLD from before the takeoff
            # is on the ground
            return (tel.mode == Mode.HOLD and tel.in_air
                    and height >= alt - min(TAKEOFF_HOLD_TOLERANCE_M, 0.5 * alt))

        # every vehicle is looked at each pass (a list, not a short-circuit), so that each
        # one's TAKEOFF is seen
        self._wait(f"takeoff to {alt:.1f} m", lambda: all([is_up(i) for i in range(self.n)]),
                   30.0 + 3.0 * alt, behind=lambda: [i for i in range(self.n) if not is_up(i)])
        self._set_phase("prestream")
        self._streaming = True
        self._stream_mode = "zero"
        t0 = self.vehicle_time_s()
        self._wait("setpoint pre-stream", lambda: self.vehicle_time_s() - t0 >= 1.0, 5.0)
        self._set_phase("offboard")
        self._command_all("offboard", lambda lk: lk.set_mode(Mode.OFFBOARD))
        self._wait("every vehicle in offboard",
                   lambda: all(lk.telemetry.mode == Mode.OFFBOARD for lk in self.links), 5.0,
                   behind=lambda: [i for i, lk in enumerate(self.links)
                                   if lk.telemetry.mode != Mode.OFFBOARD])
        self._set_phase("mission")
        self._mission_t0 = self.vehicle_time_s()
        self.metrics.start(self._mission_t0)
        start = self.tick.start_inputs(self._mission_t0)
        assert self.tick.runner is not None
        error = self.tick.runner.reset(start.fleet, start.world)
        if error is not None:
            raise PlannerFault(f"planner fault: reset failed: {error}")
        self._stream_mode = "plan"
        self._wait("the goal", lambda: self.metrics.goal_reached or self.tick.unreachable is not None,
                   m.time_limit_s)
        if self.tick.unreachable is not None and not self.metrics.goal_reached:
            # the planner found no way: a defined end, not a wait for the time limit
            self.result.fail(f"goal unreachable: {self.tick.unreachable}")
            self._set_phase("unreachable", self.tick.unreachable)
        self.result.mission_time_s = self.vehicle_time_s() - self._mission_t0
        self._mission_end_t = self.vehicle_time_s()
        self._spread_before_landing()
        self._set_phase("hold")
        self._stream_mode = "zero"
        self._command_all("hold", lambda lk: lk.set_mode(Mode.HOLD))
        self._streaming = False
        self._set_phase("land")
        self._command_all("landing", lambda lk: lk.land())
        self._wait("every vehicle landed and disarmed",
                   lambda: all(not lk.telemetry.armed for lk in self.links), 60.0 + 3.0 * alt,
                   behind=lambda: [i for i, lk in enumerate(self.links) if lk.telemetry.armed])
        self._set_phase("done")

    SPREAD_TIMEOUT_S = 20.0

    def _spread_before_landing(self) -> bool:
        """Vehicles one above another (closer than the landing spacing horizontally) are
        moved apart, still in offboard, before any of them lands: a vehicle would come
        down on the one below. Up to :attr:`SPREAD_TIMEOUT_S` of vehicle time; then they
        land as they are, and the phase says so. Returns whether there was a spread phase."""
        pos = self.tick.positions(self.vehicle_time_s())
        ok = np.all(np.isfinite(pos), axis=1)
        p = pos[ok, :2]
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        d[np.diag_indices(len(p))] = np.inf
        if not len(p) or d.min() >= SafetyLayer.LAND_SPACING_M:
            return False
        self._set_phase("spread", f"vehicles within {SafetyLayer.LAND_SPACING_M} m of another "
                                  "horizontally move apart before landing")
        self.tick.spaced = False
        self._stream_mode = "spread"
        t0 = self.vehicle_time_s()
        self._wait("the vehicles spaced for landing",
                   lambda: self.tick.spaced or self.vehicle_time_s() - t0 >= self.SPREAD_TIMEOUT_S,
                   self.SPREAD_TIMEOUT_S + 5.0)
        if not self.tick.spaced:
            self._set_phase("spread", f"not spaced after {self.SPREAD_TIMEOUT_S:.0f} s: "
                                      "landing as they are")
        self._stream_mode = "zero"
        return True

    def _safe_stop(self) -> None:
        """Hold then land every airborne vehicle; disarm armed ones on the ground. A
        mission that ended with every vehicle still in offboard and heard (its time
        limit, a planner fault, Ctrl-C) first spaces the vehicles for landing."""
        in_mission = not math.isnan(self._mission_t0) and math.isnan(self._mission_end_t)
        if in_mission:
            self._mission_end_t = self.vehicle_time_s()
        self._set_phase("abort", self.result.reason)
        if (in_mission and self._streaming and not self._lost.any()
                and not self._released.any()):
            self._stop = False
            try:
                if self._spread_before_landing():
                    self._set_phase("abort", self.result.reason)
            except (FleetError, CommandError, LinkLost, StopRequested, PlannerFault) as exc:
                self._set_phase("abort", f"spacing for landing stopped: {exc}")
        self._streaming = False
        self._stop = False
        ok = [i for i in range(self.n) if not self._lost[i] and not self._released[i]]
        for i in ok:
            lk = self.links[i]
            try:
                # disarm only what says it is on the ground: an armed vehicle whose
                # landed state is unknown is landed first
                if lk.telemetry.in_air or (lk.telemetry.armed and not lk.telemetry.on_ground):
                    lk.set_mode(Mode.HOLD)
                    lk.land()
                elif lk.telemetry.armed:
                    lk.arm(False)
            except Exception as exc:  # said, recorded; the other vehicles still land
                self._stop_failed(lk.name, "hold and land" if lk.telemetry.in_air
                                  else "disarm", exc)
        wall = self.wall
        deadline = wall.monotonic_s() + self._wall_timeout(
            60.0 + 3.0 * self.mission.takeoff_alt_m) + 10.0
        retry_at = wall.monotonic_s() + 2.0
        while wall.monotonic_s() < deadline:
            try:
                self.spin(0.01)
            except LinkLost:
                ok = [i for i in ok if not self._lost[i]]
            except StopRequested:
                pass
            if all(not self.links[i].telemetry.armed for i in ok):
                break
            if wall.monotonic_s() >= retry_at:  # re-issue to anyone still armed
                retry_at = wall.monotonic_s() + 2.0
                for i in ok:
                    lk = self.links[i]
                    try:
                        if lk.telemetry.armed and lk.telemetry.on_ground:
                            lk.arm(False)
                        elif lk.telemetry.armed and lk.telemetry.mode != Mode.LAND:
                            lk.land()
                    except Exception as exc:
                        self._stop_failed(lk.name, "land or disarm again", exc)
        self._set_phase("aborted")

    def _stop_failed(self, name: str, what: str, exc: Exception) -> None:
        """A safe stop's command that failed: in the result (the summary says it) and in
        the log's phases, with the vehicle and the cause."""
        why = f"{name}: {what} failed: {type(exc).__name__}: {exc}"
        self.result.stop_errors.append(why)
        self._set_phase("abort", f"safe stop: {why}")

    def _finish(self) -> None:
        r, m, g = self.result, self.metrics, self.guard.stats
        r.tick_compute_s = self.tick.stats.latency_s
        r.plan_compute_s = self.tick.stats.plan_s
        r.tick_stages_s = self.tick.stats.stages_s
        if not math.isnan(self._mission_t0):
            r.mission_phase_s = (self._mission_end_t if not math.isnan(self._mission_end_t)
                                 else self.vehicle_time_s()) - self._mission_t0
        r.min_separation_m = m.min_separation_m
        r.min_obstacle_clearance_m = m.min_obstacle_clearance_m
        r.worst_formation_error_after_settling_m = m.worst_formation_error_settled_m
        r.worst_formation_error_at_s = m.worst_formation_error_at_s
        r.settled_from_s = m.settled_from_s
        r.fallbacks = g.fallbacks
        r.first_fallback = g.first_fallback
        r.limited_ticks = g.limited_ticks
        r.safety = self.safety.stats.summary()
        if r.success:
            breach = m.breach()
            if breach is not None:
                r.fail(breach)
        elif (breach := m.breach()) is not None and breach not in r.reason:
            r.reason = f"{r.reason}; {breach}"
        if r.left_armed:
            r.fail("still armed: " + ", ".join(a.name for a in r.left_armed))
        self._update_view(force=True, outcome=("SUCCESS: " if r.success else "FAILED: ")
                          + r.reason)
