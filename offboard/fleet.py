"""The fleet: every vehicle in one common NED frame, and the mission sequence.

Sequencing is all or nothing: connect, wait for health, arm, take off, pre-stream
setpoints, enter offboard, run the mission, hold, land, disarm. If any step fails
for any vehicle, if a link is lost, or if the user presses Ctrl-C, every airborne
vehicle is put in Hold and landed, and every armed vehicle on the ground is
disarmed. Nothing is left armed.

Two clocks are used, each for what it measures:
* vehicle time (``time_boot_ms`` from telemetry) drives the planner ticks (at
  ``planner.rate_hz``), the planner's ``t``, phase timeouts and the mission time
  limit, so a simulation at ``--speed 10`` flies like one at ``--speed 1``;
* wall time drives command retries and link-loss detection, which are properties
  of the network; the loss timeout is ``link_timeout_s / speed``.
"""

from __future__ import annotations

import math
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from offboard.link.base import CommandError, LinkLost, Mode, PendingCommand, VehicleLink
from offboard.mission import Mission
from offboard.planning.base import FleetState, Goal, ObstacleEstimate, Planner, Setpoints, World
from sitl_sim.world import obstacle_clearance_m

__all__ = ["Fleet", "FlightResult", "FleetSnapshot", "StopRequested", "FleetError"]

Array = NDArray[np.float64]


class StopRequested(RuntimeError):
    """The user asked the fleet to stop (Ctrl-C)."""


class FleetError(RuntimeError):
    """A sequencing step failed; the message names the vehicle and the step."""


@dataclass(frozen=True)
class VehicleView:
    name: str
    mode: str
    armed: bool
    pos_ned_m: tuple[float, float, float]
    dist_to_goal_m: float
    lost: bool


@dataclass(frozen=True)
class FleetSnapshot:
    """What the live view shows, once per tick."""

    phase: str
    t_s: float
    vehicles: tuple[VehicleView, ...]
    min_separation_m: float
    min_obstacle_clearance_m: float
    formation_error_m: float


@dataclass
class FlightResult:
    success: bool
    reason: str
    mission_time_s: float = math.nan
    min_separation_m: float = math.inf
    min_obstacle_clearance_m: float = math.inf
    worst_formation_error_after_settling_m: float = math.nan
    settled_from_s: float = math.nan
    lost_vehicles: list[str] = field(default_factory=list)
    left_armed: list[str] = field(default_factory=list)
    tick_compute_s: list[float] = field(default_factory=list)


class _Recorder(Protocol):
    """What the fleet needs of a flight recorder (see offboard.recording.writer)."""

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None: ...
    def setpoints(self, t_ns: int, vehicle_time_s: float, names: Sequence[str],
                  vel_ned_m_s: Array, yaw_rad: Array) -> None: ...
    def tick(self, t_ns: int, compute_s: float, planner: str) -> None: ...


class Fleet:
    """Sequences ``links`` (one per mission vehicle, in order) through ``mission``."""

    HEARTBEAT_PERIOD_S = 1.0
    LINK_TIMEOUT_S = 3.0

    def __init__(self, mission: Mission, links: Sequence[VehicleLink], planner: Planner,
                 recorder: _Recorder | None = None, speed: float = 1.0,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] | None = None,
                 on_update: Callable[[FleetSnapshot], None] | None = None) -> None:
        if len(links) != len(mission.vehicles):
            raise ValueError("one link per mission vehicle")
        self.mission = mission
        self.links = list(links)
        self.planner = planner
        self.recorder = recorder
        self.speed = speed
        self._clock = clock
        self._sleep = sleep
        self._on_update = on_update
        self.n = len(links)
        self.names = tuple(v.name for v in mission.vehicles)
        self.offsets = mission.offsets_array
        self.goal = Goal(np.array(mission.goal.waypoints_ned_m, dtype=float),
                         None if mission.goal.times_s is None else np.array(mission.goal.times_s),
                         mission.goal.radius_m)
        self.phase = "init"
        self._stop = False
        self._lost = np.zeros(self.n, dtype=bool)
        self._origins = np.full((self.n, 3), np.nan)
        self._boot0_ms: list[int | None] = [None] * self.n
        self._last_hb_sent = -math.inf
        self._streaming = False
        self._stream_mode = "zero"  # "zero" | "plan"
        self._next_tick_t = -math.inf
        self._mission_t0 = math.nan
        self._in_goal_since: float | None = None
        self._goal_done = False
        self._last_setpoints: Setpoints | None = None
        self._last_near_obstacle_t = -math.inf
        self.result = FlightResult(False, "not flown")
        self._world_static = World(
            obstacles=(), goal=self.goal, formation_offsets_ned_m=self.offsets,
            v_max_m_s=mission.safety.v_max_m_s,
            d_safe_obstacle_m=mission.safety.d_safe_obstacle_m,
            d_safe_vehicle_m=mission.safety.d_safe_vehicle_m)
        self._formation_samples: list[tuple[float, float]] = []
        self._poll_started = time.perf_counter()
        self._last_scene_t = -math.inf

    # ------------------------------------------------------------------ control
    def request_stop(self) -> None:
        """Ask for a safe stop (Hold, land, disarm). Safe to call from a signal handler."""
        self._stop = True

    def _set_phase(self, phase: str, detail: str = "") -> None:
        self.phase = phase
        if self.recorder is not None:
            self.recorder.phase(time.time_ns(), phase, detail)

    # ------------------------------------------------------------------ clocks
    def vehicle_time_s(self) -> float:
        """Fleet vehicle time: median over reachable vehicles of their time since connect."""
        ts = []
        for i, link in enumerate(self.links):
            b0 = self._boot0_ms[i]
            if b0 is None or self._lost[i]:
                continue
            ts.append((link.telemetry.time_boot_ms - b0) / 1000.0)
        return float(np.median(ts)) if ts else 0.0

    # ------------------------------------------------------------------ the loop
    def _spin(self, timeout_wall_s: float = 0.005) -> None:
        """One pass of every background duty; waits up to ``timeout_wall_s`` for input."""
        fds = [fd for fd in (lk.fileno() for lk in self.links) if fd is not None]
        if self._sleep is not None:
            self._sleep(timeout_wall_s)
        elif fds:
            select.select(fds, [], [], timeout_wall_s)
        else:
            time.sleep(timeout_wall_s)
        now = self._clock()
        self._poll_started = time.perf_counter()  # a tick's latency counts from telemetry in
        for i, link in enumerate(self.links):
            if self._lost[i]:
                continue
            link.poll(now)
            if self._boot0_ms[i] is None and link.telemetry.time_boot_ms > 0:
                self._boot0_ms[i] = link.telemetry.time_boot_ms
        if now - self._last_hb_sent >= self.HEARTBEAT_PERIOD_S:
            self._last_hb_sent = now
            for i, link in enumerate(self.links):
                if not self._lost[i]:
                    link.send_heartbeat()
        self._check_links(now)
        t = self.vehicle_time_s()
        if self._streaming and t >= self._next_tick_t - 1e-4:
            # a fixed schedule in vehicle time: telemetry stamps are whole milliseconds, so
            # "t - last >= period" would reject exact steps by rounding and drift late
            period = 1.0 / self.mission.planner.rate_hz
            self._next_tick_t = max(self._next_tick_t + period, t + 0.5 * period)
            self._tick(t)
        if self._stop:
            raise StopRequested("stop requested (Ctrl-C)")

    def _check_links(self, now: float) -> None:
        timeout = max(self.LINK_TIMEOUT_S / self.speed, 0.5)
        for i, link in enumerate(self.links):
            if self._lost[i] or link.telemetry.heartbeat_wall_s == -math.inf:
                continue
            if now - link.telemetry.heartbeat_wall_s > timeout:
                self._lost[i] = True
                self.result.lost_vehicles.append(link.name)
                raise LinkLost(f"{link.name}: link lost (no HEARTBEAT for {timeout:.1f} s)")

    def _wait(self, what: str, done: Callable[[], bool], timeout_vehicle_s: float,
              wall_floor_s: float = 5.0) -> None:
        """Spin until ``done()``; the timeout is in vehicle time, with a wall-time floor."""
        t0 = self.vehicle_time_s()
        w0 = self._clock()
        wall_limit = timeout_vehicle_s / self.speed + wall_floor_s
        while not done():
            self._spin()
            if (self.vehicle_time_s() - t0 > timeout_vehicle_s
                    and self._clock() - w0 > timeout_vehicle_s / self.speed):
                raise FleetError(f"timed out after {timeout_vehicle_s:.0f} s waiting for {what}")
            if self._clock() - w0 > wall_limit:
                raise FleetError(f"timed out waiting for {what} ({wall_limit:.0f} s wall)")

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
            self._origins = np.array([v.spawn_ned_m for v in self.mission.vehicles], dtype=float)
            return
        pend = {i: self.links[i].request_home() for i in range(self.n)}
        self._wait("HOME_POSITION from every vehicle",
                   lambda: all(self.links[i].local_origin_ned_m() is not None for i in pend)
                   or any(pc.error for pc in pend.values()), 20.0)
        for i, pc in pend.items():
            if pc.error:
                raise CommandError(pc.error)
            origin = self.links[i].local_origin_ned_m()
            assert origin is not None
            self._origins[i] = origin

    def fleet_state(self, t_s: float) -> FleetState:
        tels = [link.telemetry for link in self.links]
        b0 = np.array([b or 0 for b in self._boot0_ms], dtype=float)
        local_t = (np.array([tel.local_time_boot_ms for tel in tels], dtype=float) - b0) / 1000.0
        pos_local = np.array([tel.pos_local_ned_m for tel in tels], dtype=float)
        vel = np.nan_to_num(np.array([tel.vel_ned_m_s for tel in tels], dtype=float))
        yaw = np.array([tel.yaw_rad for tel in tels], dtype=float)
        # extrapolate the 30 Hz position to this tick's vehicle time
        age = np.clip(t_s - local_t, 0.0, 0.1)
        pos = self._origins + pos_local + vel * age[:, None]
        active = ~self._lost & np.array([tel.armed for tel in tels], dtype=bool)
        return FleetState(t_s, self.names, pos, vel, yaw, active)

    def _world(self, fleet_t_s: float) -> World:
        abs_t = fleet_t_s + (np.median([b for b in self._boot0_ms if b is not None]) / 1000.0
                             if any(b is not None for b in self._boot0_ms) else 0.0)
        obs = tuple(
            ObstacleEstimate(o.obstacle_id, o.kind, o.centre_at(abs_t), o.radius_m,
                             np.asarray(o.velocity_ned_m_s, dtype=float), o.height_m)
            for o in self.mission.known_obstacles)
        w = self._world_static
        return World(obs, w.goal, w.formation_offsets_ned_m, w.v_max_m_s, w.d_safe_obstacle_m,
                     w.d_safe_vehicle_m)

    # ------------------------------------------------------------------ ticks
    def _tick(self, t: float) -> None:
        t0 = self._poll_started
        fleet = self.fleet_state(t)
        if self._stream_mode == "plan":
            world = self._world(t)
            sp = self.planner.plan(t, fleet, world)
            vel = np.where(fleet.active[:, None], sp.vel_ned_m_s, 0.0)
            yaw = sp.yaw_rad
        else:
            world = None
            vel = np.zeros((self.n, 3))
            yaw = np.full(self.n, np.nan)
        for i, link in enumerate(self.links):
            if not self._lost[i]:
                link.send_velocity(vel[i], float(yaw[i]))
        compute = time.perf_counter() - t0
        self._last_setpoints = Setpoints(vel, yaw)
        if self._stream_mode == "plan":
            self.result.tick_compute_s.append(compute)
        if self.recorder is not None:
            now_ns = time.time_ns()
            self.recorder.setpoints(now_ns, t, self.names, vel, yaw)
            if self._stream_mode == "plan":
                self.recorder.tick(now_ns, compute, self.planner.name)
            if t - self._last_scene_t >= 0.1:  # the Foxglove 3D view at 10 Hz
                self._last_scene_t = t
                self._record_scene(now_ns, fleet, world)
        if self._stream_mode == "plan":
            self._update_goal(t, fleet)
        self._update_metrics(t, fleet, world)

    def _record_scene(self, t_ns: int, fleet: FleetState, world: World | None) -> None:
        scene = getattr(self.recorder, "scene", None)
        if scene is None:
            return
        obstacles = [] if world is None else [
            (o.obstacle_id, o.kind, tuple(float(c) for c in o.center_ned_m), o.radius_m,
             o.height_m) for o in world.obstacles]
        scene(t_ns, {n: tuple(float(c) for c in p) for n, p in zip(self.names, fleet.pos_ned_m)},
              obstacles)

    def _update_metrics(self, t: float, fleet: FleetState, world: World | None) -> None:
        pos = fleet.pos_ned_m
        airborne = np.array([lk.telemetry.in_air for lk in self.links]) & ~self._lost
        min_sep = math.inf
        idx = np.nonzero(airborne)[0]
        if len(idx) > 1:
            d = np.linalg.norm(pos[idx, None, :] - pos[None, idx, :], axis=2)
            min_sep = float(d[np.triu_indices(len(idx), 1)].min())
        min_clear = math.inf
        obstacles = self.mission.known_obstacles
        if obstacles and len(idx):
            clear = obstacle_clearance_m(pos[idx], obstacles, t)
            min_clear = float(clear.min())
            if min_clear < self.mission.safety.d_safe_obstacle_m:
                self._last_near_obstacle_t = t
        form_err = math.nan
        if self._stream_mode == "plan" and len(idx):
            rel = pos[idx] - pos[idx].mean(axis=0)
            want = self.offsets[idx] - self.offsets[idx].mean(axis=0)
            form_err = float(np.linalg.norm(rel - want, axis=1).max())
            self._formation_samples.append((t, form_err))
        r = self.result
        if self._stream_mode == "plan":
            r.min_separation_m = min(r.min_separation_m, min_sep)
            r.min_obstacle_clearance_m = min(r.min_obstacle_clearance_m, min_clear)
        if self._on_update is not None:
            views = []
            goal_final = self.goal.final_ned_m
            for i, link in enumerate(self.links):
                tel = link.telemetry
                p = pos[i]
                views.append(VehicleView(
                    link.name, tel.mode_name, tel.armed, (float(p[0]), float(p[1]), float(p[2])),
                    float(np.linalg.norm(p - goal_final - self.offsets[i])), bool(self._lost[i])))
            self._on_update(FleetSnapshot(self.phase, t, tuple(views), r.min_separation_m,
                                          r.min_obstacle_clearance_m, form_err))

    def _goal_reached(self) -> bool:
        """Judged at the planner ticks (see :meth:`_update_goal`), not on every spin."""
        return self._goal_done

    def _update_goal(self, t: float, fleet: FleetState) -> None:
        slots = self.goal.final_ned_m + self.offsets
        err = np.linalg.norm(fleet.pos_ned_m - slots, axis=1)
        if not bool(np.all((err <= self.goal.radius_m) | self._lost)):
            self._in_goal_since = None
            return
        if self._in_goal_since is None:
            self._in_goal_since = t
        self._goal_done = t - self._in_goal_since >= self.mission.goal.hold_s

    # ------------------------------------------------------------------ sequence
    def run(self) -> FlightResult:
        """Fly the mission. Returns the result; never leaves a vehicle armed on purpose."""
        opened: list[VehicleLink] = []
        try:
            try:
                for link in self.links:
                    link.open()
                    opened.append(link)
            except OSError as exc:
                raise FleetError(str(exc)) from exc
            self._sequence()
            breach = self._safety_breach()
            self.result.success = breach is None
            self.result.reason = (breach if breach is not None else
                                  "mission complete: every vehicle reached the goal and landed")
        except (FleetError, CommandError, LinkLost, StopRequested) as exc:
            self.result.success = False
            self.result.reason = str(exc)
            if opened:
                self._safe_stop()
        except Exception as exc:  # a bug must not leave vehicles flying
            self.result.success = False
            self.result.reason = f"internal error: {type(exc).__name__}: {exc}"
            if opened:
                self._safe_stop()
        finally:
            self._streaming = False
            self.result.left_armed = [lk.name for i, lk in enumerate(self.links)
                                      if lk.telemetry.armed and not self._lost[i]]
            for link in opened:
                link.close()
            self._finish_metrics()
        return self.result

    def _sequence(self) -> None:
        m = self.mission
        self._set_phase("connect")
        self._wait("a HEARTBEAT from every vehicle",
                   lambda: all(lk.telemetry.heartbeat_wall_s > -math.inf for lk in self.links),
                   15.0, wall_floor_s=15.0)
        self._set_phase("health")
        self._wait("every vehicle healthy",
                   lambda: all(lk.telemetry.healthy for lk in self.links), 30.0)
        self._resolve_frame()
        if any(lk.telemetry.armed or lk.telemetry.in_air for lk in self.links):
            raise FleetError("a vehicle is already armed or flying; refusing to take over")
        self._set_phase("arm")
        self._command_all("arming", lambda lk: lk.arm(True))
        self._wait("every vehicle armed", lambda: all(lk.telemetry.armed for lk in self.links), 5.0)
        self._set_phase("takeoff")
        alt = m.takeoff_alt_m
        self._command_all("takeoff", lambda lk: lk.takeoff(alt))

        def up() -> bool:
            for lk in self.links:
                tel = lk.telemetry
                height = tel.home_local_ned_m[2] - tel.pos_local_ned_m[2]  # above home
                if not (tel.in_air and height >= alt - 0.3 and tel.mode != Mode.TAKEOFF):
                    return False
            return True

        self._wait(f"takeoff to {alt:.1f} m", up, 30.0 + 3.0 * alt)
        self._set_phase("prestream")
        self._streaming = True
        self._stream_mode = "zero"
        t0 = self.vehicle_time_s()
        self._wait("setpoint pre-stream", lambda: self.vehicle_time_s() - t0 >= 1.0, 5.0)
        self._set_phase("offboard")
        self._command_all("offboard", lambda lk: lk.set_mode(Mode.OFFBOARD))
        self._wait("every vehicle in offboard",
                   lambda: all(lk.telemetry.mode == Mode.OFFBOARD for lk in self.links), 5.0)
        self._set_phase("mission")
        self._mission_t0 = self.vehicle_time_s()
        self.planner.reset(self.fleet_state(self._mission_t0), self._world(self._mission_t0))
        self._stream_mode = "plan"
        self._wait("the goal", self._goal_reached, m.time_limit_s)
        self.result.mission_time_s = self.vehicle_time_s() - self._mission_t0
        self._set_phase("hold")
        self._stream_mode = "zero"
        self._command_all("hold", lambda lk: lk.set_mode(Mode.HOLD))
        self._streaming = False
        self._set_phase("land")
        self._command_all("landing", lambda lk: lk.land())
        self._wait("every vehicle landed and disarmed",
                   lambda: all(not lk.telemetry.armed for lk in self.links), 60.0 + 3.0 * alt)
        self._set_phase("done")

    def _safety_breach(self) -> str | None:
        """The mission's hard bounds, judged on the estimated states of the mission phase."""
        r, s = self.result, self.mission.safety
        if r.min_separation_m < s.min_separation_m:
            return (f"safety bound violated: min separation {r.min_separation_m:.2f} m "
                    f"< min_separation_m {s.min_separation_m} m")
        if r.min_obstacle_clearance_m < s.min_obstacle_clearance_m:
            return (f"safety bound violated: min obstacle clearance "
                    f"{r.min_obstacle_clearance_m:.2f} m < min_obstacle_clearance_m "
                    f"{s.min_obstacle_clearance_m} m")
        return None

    def _safe_stop(self) -> None:
        """Hold then land every airborne vehicle; disarm armed ones on the ground."""
        self._set_phase("abort", self.result.reason)
        self._streaming = False
        self._stop = False
        ok = [i for i in range(self.n) if not self._lost[i]]
        for i in ok:
            lk = self.links[i]
            try:
                if lk.telemetry.in_air:
                    lk.set_mode(Mode.HOLD)
                    lk.land()
                elif lk.telemetry.armed:
                    lk.arm(False)
            except Exception:
                pass
        deadline = self._clock() + (60.0 + 3.0 * self.mission.takeoff_alt_m) / self.speed + 10.0
        retry_at = self._clock() + 2.0
        while self._clock() < deadline:
            try:
                self._spin(0.01)
            except LinkLost:
                ok = [i for i in ok if not self._lost[i]]
            except StopRequested:
                pass
            if all(not self.links[i].telemetry.armed for i in ok):
                break
            if self._clock() >= retry_at:  # re-issue to anyone still armed
                retry_at = self._clock() + 2.0
                for i in ok:
                    lk = self.links[i]
                    if lk.telemetry.armed and lk.telemetry.on_ground:
                        lk.arm(False)
                    elif lk.telemetry.armed and lk.telemetry.mode != Mode.LAND:
                        lk.land()
        self._set_phase("aborted")

    def _finish_metrics(self) -> None:
        r = self.result
        settle_from = max(self._last_near_obstacle_t, 0.0) + self.mission.safety.settle_s
        after = [e for t, e in self._formation_samples if t - self._mission_t0 >= 0 and t >= settle_from]
        r.settled_from_s = settle_from - self._mission_t0 if math.isfinite(self._mission_t0) else math.nan
        r.worst_formation_error_after_settling_m = max(after) if after else math.nan
