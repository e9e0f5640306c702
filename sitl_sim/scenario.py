"""The simulator's part of a mission file, parsed once into frozen dataclasses.

A mission TOML is shared with the planner service. The tables both read (origin,
vehicles, world items) are parsed by :mod:`offboard.common.missionfile`; this module
adds the simulator's own and ignores the service's::

    [mission]            origin = { lat_deg, lon_deg, alt_m }   (geodetic origin of world NED),
                         signing_key_file (MAVLink 2 signing, every vehicle)
    [[vehicles]]         name, spawn_ned_m, spawn_yaw_deg, signing_key_file,
                         link = { loss, latency_ms, outage_after_s }
    [world]              [[world.obstacles]], [[world.no_fly_zones]], terrain = {...},
                         wind = {...}
    [sim]                airframe, physics_rate_hz, vehicle_radius_m, seed
    [sim.params]         PX4 parameter overrides (MIS_TAKEOFF_ALT, COM_OF_LOSS_T, ...)
    [sim.sensor]         obstacle sensor: range_m, fov_deg, noise_std_m, rate_hz, report_ids,
                         report ("surface" | "centre"), detect_vehicles
    [sim.link]           default link faults: loss, latency_ms, outage_after_s

Every check lives here or in the shared reader; a bad value raises :class:`ConfigError`
naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from offboard.common.airframe import Airframe, load_airframe
from offboard.common.config import ConfigError, TableReader
from offboard.common.geometry import NoFlyZone, Obstacle, Terrain, ground_down_m
from offboard.common.missionfile import (
    MISSION_KEYS,
    TOP_KEYS,
    Origin,
    parse_origin,
    parse_vehicle_name,
    parse_world,
    read_mission_toml,
    signing_keys,
    vehicle_tables,
)
from sitl_sim.worldconfig import SensorConfig, Wind

__all__ = [
    "Origin",
    "LinkFaults",
    "VehicleSpawn",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "default_scenario",
]


@dataclass(frozen=True)
class LinkFaults:
    loss: float = 0.0  # probability that a frame is dropped, each direction
    latency_ms: float = 0.0  # one-way delay in vehicle time
    outage_after_s: float = math.inf  # vehicle time from which the link carries nothing


@dataclass(frozen=True)
class VehicleSpawn:
    name: str
    spawn_ned_m: tuple[float, float, float]
    spawn_yaw_rad: float = 0.0
    link: LinkFaults = field(default_factory=LinkFaults)
    sysid: int = 0  # its MAVLink system id; 0: index + 1
    # MAVLink 2 signing key: with one, only frames signed with it are accepted
    signing_key: bytes | None = field(default=None, repr=False)


@dataclass(frozen=True)
class Scenario:
    vehicles: tuple[VehicleSpawn, ...]
    airframe: Airframe
    origin: Origin = field(default_factory=Origin)
    obstacles: tuple[Obstacle, ...] = ()
    no_fly_zones: tuple[NoFlyZone, ...] = ()
    terrain: Terrain | None = None
    wind: Wind = field(default_factory=Wind)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    params: tuple[tuple[str, float], ...] = ()
    physics_rate_hz: float = 500.0
    vehicle_radius_m: float = 0.3
    seed: int = 0
    source: str = "<default>"


def _link(r: TableReader, default: LinkFaults) -> LinkFaults:
    r.only({"loss", "latency_ms", "outage_after_s"})
    return LinkFaults(
        loss=r.number("loss", default.loss, lo=0.0, hi=1.0),
        latency_ms=r.number("latency_ms", default.latency_ms, lo=0.0, hi=10_000.0),
        outage_after_s=r.number("outage_after_s", default.outage_after_s, lo=0.0),
    )


def parse_scenario(data: dict[str, Any], src: str, base_dir: Path | None = None) -> Scenario:
    """Build a :class:`Scenario` from a parsed mission TOML (only the simulator's tables)."""
    root = TableReader(src, data, "")
    root.only(TOP_KEYS)
    root.table("mission").only(MISSION_KEYS)
    origin = parse_origin(root)

    sim = root.table("sim")
    sim.only({"airframe", "physics_rate_hz", "vehicle_radius_m", "seed", "params", "sensor",
              "link"})
    default_link = _link(sim.table("link"), LinkFaults())

    vehicles = []
    keys = signing_keys(root, base_dir)
    for i, vr in enumerate(vehicle_tables(root)):
        vehicles.append(VehicleSpawn(
            name=parse_vehicle_name(vr, i),
            spawn_ned_m=vr.vector("spawn_ned_m", 3),  # type: ignore[arg-type]
            spawn_yaw_rad=math.radians(vr.number("spawn_yaw_deg", 0.0, lo=-360.0, hi=360.0)),
            link=_link(vr.table("link"), default_link),
            sysid=vr.integer("sysid", i + 1, lo=1, hi=255),
            signing_key=keys[i],
        ))
        if vehicles[-1].sysid in [v.sysid for v in vehicles[:-1]]:
            raise vr.fail("sysid", f"{vehicles[-1].sysid} is taken by another vehicle; each "
                          "vehicle needs its own MAVLink system id")

    items = parse_world(root)
    world = root.table("world")
    wind_r = world.table("wind")
    wind_r.only({"mean_ned_m_s", "gust_std_m_s", "gust_time_constant_s", "seed"})
    wind = Wind(
        mean_ned_m_s=wind_r.vector("mean_ned_m_s", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        gust_std_m_s=wind_r.number("gust_std_m_s", 0.0, lo=0.0, hi=30.0),
        gust_time_constant_s=wind_r.number("gust_time_constant_s", 2.0, lo=0.0, lo_open=True),
        seed=wind_r.integer("seed", 0),
    )

    sensor_r = sim.table("sensor")
    sensor_r.only({"enabled", "range_m", "fov_deg", "noise_std_m", "rate_hz", "report_ids", "seed",
                   "report", "detect_vehicles"})
    report = sensor_r.string("report", "surface")
    if report not in ("surface", "centre"):
        raise sensor_r.fail("report", f"must be 'surface' or 'centre', got {report!r}")
    sensor = SensorConfig(
        enabled=sensor_r.boolean("enabled", True),
        range_m=sensor_r.number("range_m", 10.0, lo=0.0, lo_open=True),
        fov_deg=sensor_r.number("fov_deg", 180.0, lo=0.0, lo_open=True, hi=360.0),
        noise_std_m=sensor_r.number("noise_std_m", 0.05, lo=0.0),
        rate_hz=sensor_r.number("rate_hz", 10.0, lo=0.0, lo_open=True, hi=100.0),
        report_ids=sensor_r.boolean("report_ids", False),
        seed=sensor_r.integer("seed", 0),
        report=report,
        detect_vehicles=sensor_r.boolean("detect_vehicles", False),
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
    # local import: params imports nothing of ours
    from sitl_sim.params import PARAM_DEFAULTS, choice_error

    params = []
    for k in params_r.data:
        if k not in PARAM_DEFAULTS:
            raise params_r.fail(k, f"unknown parameter (known: {', '.join(sorted(PARAM_DEFAULTS))})")
        value = params_r.number(k)
        why = choice_error(k, value)
        if why is not None:
            raise params_r.fail(k, why)
        params.append((k, value))

    radius = sim.number("vehicle_radius_m", 0.3, lo=0.0, lo_open=True)
    # where they really start: a spawn below the ground is lifted onto it (core.py)
    spawns = np.array([v.spawn_ned_m for v in vehicles], dtype=float).reshape(-1, 3)
    spawns[:, 2] = np.minimum(spawns[:, 2],
                              ground_down_m(items.terrain, spawns[:, 0], spawns[:, 1]))
    for j, b in enumerate(vehicles):
        for i, a in enumerate(vehicles[:j]):
            gap = float(np.linalg.norm(spawns[i] - spawns[j]))
            if gap < 2.0 * radius:
                raise ConfigError(src, f"vehicles[{j}].spawn_ned_m",
                                  f"{b.name} spawns {gap:.2f} m from {a.name}, closer than a "
                                  f"vehicle's diameter ({2.0 * radius:g} m, "
                                  "sim.vehicle_radius_m): they would collide at t = 0")
    return Scenario(
        vehicles=tuple(vehicles),
        airframe=airframe,
        origin=origin,
        obstacles=items.obstacles,
        no_fly_zones=items.no_fly_zones,
        terrain=items.terrain,
        wind=wind,
        sensor=sensor,
        params=tuple(params),
        physics_rate_hz=sim.number("physics_rate_hz", 500.0, lo=500.0, hi=5000.0),
        vehicle_radius_m=radius,
        seed=sim.integer("seed", 0),
        source=src,
    )


def load_scenario(path: str | Path) -> Scenario:
    data, _text = read_mission_toml(path)
    return parse_scenario(data, str(path), Path(path).parent)


def default_scenario(n_vehicles: int, spacing_m: float = 3.0, airframe: str = "seed002_1p4kg") -> Scenario:
    """N vehicles on a line along east, ``spacing_m`` apart, no obstacles."""
    if n_vehicles < 1:
        raise ConfigError("--vehicles", "vehicles", f"must be >= 1, got {n_vehicles}")
    vehicles = tuple(
        VehicleSpawn(name=f"uav{i + 1}", spawn_ned_m=(0.0, spacing_m * i, 0.0))
        for i in range(n_vehicles)
    )
    return Scenario(vehicles=vehicles, airframe=load_airframe(airframe))
