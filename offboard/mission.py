"""Mission files (``config/missions/*.toml``) parsed once into frozen dataclasses.

The file is shared with the simulator. The tables both programs read (origin,
vehicles, world items) go through :mod:`offboard.common.missionfile`; this module reads
the service's tables and checks every key. The simulator's own tables (``[sim]``,
``[world.wind]``, a vehicle's ``spawn_yaw_deg`` and ``link``) are left to it; here they
must only be tables. A bad file raises :class:`MissionError` whose one-line message
names the key::

    [mission]    name, origin, takeoff_alt_m, time_limit_s, log_path, frame,
                 client_base_port, link_timeout_s, ready_timeout_s
    [[vehicles]] name, spawn_ned_m, connection, autopilot ("px4" | "ardupilot"), sysid
                 (index + 1), compid (1), and a goal of its own: goal_ned_m, or
                 waypoints_ned_m (+ times_s)
    [formation]  shape ("tetrahedron" | "line" | "polygon") and size_m, or offsets_ned_m
    [goal]       the formation centre's point_ned_m, or waypoints_ned_m (+ times_s);
                 radius_m, hold_s
    [planner]    kind (a registered planner), rate_hz, budget_s, [planner.<kind>] its
                 typed parameters
    [safety]     v_max_m_s, d_safe_obstacle_m, d_safe_vehicle_m, max_setpoint_step_m_s,
                 max_fallbacks, and the bounds a flight must keep:
                 min_obstacle_clearance_m, min_separation_m, max_formation_error_m,
                 settle_s; [safety.filter], [safety.evasion], [safety.liveness] the safety layer's
                 typed parameters (:mod:`offboard.safety.params`)
    [world]      obstacles, no-fly zones and terrain (known ones are given to the planner)
    [tracking]   enabled (true), model ("cv" | "imm"), and the tracker's settings (see
                 :class:`offboard.estimation.tracker_config.TrackerConfig`)

A mission either has a formation and a goal for its centre, or a goal per vehicle
(and no formation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.common.config import ConfigError, TableReader
from offboard.common.geometry import (
    NoFlyZone,
    Obstacle,
    Terrain,
    ground_down_m,
    point_clearance_m,
)
from offboard.common.missionfile import (
    MISSION_KEYS,
    TOP_KEYS,
    Origin,
    WorldItems,
    parse_origin,
    parse_vehicle_name,
    parse_world,
    read_mission_toml,
    signing_keys,
    vehicle_tables,
)
from offboard.estimation.tracker_config import TrackerConfig
from offboard.planning import registry
from offboard.planning.params import parse_params
from offboard.safety.params import EvasionParams, FilterParams, LivenessParams

__all__ = [
    "MissionError",
    "RouteConfig",
    "VehicleConfig",
    "GoalConfig",
    "PlannerConfig",
    "SafetyConfig",
    "Mission",
    "load_mission",
    "parse_mission",
    "formation_offsets",
]

MissionError = ConfigError  # one error type for both halves of the file

_AUTOPILOTS = ("px4", "ardupilot")
_MIN_SPAWN_SPACING_M = 1.0  # closer, two airframes overlap before they take off


@dataclass(frozen=True)
class RouteConfig:
    """Waypoints in world NED, flown in turn; optional times since mission start."""

    waypoints_ned_m: tuple[tuple[float, float, float], ...]
    times_s: tuple[float, ...] | None = None

    @property
    def final_ned_m(self) -> tuple[float, float, float]:
        return self.waypoints_ned_m[-1]


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    index: int
    sysid: int  # the vehicle's MAVLink system id
    connection: str  # udpin:HOST:PORT (listen), udpout: or tcp:HOST:PORT, or DEVICE:BAUD
    autopilot: str  # "px4" | "ardupilot"
    spawn_ned_m: tuple[float, float, float]
    route: RouteConfig | None = None  # the vehicle's own goal, when the mission has no formation
    compid: int = 1  # its autopilot's component id
    # MAVLink 2 signing key (signing_key_file), or None: frames unsigned
    signing_key: bytes | None = field(default=None, repr=False)


@dataclass(frozen=True)
class GoalConfig:
    centre: RouteConfig | None  # the formation centre's route; None with per-vehicle goals
    radius_m: float
    hold_s: float


@dataclass(frozen=True)
class PlannerConfig:
    kind: str
    rate_hz: float
    budget_s: float  # wall time a tick's plan() may take before the guard falls back
    params: Any  # the planner's own parameter dataclass (see offboard.planning.registry)


@dataclass(frozen=True)
class SafetyConfig:
    v_max_m_s: float
    d_safe_obstacle_m: float
    d_safe_vehicle_m: float
    min_obstacle_clearance_m: float
    min_separation_m: float
    max_formation_error_m: float
    settle_s: float  # time after mission start and after each obstacle before the formation bound applies
    max_setpoint_step_m_s: float  # largest change of a vehicle's velocity setpoint per tick
    max_fallbacks: int  # consecutive guard fallbacks before the fleet aborts
    # the safety layer's filter and evasion ([safety.filter], [safety.evasion])
    filter: FilterParams = field(default_factory=FilterParams)
    evasion: EvasionParams = field(default_factory=EvasionParams)
    liveness: LivenessParams = field(default_factory=LivenessParams)


@dataclass(frozen=True)
class Mission:
    name: str
    source: str
    text: str
    origin: Origin
    vehicles: tuple[VehicleConfig, ...]
    formation_offsets_ned_m: tuple[tuple[float, float, float], ...] | None
    goal: GoalConfig
    planner: PlannerConfig
    safety: SafetyConfig
    world: WorldItems
    takeoff_alt_m: float
    time_limit_s: float
    log_path: str
    frame: str  # "home_position" | "spawn"
    client_base_port: int
    # no valid frame from a vehicle for this long: lost. Wall time, divided by --speed
    # for a faster simulator (at least 0.5 s): a link that falls silent stops vehicle
    # time with it, so vehicle time could not tell
    link_timeout_s: float
    # how long a vehicle may take to report it can arm (vehicle time; ArduPilot's EKF
    # needs ~30 s after boot), and to accept the arm command once it does
    ready_timeout_s: float = 120.0
    # the obstacle tracker's settings; None: tracking off (detections reach no planner)
    tracking: TrackerConfig | None = field(default_factory=TrackerConfig)

    @property
    def known_obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.world.obstacles if o.known)

    @property
    def no_fly_zones(self) -> tuple[NoFlyZone, ...]:
        return self.world.no_fly_zones

    @property
    def terrain(self) -> Terrain | None:
        return self.world.terrain

    @property
    def has_formation(self) -> bool:
        return self.formation_offsets_ned_m is not None

    @property
    def offsets_array(self) -> NDArray[np.float64] | None:
        if self.formation_offsets_ned_m is None:
            return None
        return np.array(self.formation_offsets_ned_m, dtype=float)

    def final_slots_ned_m(self) -> NDArray[np.float64]:
        """(N, 3) where each vehicle's goal region is centred."""
        if self.goal.centre is not None:
            offsets = self.offsets_array
            assert offsets is not None
            return np.asarray(self.goal.centre.final_ned_m, dtype=float) + offsets
        finals = [v.route.final_ned_m for v in self.vehicles if v.route is not None]
        return np.array(finals, dtype=np.float64)


def formation_offsets(shape: str, n: int, size_m: float) -> list[tuple[float, float, float]]:
    """Offsets from the formation centre (centroid at 0) for a named shape, NED."""
    if shape == "tetrahedron":
        if n != 4:
            raise ValueError(f"a tetrahedron needs 4 vehicles, the mission has {n}")
        a = size_m  # edge length
        h = a * math.sqrt(2.0 / 3.0)  # height; the centroid is h/4 above the base
        r_base = a / math.sqrt(3.0)
        base = [(r_base * math.cos(t), r_base * math.sin(t), h / 4.0)
                for t in (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)]
        return [(0.0, 0.0, -0.75 * h), *base]
    if shape == "line":  # along east, size_m apart
        return [(0.0, (i - (n - 1) / 2.0) * size_m, 0.0) for i in range(n)]
    if shape == "polygon":  # a regular polygon of circumradius size_m, first vertex north
        return [(size_m * math.cos(2 * math.pi * i / n), size_m * math.sin(2 * math.pi * i / n),
                 0.0) for i in range(n)]
    raise ValueError(f"unknown shape {shape!r} (known: tetrahedron, line, polygon)")


def _connection(r: TableReader, key: str, default: str) -> str:
    """pymavlink's connection strings: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, or
    a serial device and its baud rate, DEVICE:BAUD (e.g. /dev/ttyACM0:57600)."""
    c = r.string(key, default)
    kind, _, rest = c.partition(":")
    if kind in ("udpin", "udpout", "tcp"):
        host, _, port_s = rest.rpartition(":")
        if not host:
            raise r.fail(key, f"expected '{kind}:HOST:PORT', got {c!r}")
        try:
            port = int(port_s)
        except ValueError:
            raise r.fail(key, f"port must be an integer, got {port_s!r}") from None
        if not 1 <= port <= 65535:
            raise r.fail(key, f"port must be in 1..65535, got {port}")
        return c
    device, _, baud_s = c.rpartition(":")
    if device.startswith("/") and baud_s.isdigit() and int(baud_s) > 0:
        return c
    raise r.fail(key, "expected 'udpin:HOST:PORT', 'udpout:HOST:PORT', 'tcp:HOST:PORT' or a "
                      f"serial 'DEVICE:BAUD' such as '/dev/ttyACM0:57600', got {c!r}")


def _route(r: TableReader, point_key: str) -> RouteConfig | None:
    """``point_key`` = [n, e, d], or ``waypoints_ned_m`` (+ ``times_s``); None if neither."""
    has_point, has_wps = point_key in r.data, "waypoints_ned_m" in r.data
    if has_point and has_wps:
        raise r.fail(point_key, f"give either {point_key} or waypoints_ned_m, not both")
    if has_point:
        if "times_s" in r.data:
            raise r.fail("times_s", "times_s goes with waypoints_ned_m")
        return RouteConfig((r.vector(point_key, 3),))  # type: ignore[arg-type]
    if not has_wps:
        if "times_s" in r.data:
            raise r.fail("times_s", "times_s goes with waypoints_ned_m")
        return None
    wps = r.points("waypoints_ned_m")
    times = None
    if "times_s" in r.data:
        times = r.numbers("times_s", len(wps), lo=0.0)
        if any(b <= a for a, b in zip(times, times[1:])):
            raise r.fail("times_s", f"must increase strictly, got {list(times)}")
    return RouteConfig(wps, times)  # type: ignore[arg-type]


def _planner(root: TableReader, base_dir: Path | None) -> PlannerConfig:
    p = root.table("planner")
    kind = p.string("kind", "nsb")
    try:
        spec = registry.get_spec(kind)
    except KeyError as exc:
        raise p.fail("kind", str(exc.args[0])) from None
    known = set(registry.kinds())
    p.only({"kind", "rate_hz", "budget_s"} | known)
    rate = p.number("rate_hz", 25.0, lo=20.0, hi=200.0)
    budget = p.number("budget_s", 0.5 / rate, lo=0.0, lo_open=True, hi=1.0 / rate)
    params = None
    for k in sorted(known & set(p.data)):  # every planner's table is checked, the chosen one used
        table = p.table(k)
        other = registry.get_spec(k)
        parsed = parse_params(other.params_type, table.data, p.src, table.prefix, base_dir)
        if k == kind:
            params = parsed
    if params is None:
        params = parse_params(spec.params_type, {}, p.src, p.key(kind), base_dir)
    return PlannerConfig(kind, rate, budget, params)


def parse_mission(data: dict[str, Any], src: str, text: str = "",
                  base_dir: Path | None = None, world_only: bool = False) -> Mission:
    """The mission in ``data``. With ``world_only`` a file without any goal (and without a
    formation) passes too, every key and type checked the same: a world for the simulator
    alone (``sitl-sim --mission``), in which each vehicle's goal is where it spawns."""
    root = TableReader(src, data, "")
    root.only(TOP_KEYS)
    m = root.table("mission")
    m.only(MISSION_KEYS)
    origin = parse_origin(root)
    world = parse_world(root)
    root.table("sim")  # the simulator's own table: it checks the contents
    name = m.string("name", Path(src).stem)
    client_base = m.integer("client_base_port", 14540, lo=1024, hi=65000)
    frame = m.string("frame", "home_position")
    if frame not in ("home_position", "spawn"):
        raise m.fail("frame", f"must be 'home_position' or 'spawn', got {frame!r}")

    vehicles = []
    keys = signing_keys(root, base_dir)
    for i, vr in enumerate(vehicle_tables(root)):
        autopilot = vr.string("autopilot", "px4")
        if autopilot not in _AUTOPILOTS:
            raise vr.fail("autopilot", f"must be one of {_AUTOPILOTS}, got {autopilot!r}")
        vr.table("link")  # the simulator's link faults: a table
        vr.number("spawn_yaw_deg", 0.0, lo=-360.0, hi=360.0)
        vehicles.append(VehicleConfig(
            name=parse_vehicle_name(vr, i), index=i,
            sysid=vr.integer("sysid", i + 1, lo=1, hi=255),
            compid=vr.integer("compid", 1, lo=1, hi=255),
            connection=_connection(vr, "connection", f"udpin:127.0.0.1:{client_base + i}"),
            autopilot=autopilot,
            spawn_ned_m=vr.vector("spawn_ned_m", 3),  # type: ignore[arg-type]
            route=_route(vr, "goal_ned_m"), signing_key=keys[i]))
    n = len(vehicles)
    conns = [v.connection for v in vehicles]
    if len(set(conns)) != n:
        raise root.fail("vehicles", f"two vehicles share a connection: {conns}")
    ids = [v.sysid for v in vehicles]
    for i, sid in enumerate(ids):
        if sid in ids[:i]:
            raise root.fail(f"vehicles[{i}].sysid", f"{sid} is also vehicles[{ids.index(sid)}]'s; "
                            "each vehicle needs its own MAVLink system id")
    spawns = [v.spawn_ned_m for v in vehicles]
    for i, a in enumerate(spawns):
        for j in range(i):
            if math.dist(a, spawns[j]) < _MIN_SPAWN_SPACING_M:
                raise root.fail(f"vehicles[{i}].spawn_ned_m",
                                f"{math.dist(a, spawns[j]):.2f} m from vehicles[{j}]; vehicles "
                                f"must spawn at least {_MIN_SPAWN_SPACING_M} m apart")

    g = root.table("goal")
    g.only({"point_ned_m", "waypoints_ned_m", "times_s", "radius_m", "hold_s"})
    centre = _route(g, "point_ned_m")
    own = [v.route is not None for v in vehicles]
    if centre is not None and any(own):
        raise root.fail(f"vehicles[{own.index(True)}].goal_ned_m",
                        "a mission has either a goal for the formation centre ([goal]) or a "
                        "goal per vehicle, not both")
    staying = world_only and centre is None and not any(own) and not root.table("formation").data
    if staying:
        vehicles = [replace(v, route=RouteConfig((v.spawn_ned_m,))) for v in vehicles]
        own = [True] * n
    if centre is None and not all(own):
        if not any(own):
            raise g.fail("point_ned_m", "missing: give the formation centre's point_ned_m or "
                                        "waypoints_ned_m, or a goal_ned_m for every vehicle")
        raise root.fail(f"vehicles[{own.index(False)}].goal_ned_m",
                        "missing: with per-vehicle goals every vehicle needs one")
    goal = GoalConfig(centre=centre, radius_m=g.number("radius_m", 2.0, lo=0.0, lo_open=True),
                      hold_s=g.number("hold_s", 2.0, lo=0.0))

    f = root.table("formation")
    f.only({"shape", "size_m", "offsets_ned_m"})
    offsets: list[tuple[float, ...]] | None
    if centre is None:
        if f.data:
            raise f.fail(next(iter(f.data)), "a mission with per-vehicle goals has no formation")
        offsets = None
    elif "offsets_ned_m" in f.data:
        if "shape" in f.data:
            raise f.fail("shape", "give either shape or offsets_ned_m, not both")
        offsets = list(f.points("offsets_ned_m"))
        if len(offsets) != n:
            raise f.fail("offsets_ned_m", f"expected {n} offsets (one per vehicle), "
                                          f"got {len(offsets)}")
    else:
        shape = f.string("shape")
        size = f.number("size_m", lo=0.0, lo_open=True)
        try:
            offsets = [tuple(o) for o in formation_offsets(shape, n, size)]
        except ValueError as exc:
            raise f.fail("shape", str(exc)) from None

    s = root.table("safety")
    s.only({"v_max_m_s", "d_safe_obstacle_m", "d_safe_vehicle_m", "min_obstacle_clearance_m",
            "min_separation_m", "max_formation_error_m", "settle_s", "max_setpoint_step_m_s",
            "max_fallbacks", "filter", "evasion", "liveness"})
    v_max = s.number("v_max_m_s", 5.0, lo=0.0, lo_open=True, hi=30.0)
    safety = SafetyConfig(
        v_max_m_s=v_max,
        d_safe_obstacle_m=s.number("d_safe_obstacle_m", 3.0, lo=0.0, lo_open=True),
        d_safe_vehicle_m=s.number("d_safe_vehicle_m", 2.0, lo=0.0, lo_open=True),
        min_obstacle_clearance_m=s.number("min_obstacle_clearance_m", 0.5, lo=0.0),
        min_separation_m=s.number("min_separation_m", 1.0, lo=0.0),
        max_formation_error_m=s.number("max_formation_error_m", 1.0, lo=0.0, lo_open=True),
        settle_s=s.number("settle_s", 10.0, lo=0.0),
        max_setpoint_step_m_s=s.number("max_setpoint_step_m_s", v_max, lo=0.0, lo_open=True),
        max_fallbacks=s.integer("max_fallbacks", 5, lo=1),
        filter=parse_params(FilterParams, s.table("filter").data, src, "safety.filter",
                            base_dir),
        evasion=parse_params(EvasionParams, s.table("evasion").data, src, "safety.evasion",
                             base_dir),
        liveness=parse_params(LivenessParams, s.table("liveness").data, src,
                              "safety.liveness", base_dir),
    )
    if safety.min_separation_m >= safety.d_safe_vehicle_m:
        raise s.fail("min_separation_m", "must be below d_safe_vehicle_m")
    if offsets is not None:
        for i, off in enumerate(offsets):
            for j in range(i):
                d = math.dist(off, offsets[j])
                if d < safety.d_safe_vehicle_m:
                    raise f.fail("offsets_ned_m" if "offsets_ned_m" in f.data else "size_m",
                                 f"vehicles {j} and {i} sit {d:.2f} m apart in the formation, "
                                 f"inside d_safe_vehicle_m = {safety.d_safe_vehicle_m}")
    elif not staying:
        finals = [v.route.final_ned_m for v in vehicles if v.route is not None]
        for i, fin in enumerate(finals):
            for j in range(i):
                d = math.dist(fin, finals[j])
                if d < safety.d_safe_vehicle_m:
                    raise root.fail(f"vehicles[{i}].goal_ned_m",
                                    f"{d:.2f} m from the goal of vehicles[{j}], inside "
                                    f"d_safe_vehicle_m = {safety.d_safe_vehicle_m}")

    check_goals_reachable(root, vehicles, centre, offsets, goal, safety, world, staying)
    tracking = _tracking(root)
    return Mission(
        name=name, source=src, text=text, origin=origin, vehicles=tuple(vehicles),
        formation_offsets_ned_m=None if offsets is None else tuple(
            (float(o[0]), float(o[1]), float(o[2])) for o in offsets),
        goal=goal, planner=_planner(root, base_dir), safety=safety, world=world,
        takeoff_alt_m=m.number("takeoff_alt_m", 5.0, lo=1.0, hi=120.0),
        time_limit_s=m.number("time_limit_s", 300.0, lo=1.0),
        log_path=m.string("log_path", f"logs/{name}.mcap"),
        frame=frame, client_base_port=client_base,
        link_timeout_s=m.number("link_timeout_s", 3.0, lo=0.5, hi=60.0),
        ready_timeout_s=m.number("ready_timeout_s", 120.0, lo=1.0, hi=3600.0),
        tracking=tracking,
    )


def check_goals_reachable(root: TableReader, vehicles: list[VehicleConfig],
                          centre: RouteConfig | None,
                          offsets: list[tuple[float, ...]] | None, goal: GoalConfig,
                          safety: SafetyConfig, world: WorldItems, staying: bool) -> None:
    """Every waypoint and goal of every vehicle (a formation's: the centre's point plus
    the vehicle's slot) must be reachable: not inside a declared static obstacle or a
    no-fly zone, not under the terrain, and, with the safety filter on, its goal region
    not wholly inside the margin the filter keeps from them. A vehicle that could never
    get there would fly to the time limit instead."""
    if staying:
        return
    fp = safety.filter
    bodies: list[tuple[str, Any, tuple[float, float, float], float]] = []
    for o in world.obstacles:
        if o.known and not o.moving:  # a moving one passes: its path is no wall
            bodies.append((f"obstacle {o.obstacle_id} ({o.kind}, radius {o.radius_m:g} m at "
                           f"{list(o.center_ned_m)})", o, o.center_ned_m,
                           fp.obstacle_margin_m if fp.enabled else 0.0))
    for z in world.no_fly_zones:
        bodies.append((f"no-fly zone {z.zone_id} (radius {z.radius_m:g} m about "
                       f"{list(z.center_ne_m)})", z.as_obstacle(),
                       (z.center_ne_m[0], z.center_ne_m[1], 0.0),
                       fp.no_fly_margin_m if fp.enabled else 0.0))
    floor = fp.floor_m if fp.enabled else 0.0
    for v in vehicles:
        if centre is not None:
            assert offsets is not None
            off = offsets[v.index]
            points = [(f"goal.{'point_ned_m' if len(centre.waypoints_ned_m) == 1 else 'waypoints_ned_m'}"
                       f" (the slot of {v.name})",
                       tuple(w[k] + off[k] for k in range(3))) for w in centre.waypoints_ned_m]
        elif v.route is not None:
            key = ("goal_ned_m" if len(v.route.waypoints_ned_m) == 1 else "waypoints_ned_m")
            points = [(f"vehicles[{v.index}].{key} ({v.name})", w)
                      for w in v.route.waypoints_ned_m]
        else:
            continue
        for key, p in points:
            where = [round(float(x), 3) for x in p]
            for what, shape, c, margin in bodies:
                d = point_clearance_m(p, shape, c)
                if d < 0.0:
                    raise root.fail(key, f"{where} is inside {what}: unreachable")
                if d + goal.radius_m < margin:
                    raise root.fail(
                        key, f"{where} is {d:.2f} m from the surface of {what}: with a goal "
                             f"radius of {goal.radius_m:g} m it lies inside the "
                             f"{margin:g} m the safety filter keeps from it "
                             f"([safety.filter] obstacle_margin_m / no_fly_margin_m): "
                             f"unreachable")
            ground = float(ground_down_m(world.terrain, np.array(p[0]), np.array(p[1])))
            height = ground - float(p[2])
            if height < 0.0:
                raise root.fail(key, f"{where} is {-height:.2f} m under the ground: "
                                     f"unreachable")
            if height + goal.radius_m < floor:
                raise root.fail(key, f"{where} is {height:.2f} m above the ground: with a "
                                     f"goal radius of {goal.radius_m:g} m it lies under the "
                                     f"safety filter's floor of {floor:g} m "
                                     f"([safety.filter] floor_m): unreachable")


def _tracking(root: TableReader) -> TrackerConfig | None:
    """The ``[tracking]`` table: on by default, with :class:`TrackerConfig`'s defaults."""
    t = root.table("tracking")
    d = TrackerConfig()
    floats = {  # key: (lower bound, open)
        "measurement_noise_m": (0.0, True), "process_noise_m_s2": (0.0, True),
        "manoeuvre_noise_m_s3": (0.0, True), "initial_speed_m_s": (0.0, True),
        "max_silent_s": (0.0, True), "max_unseen_s": (0.0, True),
        "sensor_range_m": (0.0, True), "obstacle_radius_m": (0.0, False),
        "fleet_exclusion_m": (0.0, False), "declared_exclusion_m": (0.0, False)}
    t.only({"enabled", "model", "gate_probability", "imm_switch_probability",
            "confirm_hits", "confirm_window", "sensor_fov_deg", "detection_point"}
           | set(floats))
    if not t.boolean("enabled", True):
        return None
    model = t.string("model", d.model)
    if model not in ("cv", "imm"):
        raise t.fail("model", f"must be 'cv' or 'imm', got {model!r}")
    point = t.string("detection_point", d.detection_point)
    if point not in ("surface", "centre"):
        raise t.fail("detection_point", f"must be 'surface' or 'centre', got {point!r}")
    values: dict[str, Any] = {k: t.number(k, getattr(d, k), lo=lo, lo_open=open_)
                              for k, (lo, open_) in floats.items()}
    window = t.integer("confirm_window", d.confirm_window, lo=1, hi=64)
    hits = t.integer("confirm_hits", d.confirm_hits, lo=1)
    if hits > window:
        raise t.fail("confirm_hits", f"{hits} hits cannot come in confirm_window = {window}")
    return TrackerConfig(
        model=model, confirm_hits=hits, confirm_window=window, detection_point=point,
        gate_probability=t.number("gate_probability", d.gate_probability, lo=0.5, hi=0.999999),
        imm_switch_probability=t.number("imm_switch_probability", d.imm_switch_probability,
                                        lo=0.0, lo_open=True, hi=0.5),
        sensor_fov_deg=t.number("sensor_fov_deg", d.sensor_fov_deg, lo=0.0, lo_open=True,
                                hi=360.0),
        **values)


def load_mission(path: str | Path, world_only: bool = False) -> Mission:
    """The mission file at ``path`` (see :func:`parse_mission` for ``world_only``)."""
    data, text = read_mission_toml(path)
    return parse_mission(data, str(path), text, Path(path).parent, world_only)
