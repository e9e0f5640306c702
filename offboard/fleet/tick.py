"""One tick: observe -> estimate -> plan -> safety -> send -> record, then the metrics.

:class:`TickPipeline` runs each stage through its own part: the observe stage reads the
links' telemetry into an :class:`~offboard.estimation.Observation`, the estimators
make the fleet state and the world, the :class:`~offboard.safety.runner.PlannerRunner`
asks the planner within its budget, the :class:`~offboard.safety.layer.SafetyLayer`
(guard, evasion, filter) decides what goes out, the links send it, and the recorder gets
the tick's inputs, setpoints and figures. The inputs of a tick form one value (:class:`TickInputs`), recorded on
``/planner/inputs``, so the tick can be run again from a log.

The pipeline reads time only through the injected wall clock, and vehicle time only as
the argument of :meth:`TickPipeline.run`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from offboard.clock import WallClock
from offboard.domain import FleetState, SensedObstacle, World
from offboard.estimation import FleetStateEstimator, Observation
from offboard.estimation.world import WorldEstimator
from offboard.fleet.clock import FleetClock
from offboard.fleet.metrics import FlightMetrics
from offboard.link.base import Detection, VehicleLink
from offboard.safety.layer import SafetyLayer, SafetyResult
from offboard.safety.runner import Runner

__all__ = ["TickInputs", "TickStats", "Recorder", "TickPipeline", "CLOCK_TOPIC",
           "RESET_TOPIC"]

#: the fleet clock's calibration, recorded once before the first tick (the log contract's
#: ``/planner/clock``; the recording package is not imported here)
CLOCK_TOPIC = "/planner/clock"
#: the inputs the planner's reset got at the mission's start (``/planner/reset``)
RESET_TOPIC = "/planner/reset"

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TickInputs:
    """Everything a tick's planner saw: vehicle time, the fleet's state and the world."""

    t_s: float
    fleet: FleetState
    world: World

    def to_json(self) -> dict[str, Any]:
        """The dynamic part, as recorded (the static part is the mission in the log)."""
        f, w = self.fleet, self.world
        return {
            "vehicle_time_s": self.t_s,
            "names": list(f.names),
            "pos_ned_m": f.pos_ned_m.tolist(),
            "vel_ned_m_s": f.vel_ned_m_s.tolist(),
            "yaw_rad": f.yaw_rad.tolist(),
            "active": f.active.tolist(),
            "obstacles": [{"id": o.obstacle_id, "kind": o.kind,
                           "center_ned_m": np.asarray(o.center_ned_m).tolist(),
                           "radius_m": o.radius_m,
                           "velocity_ned_m_s": np.asarray(o.velocity_ned_m_s).tolist(),
                           "height_m": o.height_m, "source": o.source} for o in w.obstacles],
            "detections": [{"vehicle": d.vehicle, "t_s": d.t_s, "obstacle_id": d.obstacle_id,
                            "rel_frd_m": list(d.rel_frd_m), "max_distance_m": d.max_distance_m,
                            "vehicle_pos_ned_m": (None if d.vehicle_pos_ned_m is None
                                                  else list(d.vehicle_pos_ned_m)),
                            "vehicle_euler_rad": (None if d.vehicle_euler_rad is None
                                                  else list(d.vehicle_euler_rad))}
                           for d in w.detections],
        }


@dataclass
class TickStats:
    """Figures of the mission-phase ticks (seconds)."""

    latency_s: list[float] = field(default_factory=list)  # telemetry in -> setpoints out
    plan_s: list[float] = field(default_factory=list)  # plan() alone
    # (poll, observe + estimate, plan with the hand-over to its thread, safety, send)
    stages_s: list[tuple[float, float, float, float, float]] = field(default_factory=list)


class Recorder(Protocol):
    """What the fleet needs of a flight recorder (see offboard.recording.writer)."""

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None: ...
    def setpoints(self, t_ns: int, vehicle_time_s: float, names: Sequence[str],
                  vel_ned_m_s: Array, yaw_rad: Array) -> None: ...
    def tick(self, t_ns: int, compute_s: float, planner: str,
             extra: dict[str, Any] | None = None) -> None: ...
    def inputs(self, t_ns: int, payload: dict[str, Any]) -> None: ...
    def tracks(self, t_ns: int, payload: dict[str, Any]) -> None: ...
    def json(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None: ...
    def scene(self, t_ns: int, positions: dict[str, tuple[float, float, float]],
              obstacles: Sequence[tuple[int, str, Sequence[float], float, float]] = ...,
              vehicle_radius_m: float = ..., *,
              no_fly: Sequence[tuple[int, Sequence[float], float, float]] = ...,
              tracks: Sequence[Any] = ..., paths: dict[str, Any] | None = ...,
              locations: dict[str, Any] | None = ...) -> None: ...


class TickPipeline:
    """The stages of a tick over ``links``. ``lost`` is the fleet's (shared, updated in
    place); ``origins_ned_m`` is each vehicle's local-frame origin once the frame is known."""

    SCENE_PERIOD_S = 0.1  # the Foxglove 3D view at 10 Hz of vehicle time

    def __init__(self, names: tuple[str, ...], links: Sequence[VehicleLink], clock: FleetClock,
                 wall: WallClock, world_estimator: WorldEstimator, safety: SafetyLayer,
                 metrics: FlightMetrics, lost: NDArray[np.bool_],
                 recorder: Recorder | None = None, planner_name: str = "") -> None:
        self.names = names
        self.n = len(names)
        self.links = list(links)
        self.clock = clock
        self.wall = wall
        self.fleet_estimator = FleetStateEstimator()
        self.world_estimator = world_estimator
        self.safety = safety
        self.metrics = metrics
        self.lost = lost
        self.recorder = recorder
        self.planner_name = planner_name
        self.runner: Runner | None = None
        self.origins_ned_m = np.full((self.n, 3), np.nan)
        self.stats = TickStats()
        self.last_fleet: FleetState | None = None
        # a planner that finds no way to the goal says why in its diagnostics
        # ("unreachable"); the fleet then ends the mission: hold, land, a failed result
        self.unreachable: str | None = None
        self.spaced = False  # before landing: every pair spaced for it (see run)
        self._last_scene_t = -math.inf
        self._clock_recorded = False
        self._paths: Any = None  # the planner's planned paths, (N, K, 3), if it gives them

    # ------------------------------------------------------------------ observe, estimate
    def observe(self, t_s: float, take_detections: bool = True) -> Observation:
        """What the links' telemetry says now, and the detections since the last tick
        (left for the next tick unless ``take_detections``)."""
        tels = [link.telemetry for link in self.links]
        dets: list[SensedObstacle] = []
        if take_detections:
            for i, tel in enumerate(tels):
                if tel.detections:
                    origin = self.origins_ned_m[i]
                    for d in tel.detections:
                        dets.append(self._sensed(i, d, origin))
                    tel.detections.clear()
        local_t = self.clock.to_fleet_s(np.array([tel.local_time_boot_ms for tel in tels],
                                                 dtype=float))
        return Observation(
            t_s=t_s, names=self.names, local_t_s=local_t,
            pos_local_ned_m=np.array([tel.pos_local_ned_m for tel in tels], dtype=float),
            vel_ned_m_s=np.array([tel.vel_ned_m_s for tel in tels], dtype=float),
            yaw_rad=np.array([tel.yaw_rad for tel in tels], dtype=float),
            origin_ned_m=self.origins_ned_m,
            armed=np.array([tel.armed for tel in tels], dtype=bool),
            reachable=~self.lost, detections=tuple(dets))

    MAX_POSE_EXTRAPOLATION_S = 0.2

    def _sensed(self, i: int, d: Detection, origin: Array) -> SensedObstacle:
        """A link's detection on the fleet's clock, with the vehicle's world-frame pose at
        the detection's time (its last position carried by its velocity and its attitude
        by its rates, 0.2 s at most)."""
        t_det = self.clock.one_to_fleet_s(i, d.time_boot_ms)
        pose: tuple[float, float, float] | None = None
        if d.pos_time_boot_ms >= 0 and np.all(np.isfinite(origin)):
            ahead = t_det - self.clock.one_to_fleet_s(i, d.pos_time_boot_ms)
            ahead = min(max(ahead, -self.MAX_POSE_EXTRAPOLATION_S),
                        self.MAX_POSE_EXTRAPOLATION_S)
            vel = [v if math.isfinite(v) else 0.0 for v in d.vel_ned_m_s]
            p = [float(origin[k]) + d.pos_local_ned_m[k] + vel[k] * ahead for k in range(3)]
            if all(math.isfinite(v) for v in p):
                pose = (p[0], p[1], p[2])
        euler: tuple[float, float, float] | None = None
        if all(math.isfinite(a) for a in d.euler_rad):
            # carried to the detection's time with the body rates (Euler rates for the
            # small tilts of flight): 20 ms of a turn at 2 rad/s is 0.4 m at 10 m range
            dt = 0.0
            if d.att_time_boot_ms >= 0:
                dt = t_det - self.clock.one_to_fleet_s(i, d.att_time_boot_ms)
                dt = min(max(dt, -self.MAX_POSE_EXTRAPOLATION_S), self.MAX_POSE_EXTRAPOLATION_S)
            r = [v if math.isfinite(v) else 0.0 for v in d.rates_rad_s]
            euler = (d.euler_rad[0] + r[0] * dt, d.euler_rad[1] + r[1] * dt,
                     d.euler_rad[2] + r[2] * dt)
        return SensedObstacle(i, t_det, d.obstacle_id, d.rel_frd_m, d.max_distance_m,
                              pose, euler)

    def inputs(self, t_s: float) -> TickInputs:
        """Observe and estimate: the one value a tick's planner works on."""
        obs = self.observe(t_s)
        fleet = self.fleet_estimator.estimate(obs)
        return TickInputs(t_s, fleet, self.world_estimator.world(t_s, fleet, obs.detections))

    def start_inputs(self, t_s: float) -> TickInputs:
        """The inputs of the planner's reset at the mission's start, recorded
        (``/planner/reset``) so that a replay can check its own."""
        start = self.inputs(t_s)
        if self.recorder is not None:
            self.recorder.json(RESET_TOPIC, self.wall.time_ns(), start.to_json())
        return start

    def positions(self, t_s: float) -> Array:
        """(N, 3) estimated positions now (NaN before the frame is known), for the view."""
        return self.fleet_estimator.estimate(self.observe(t_s, take_detections=False)).pos_ned_m

    # ------------------------------------------------------------------ the tick
    def run(self, t_s: float, planning: bool, poll_started_s: float,
            spread: bool = False) -> None:
        """One tick at vehicle time ``t_s``: the planner's setpoints when ``planning`` (the
        mission phase); with ``spread`` (before landing) the safety layer's command that
        spaces the vehicles apart (:meth:`~offboard.safety.layer.SafetyLayer.spread_command`;
        :attr:`spaced` says when it is done); else zero velocity (the pre-stream, hold).
        ``poll_started_s`` is when the loop began reading the telemetry this tick acts on
        (perf clock).

        Raises :class:`~offboard.safety.runner.PlannerFault` when the guard gives up.
        """
        perf = self.wall.perf_s
        t_in = perf()
        inputs = self.inputs(t_s)
        t_est = perf()
        fleet = inputs.fleet
        self.last_fleet = fleet
        verdict: SafetyResult | None = None
        plan_s = math.nan
        diagnostics: dict[str, Any] = {}
        if planning:
            assert self.runner is not None
            outcome = self.runner.plan(t_s, fleet, inputs.world)
            plan_s = outcome.compute_s
            t_plan = perf()
            verdict = self.safety.check(t_s, outcome, fleet, inputs.world)
            vel, yaw = verdict.vel_ned_m_s, verdict.yaw_rad
            if verdict.unreachable and self.unreachable is None:
                self.unreachable = verdict.unreachable
            if outcome.setpoints is not None and not verdict.fallback:
                diagnostics = dict(outcome.setpoints.diagnostics)
                why = diagnostics.get("unreachable")
                if why and self.unreachable is None:
                    self.unreachable = str(why)
        elif spread:
            vel, self.spaced = self.safety.spread_command(fleet, inputs.world)
            yaw = np.full(self.n, np.nan)
            t_plan = perf()
        else:
            vel = np.zeros((self.n, 3))
            yaw = np.full(self.n, np.nan)
            self.safety.sent(vel)
            t_plan = perf()
        t_guard = perf()
        vel_l, yaw_l = vel.tolist(), yaw.tolist()  # plain floats: cheaper to pack per vehicle
        lost = self.lost.tolist()
        for i, link in enumerate(self.links):
            if not lost[i]:
                link.send_velocity(vel_l[i], yaw_l[i])
        t_out = perf()
        latency = t_out - poll_started_s
        if planning:
            self.stats.latency_s.append(latency)
            self.stats.plan_s.append(plan_s)
            self.stats.stages_s.append((t_in - poll_started_s, t_est - t_in, t_plan - t_est,
                                        t_guard - t_plan, t_out - t_guard))
        if self.recorder is not None:  # after the latency was taken: not in it
            if planning and outcome.setpoints is not None:
                self._paths = outcome.setpoints.paths_ned_m
            if not self.wall.real_time:
                # the log's figures are on the flight's clock: on one that stands still
                # while the service works (lockstep), the tick took no time, and the
                # machine's own figures (stats, the flight's summary) would make two
                # runs' logs differ
                latency, plan_s = 0.0, (0.0 if math.isfinite(plan_s) else plan_s)
            self._record(t_s, inputs, vel, yaw, latency, plan_s, verdict, diagnostics)
        if planning:
            airborne = np.array([lk.telemetry.in_air for lk in self.links], dtype=bool)
            assert verdict is not None
            f = verdict.filter
            avoiding = (bool(verdict.evading.any()) or (f is not None and bool(f.changed.any()))
                        or bool(diagnostics.get("avoiding", False))
                        or (verdict.detouring is not None and bool(verdict.detouring.any())))
            self.metrics.update(t_s, fleet, inputs.world, airborne, ~self.lost, avoiding)

    def _record(self, t_s: float, inputs: TickInputs, vel: Array, yaw: Array, latency: float,
                plan_s: float, verdict: SafetyResult | None,
                diagnostics: dict[str, Any]) -> None:
        rec = self.recorder
        assert rec is not None
        now_ns = self.wall.time_ns()
        if not self._clock_recorded:  # before the first tick: what a replay needs of it
            self._clock_recorded = True
            rec.json(CLOCK_TOPIC, now_ns, self.clock.calibration())
        rec.setpoints(now_ns, t_s, self.names, vel, yaw)
        if verdict is not None:
            g = verdict.guard
            rec.tick(now_ns, latency, self.planner_name, {
                "plan_s": plan_s, "fallback": g.fallback, "reason": g.reason,
                "limited": g.limited, "diagnostics": diagnostics,
                "safety": verdict.record()})
            rec.inputs(now_ns, inputs.to_json())
        estimate = self.world_estimator.record(t_s)
        if estimate is not None:
            rec.tracks(now_ns, estimate)
        if t_s - self._last_scene_t >= self.SCENE_PERIOD_S:
            self._last_scene_t = t_s
            w = inputs.world
            obstacles = [(o.obstacle_id, o.kind, tuple(float(c) for c in o.center_ned_m),
                          o.radius_m, o.height_m) for o in w.obstacles if o.source != "track"]
            positions = {n: (float(p[0]), float(p[1]), float(p[2]))
                         for n, p in zip(self.names, inputs.fleet.pos_ned_m)}
            tracks = [(int(t["id"]), t["status"] == "confirmed", t["position_ned_m"],
                       t["position_cov_m2"], float(t["radius_m"]))
                      for t in (estimate or {}).get("tracks", [])]
            no_fly = [(z.zone_id, z.center_ne_m, z.radius_m, z.height_m)
                      for z in w.no_fly_zones]
            locations = {n: lk.telemetry.global_lat_lon_alt for n, lk in zip(self.names,
                                                                               self.links)
                         if lk.telemetry.global_lat_lon_alt is not None}
            paths = None
            if self._paths is not None:
                paths = {n: np.asarray(self._paths[i]).tolist()
                         for i, n in enumerate(self.names) if i < len(self._paths)}
            rec.scene(now_ns, positions, obstacles, no_fly=no_fly, tracks=tracks,
                      paths=paths, locations=locations)
