"""The simulator's part of a mission file, parsed once into frozen dataclasses.

A mission TOML is shared with the planner. The simulator reads these tables and
ignores the others (the planner owns them)::

    [mission]            origin = { lat_deg, lon_deg, alt_m }   (geodetic origin of world NED)
    [[vehicles]]         name, spawn_ned_m, spawn_yaw_deg, link = { loss, latency_ms }
    [world]              terrain = {...}, [[world.obstacles]], wind = {...}
    [sim]                airframe, physics_rate_hz, vehicle_radius_m, seed
    [sim.params]         PX4 parameter overrides (MIS_TAKEOFF_ALT, COM_OF_LOSS_T, ...)
    [sim.sensor]         obstacle sensor: range_m, fov_deg, noise_std_m, rate_hz, report_ids
    [sim.link]           default link faults: loss, latency_ms

Every check lives here; a bad value raises :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_sim.airframe import Airframe, load_airframe
from sitl_sim.errors import ConfigError
from sitl_sim.world import Obstacle, Peak, SensorConfig, Terrain, Wind

__all__ = [
    "Origin",
    "LinkFaults",
    "VehicleSpawn",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "default_scenario",
    "PLANNER_VEHICLE_KEYS",
    "TableReader",
]

# keys of a [[vehicles]] entry that belong to the planner; the simulator skips them
PLANNER_VEHICLE_KEYS = frozenset({"connection", "autopilot"})


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the common world NED frame."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0  # probability that a frame is dropped, each direction
    latency_ms: float = 0.0  # one-way delay in vehicle time


@dataclass(frozen=True)
class VehicleSpawn:
    name: str
    spawn_ned_m: tuple[float, float, float]
    spawn_yaw_rad: float = 0.0
    link: LinkFaults = field(default_factory=LinkFaults)


@dataclass(frozen=True)
class Scenario:
    vehicles: tuple[VehicleSpawn, ...]
    airframe: Airframe
    origin: Origin = field(default_factory=Origin)
    obstacles: tuple[Obstacle, ...] = ()
    terrain: Terrain | None = None
    wind: Wind = field(default_factory=Wind)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    params: tuple[tuple[str, float], ...] = ()
    physics_rate_hz: float = 500.0
    vehicle_radius_m: float = 0.3
    seed: int = 0
    source: str = "<default>"


class TableReader:
    """Typed access to a TOML table with error messages that name the dotted key."""

    def __init__(self, src: str, data: dict[str, Any], prefix: str) -> None:
        self.src, self.data, self.prefix = src, data, prefix

    def key(self, k: str) -> str:
        return f"{self.prefix}.{k}" if self.prefix else k

    def fail(self, k: str, problem: str) -> ConfigError:
        return ConfigError(self.src, self.key(k), problem)

    def only(self, allowed: set[str] | frozenset[str]) -> None:
        for k in self.data:
            if k not in allowed:
                raise self.fail(k, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def table(self, k: str) -> "TableReader":
        v = self.data.get(k, {})
        if not isinstance(v, dict):
            raise self.fail(k, f"expected a table, got {type(v).__name__}")
        return TableReader(self.src, v, self.key(k))

    def number(
        self, k: str, default: float | None = None, *, lo: float | None = None,
        hi: float | None = None, lo_open: bool = False,
    ) -> float:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(k, f"expected a number, got {v!r}")
        x = float(v)
        if not math.isfinite(x) and not (hi is None and x == math.inf):
            raise self.fail(k, f"must be finite, got {x}")
        if lo is not None and (x < lo or (lo_open and x == lo)):
            raise self.fail(k, f"must be {'>' if lo_open else '>='} {lo}, got {x}")
        if hi is not None and x > hi:
            raise self.fail(k, f"must be <= {hi}, got {x}")
        return x

    def integer(self, k: str, default: int) -> int:
        v = self.data.get(k, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(k, f"expected an integer, got {v!r}")
        return v

    def boolean(self, k: str, default: bool) -> bool:
        v = self.data.get(k, default)
        if not isinstance(v, bool):
            raise self.fail(k, f"expected true or false, got {v!r}")
        return v

    def string(self, k: str, default: str | None = None) -> str:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if not isinstance(v, str) or not v:
            raise self.fail(k, f"expected a non-empty string, got {v!r}")
        return v

    def vector(self, k: str, n: int, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        if k not in self.data:
            if default is None:
                raise self.fail(k, "missing")
            return default
        v = self.data[k]
        if not isinstance(v, list) or len(v) != n:
            raise self.fail(k, f"expected a list of {n} numbers, got {v!r}")
        out = []
        for i, e in enumerate(v):
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e):
                raise self.fail(f"{k}[{i}]", f"expected a finite number, got {e!r}")
            out.append(float(e))
        return tuple(out)

    def array_of_tables(self, k: str) -> list["TableReader"]:
        v = self.data.get(k, [])
        if not isinstance(v, list):
            raise self.fail(k, "expected an array of tables ([[...]])")
        out = []
        for i, e in enumerate(v):
            if not isinstance(e, dict):
                raise self.fail(f"{k}[{i}]", "expected a table")
            out.append(TableReader(self.src, e, f"{self.key(k)}[{i}]"))
        return out


def _link(r: TableReader, default: LinkFaults) -> LinkFaults:
    r.only({"loss", "latency_ms"})
    return LinkFaults(
        loss=r.number("loss", default.loss, lo=0.0, hi=1.0),
        latency_ms=r.number("latency_ms", default.latency_ms, lo=0.0, hi=10_000.0),
    )


def _obstacle(r: TableReader, index: int) -> Obstacle:
    r.only({"id", "kind", "center_ned_m", "radius_m", "height_m", "velocity_ned_m_s",
            "path_ned_m", "path_speed_m_s", "known"})
    kind = r.string("kind")
    if kind not in ("sphere", "cylinder"):
        raise r.fail("kind", f"must be 'sphere' or 'cylinder', got {kind!r}")
    path_raw = r.data.get("path_ned_m", [])
    if not isinstance(path_raw, list):
        raise r.fail("path_ned_m", "expected a list of [n, e, d] points")
    path = []
    for i, pt in enumerate(path_raw):
        sub = TableReader(r.src, {"p": pt}, r.key(f"path_ned_m[{i}]"))
        path.append(sub.vector("p", 3))
    velocity = r.vector("velocity_ned_m_s", 3, (0.0, 0.0, 0.0))
    if path and any(velocity):
        raise r.fail("path_ned_m", "give either velocity_ned_m_s or path_ned_m, not both")
    speed = r.number("path_speed_m_s", 1.0 if path else 0.0, lo=0.0)
    return Obstacle(
        obstacle_id=r.integer("id", index + 1),
        kind=kind,
        center_ned_m=r.vector("center_ned_m", 3),  # type: ignore[arg-type]
        radius_m=r.number("radius_m", lo=0.0, lo_open=True),
        height_m=r.number("height_m", math.inf, lo=0.0, lo_open=True),
        velocity_ned_m_s=velocity,  # type: ignore[arg-type]
        path_ned_m=tuple(path),  # type: ignore[arg-type]
        path_speed_m_s=speed,
        known=r.boolean("known", True),
    )


def _terrain(r: TableReader) -> Terrain | None:
    if not r.data:
        return None
    r.only({"kind", "a", "b", "e", "f", "g", "horizontal_scale_m", "vertical_scale_m", "peaks"})
    kind = r.string("kind", "seed001")
    if kind != "seed001":
        raise r.fail("kind", f"only 'seed001' terrain is known, got {kind!r}")
    peaks = []
    for pr in r.array_of_tables("peaks"):
        pr.only({"height_m", "north_m", "east_m", "sigma_north_m", "sigma_east_m"})
        peaks.append(Peak(
            height_m=pr.number("height_m"),
            north_m=pr.number("north_m"),
            east_m=pr.number("east_m"),
            sigma_north_m=pr.number("sigma_north_m", lo=0.0, lo_open=True),
            sigma_east_m=pr.number("sigma_east_m", lo=0.0, lo_open=True),
        ))
    return Terrain(
        a=r.number("a", 0.0), b=r.number("b", 0.0), e=r.number("e", 0.0),
        f=r.number("f", 0.0), g=r.number("g", 0.0),
        horizontal_scale_m=r.number("horizontal_scale_m", 1.0, lo=0.0, lo_open=True),
        vertical_scale_m=r.number("vertical_scale_m", 1.0, lo=0.0),
        peaks=tuple(peaks),
    )


def parse_scenario(data: dict[str, Any], src: str, base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from a parsed mission TOML (only the simulator's tables)."""
    root = TableReader(src, data, "")
    mission = root.table("mission")
    origin_r = mission.table("origin")
    origin_r.only({"lat_deg", "lon_deg", "alt_m"})
    d = Origin()
    origin = Origin(
        lat_deg=origin_r.number("lat_deg", d.lat_deg, lo=-89.0, hi=89.0),
        lon_deg=origin_r.number("lon_deg", d.lon_deg, lo=-180.0, hi=180.0),
        alt_m=origin_r.number("alt_m", d.alt_m, lo=-500.0, hi=9000.0),
    )

    sim = root.table("sim")
    sim.only({"airframe", "physics_rate_hz", "vehicle_radius_m", "seed", "params", "sensor",
              "link"})
    default_link = _link(sim.table("link"), LinkFaults())

    vehicles_r = root.array_of_tables("vehicles")
    if not vehicles_r:
        raise root.fail("vehicles", "at least one [[vehicles]] entry is required")
    vehicles = []
    names: set[str] = set()
    for i, vr in enumerate(vehicles_r):
        vr.only({"name", "spawn_ned_m", "spawn_yaw_deg", "link"} | PLANNER_VEHICLE_KEYS)
        name = vr.string("name", f"uav{i + 1}")
        if name in names:
            raise vr.fail("name", f"duplicate vehicle name {name!r}")
        names.add(name)
        vehicles.append(VehicleSpawn(
            name=name,
            spawn_ned_m=vr.vector("spawn_ned_m", 3),  # type: ignore[arg-type]
            spawn_yaw_rad=math.radians(vr.number("spawn_yaw_deg", 0.0, lo=-360.0, hi=360.0)),
            link=_link(vr.table("link"), default_link),
        ))

    world = root.table("world")
    world.only({"obstacles", "terrain", "wind"})
    obstacles = tuple(_obstacle(o, i) for i, o in enumerate(world.array_of_tables("obstacles")))
    ids = [o.obstacle_id for o in obstacles]
    if len(set(ids)) != len(ids):
        raise world.fail("obstacles", f"obstacle ids must be unique, got {ids}")
    wind_r = world.table("wind")
    wind_r.only({"mean_ned_m_s", "gust_std_m_s", "gust_time_constant_s", "seed"})
    wind = Wind(
        mean_ned_m_s=wind_r.vector("mean_ned_m_s", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        gust_std_m_s=wind_r.number("gust_std_m_s", 0.0, lo=0.0, hi=30.0),
        gust_time_constant_s=wind_r.number("gust_time_constant_s", 2.0, lo=0.0, lo_open=True),
        seed=wind_r.integer("seed", 0),
    )

    sensor_r = sim.table("sensor")
    sensor_r.only({"enabled", "range_m", "fov_deg", "noise_std_m", "rate_hz", "report_ids", "seed"})
    sensor = SensorConfig(
        enabled=sensor_r.boolean("enabled", True),
        range_m=sensor_r.number("range_m", 10.0, lo=0.0, lo_open=True),
        fov_deg=sensor_r.number("fov_deg", 180.0, lo=0.0, lo_open=True, hi=360.0),
        noise_std_m=sensor_r.number("noise_std_m", 0.05, lo=0.0),
        rate_hz=sensor_r.number("rate_hz", 10.0, lo=0.0, lo_open=True, hi=100.0),
        report_ids=sensor_r.boolean("report_ids", False),
        seed=sensor_r.integer("seed", 0),
    )

    airframe_name = sim.string("airframe", "seed002_1p4kg")
    af_path = Path(airframe_name)
    if af_path.suffix == ".toml" and not af_path.is_absolute() and base_dir is not None:
        af_path = base_dir / af_path
    try:
        airframe = load_airframe(af_path if af_path.suffix == ".toml" else airframe_name)
    except ConfigError as exc:
        raise ConfigError(src, "sim.airframe", str(exc)) from exc

    params_r = sim.table("params")
    from sitl_sim.params import PARAM_DEFAULTS  # local import: params imports nothing of ours

    params = []
    for k in params_r.data:
        if k not in PARAM_DEFAULTS:
            raise params_r.fail(k, f"unknown parameter (known: {', '.join(sorted(PARAM_DEFAULTS))})")
        params.append((k, params_r.number(k)))

    return Scenario(
        vehicles=tuple(vehicles),
        airframe=airframe,
        origin=origin,
        obstacles=obstacles,
        terrain=_terrain(world.table("terrain")),
        wind=wind,
        sensor=sensor,
        params=tuple(params),
        physics_rate_hz=sim.number("physics_rate_hz", 500.0, lo=500.0, hi=5000.0),
        vehicle_radius_m=sim.number("vehicle_radius_m", 0.3, lo=0.0, lo_open=True),
        seed=sim.integer("seed", 0),
        source=src,
    )


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", "no such file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "<toml>", f"not valid TOML: {exc}") from exc
    return parse_scenario(data, str(p), p.parent)


def default_scenario(n_vehicles: int, spacing_m: float = 3.0, airframe: str = "seed002_1p4kg") -> Scenario:
    """N vehicles on a line along east, ``spacing_m`` apart, no obstacles."""
    if n_vehicles < 1:
        raise ConfigError("--vehicles", "vehicles", f"must be >= 1, got {n_vehicles}")
    vehicles = tuple(
        VehicleSpawn(name=f"uav{i + 1}", spawn_ned_m=(0.0, spacing_m * i, 0.0))
        for i in range(n_vehicles)
    )
    return Scenario(vehicles=vehicles, airframe=load_airframe(airframe))
