"""Mission files (``config/missions/*.toml``) parsed once into frozen dataclasses.

The file is shared with the simulator: ``sitl_sim.scenario`` parses the simulator's
part (spawn points, world, sim) and this module the rest. Every check is here. A
bad file raises :class:`MissionError` whose one-line message names the key::

    [mission]    name, origin, takeoff_alt_m, time_limit_s, log_path, frame,
                 client_base_port
    [[vehicles]] name, spawn_ned_m, connection, autopilot ("px4" | "ardupilot")
    [formation]  shape ("tetrahedron" | "line" | "polygon") and size_m, or offsets_ned_m
    [goal]       point_ned_m, or waypoints_ned_m (+ times_s); radius_m, hold_s
    [planner]    kind ("nsb"), rate_hz, [planner.nsb] gains
    [safety]     v_max_m_s, d_safe_obstacle_m, d_safe_vehicle_m, and the bounds a
                 flight must keep: min_obstacle_clearance_m, min_separation_m,
                 max_formation_error_m
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl_sim.errors import ConfigError
from sitl_sim.scenario import Scenario, TableReader, parse_scenario
from sitl_sim.world import Obstacle

__all__ = [
    "MissionError",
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

_TOP_KEYS = {"mission", "vehicles", "formation", "goal", "planner", "safety", "world", "sim"}
_AUTOPILOTS = ("px4", "ardupilot")
_PLANNERS = ("nsb",)


@dataclass(frozen=True)
class VehicleConfig:
    name: str
    index: int
    sysid: int
    connection: str  # "udpin:HOST:PORT" (listen) or "udpout:HOST:PORT"
    autopilot: str  # "px4" | "ardupilot"
    spawn_ned_m: tuple[float, float, float]


@dataclass(frozen=True)
class GoalConfig:
    waypoints_ned_m: tuple[tuple[float, float, float], ...]
    times_s: tuple[float, ...] | None
    radius_m: float
    hold_s: float


@dataclass(frozen=True)
class PlannerConfig:
    kind: str
    rate_hz: float
    params: tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class SafetyConfig:
    v_max_m_s: float
    d_safe_obstacle_m: float
    d_safe_vehicle_m: float
    min_obstacle_clearance_m: float
    min_separation_m: float
    max_formation_error_m: float
    settle_s: float  # time allowed after the last obstacle before the formation bound applies


@dataclass(frozen=True)
class Mission:
    name: str
    source: str
    text: str
    vehicles: tuple[VehicleConfig, ...]
    formation_offsets_ned_m: tuple[tuple[float, float, float], ...]
    goal: GoalConfig
    planner: PlannerConfig
    safety: SafetyConfig
    takeoff_alt_m: float
    time_limit_s: float
    log_path: str
    frame: str  # "home_position" | "spawn"
    client_base_port: int
    scenario: Scenario

    @property
    def known_obstacles(self) -> tuple[Obstacle, ...]:
        return tuple(o for o in self.scenario.obstacles if o.known)

    @property
    def offsets_array(self) -> NDArray[np.float64]:
        return np.array(self.formation_offsets_ned_m, dtype=float)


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
    c = r.string(key, default)
    parts = c.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "udpout"):
        raise r.fail(key, f"expected 'udpin:HOST:PORT' or 'udpout:HOST:PORT', got {c!r}")
    try:
        port = int(parts[2])
    except ValueError:
        raise r.fail(key, f"port must be an integer, got {parts[2]!r}") from None
    if not 1 <= port <= 65535:
        raise r.fail(key, f"port must be in 1..65535, got {port}")
    return c


def parse_mission(data: dict[str, Any], src: str, text: str = "",
                  base_dir: Path | None = None) -> Mission:
    root = TableReader(src, data, "")
    root.only(_TOP_KEYS)
    scenario = parse_scenario(data, src, base_dir)
    m = root.table("mission")
    m.only({"name", "origin", "takeoff_alt_m", "time_limit_s", "log_path", "frame",
            "client_base_port"})
    name = m.string("name", Path(src).stem)
    client_base = m.integer("client_base_port", 14540)
    if not 1024 <= client_base <= 65000:
        raise m.fail("client_base_port", f"must be in 1024..65000, got {client_base}")
    frame = m.string("frame", "home_position")
    if frame not in ("home_position", "spawn"):
        raise m.fail("frame", f"must be 'home_position' or 'spawn', got {frame!r}")

    vehicles = []
    for i, vr in enumerate(root.array_of_tables("vehicles")):
        autopilot = vr.string("autopilot", "px4")
        if autopilot not in _AUTOPILOTS:
            raise vr.fail("autopilot", f"must be one of {_AUTOPILOTS}, got {autopilot!r}")
        sv = scenario.vehicles[i]
        vehicles.append(VehicleConfig(
            name=sv.name, index=i, sysid=i + 1,
            connection=_connection(vr, "connection", f"udpin:127.0.0.1:{client_base + i}"),
            autopilot=autopilot, spawn_ned_m=sv.spawn_ned_m))
    n = len(vehicles)
    conns = [v.connection for v in vehicles]
    if len(set(conns)) != n:
        raise root.fail("vehicles", f"two vehicles share a connection: {conns}")

    f = root.table("formation")
    f.only({"shape", "size_m", "offsets_ned_m"})
    if "offsets_ned_m" in f.data:
        if "shape" in f.data:
            raise f.fail("shape", "give either shape or offsets_ned_m, not both")
        raw = f.data["offsets_ned_m"]
        if not isinstance(raw, list) or len(raw) != n:
            raise f.fail("offsets_ned_m", f"expected {n} offsets (one per vehicle), got {raw!r}")
        offsets = [TableReader(src, {"o": o}, f.key(f"offsets_ned_m[{i}]")).vector("o", 3)
                   for i, o in enumerate(raw)]
    else:
        shape = f.string("shape")
        size = f.number("size_m", lo=0.0, lo_open=True)
        try:
            offsets = formation_offsets(shape, n, size)
        except ValueError as exc:
            raise f.fail("shape", str(exc)) from None
    offsets = [tuple(float(x) for x in o) for o in offsets]

    g = root.table("goal")
    g.only({"point_ned_m", "waypoints_ned_m", "times_s", "radius_m", "hold_s"})
    if ("point_ned_m" in g.data) == ("waypoints_ned_m" in g.data):
        raise g.fail("point_ned_m", "give exactly one of point_ned_m or waypoints_ned_m")
    times: tuple[float, ...] | None = None
    if "point_ned_m" in g.data:
        wps = (g.vector("point_ned_m", 3),)
        if "times_s" in g.data:
            raise g.fail("times_s", "times_s goes with waypoints_ned_m")
    else:
        raw = g.data["waypoints_ned_m"]
        if not isinstance(raw, list) or not raw:
            raise g.fail("waypoints_ned_m", "expected a non-empty list of [n, e, d]")
        wps = tuple(TableReader(src, {"w": w}, g.key(f"waypoints_ned_m[{i}]")).vector("w", 3)
                    for i, w in enumerate(raw))
        if "times_s" in g.data:
            traw = g.data["times_s"]
            if not isinstance(traw, list) or len(traw) != len(wps):
                raise g.fail("times_s", f"expected {len(wps)} times, one per waypoint")
            times = tuple(TableReader(src, {"t": t}, g.key(f"times_s[{i}]")).number("t", lo=0.0)
                          for i, t in enumerate(traw))
            if any(b <= a for a, b in zip(times, times[1:])):
                raise g.fail("times_s", f"must increase strictly, got {list(times)}")
    goal = GoalConfig(
        waypoints_ned_m=wps,  # type: ignore[arg-type]
        times_s=times,
        radius_m=g.number("radius_m", 2.0, lo=0.0, lo_open=True),
        hold_s=g.number("hold_s", 2.0, lo=0.0),
    )

    p = root.table("planner")
    p.only({"kind", "rate_hz", "nsb"})
    kind = p.string("kind", "nsb")
    if kind not in _PLANNERS:
        raise p.fail("kind", f"must be one of {_PLANNERS}, got {kind!r}")
    rate = p.number("rate_hz", 25.0, lo=20.0, hi=200.0)
    gains_r = p.table(kind)
    known_gains = {"nsb": {"lambda_o", "lambda_f", "r_d_m", "leader_wait_error_m"}}[kind]
    gains_r.only(known_gains)
    gains = tuple((k, gains_r.number(k, lo=0.0, lo_open=True)) for k in sorted(gains_r.data))

    s = root.table("safety")
    s.only({"v_max_m_s", "d_safe_obstacle_m", "d_safe_vehicle_m", "min_obstacle_clearance_m",
            "min_separation_m", "max_formation_error_m", "settle_s"})
    safety = SafetyConfig(
        v_max_m_s=s.number("v_max_m_s", 5.0, lo=0.0, lo_open=True, hi=30.0),
        d_safe_obstacle_m=s.number("d_safe_obstacle_m", 3.0, lo=0.0, lo_open=True),
        d_safe_vehicle_m=s.number("d_safe_vehicle_m", 2.0, lo=0.0, lo_open=True),
        min_obstacle_clearance_m=s.number("min_obstacle_clearance_m", 0.5, lo=0.0),
        min_separation_m=s.number("min_separation_m", 1.0, lo=0.0),
        max_formation_error_m=s.number("max_formation_error_m", 1.0, lo=0.0, lo_open=True),
        settle_s=s.number("settle_s", 10.0, lo=0.0),
    )
    if safety.min_separation_m >= safety.d_safe_vehicle_m:
        raise s.fail("min_separation_m", "must be below d_safe_vehicle_m")
    for i, a in enumerate(offsets):
        for j in range(i):
            d = math.dist(a, offsets[j])
            if d < safety.d_safe_vehicle_m:
                raise f.fail("offsets_ned_m" if "offsets_ned_m" in f.data else "size_m",
                             f"vehicles {j} and {i} sit {d:.2f} m apart in the formation, "
                             f"inside d_safe_vehicle_m = {safety.d_safe_vehicle_m}")

    return Mission(
        name=name, source=src, text=text, vehicles=tuple(vehicles),
        formation_offsets_ned_m=tuple(offsets),  # type: ignore[arg-type]
        goal=goal, planner=PlannerConfig(kind, rate, gains), safety=safety,
        takeoff_alt_m=m.number("takeoff_alt_m", 5.0, lo=1.0, hi=120.0),
        time_limit_s=m.number("time_limit_s", 300.0, lo=1.0),
        log_path=m.string("log_path", f"logs/{name}.mcap"),
        frame=frame, client_base_port=client_base, scenario=scenario,
    )


def load_mission(path: str | Path) -> Mission:
    p = Path(path)
    if not p.is_file():
        raise MissionError(str(p), "<file>", "no such file")
    text = p.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(str(p), "<toml>", f"not valid TOML: {exc}") from exc
    return parse_mission(data, str(p), text, p.parent)
