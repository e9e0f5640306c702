"""The tables of a mission file that both programs read, and the file's key layout.

One TOML file describes a mission for the planner service (``offboard.mission``) and
the simulator (``sitl_sim.scenario``). This module reads the parts both need, the
geodetic origin, the vehicles' names and spawn points, and the world (obstacles,
no-fly zones, terrain), and lists every key of the shared tables, so that each
program can refuse an unknown key without knowing the other's tables in detail::

    [mission]            name, origin = { lat_deg, lon_deg, alt_m }, signing_key_file, and
                         the service's keys
    [[vehicles]]         name, spawn_ned_m, signing_key_file; the simulator's spawn_yaw_deg,
                         link; the service's connection, autopilot, goal_ned_m,
                         waypoints_ned_m, times_s
    [world]              [[world.obstacles]], [[world.no_fly_zones]], [world.terrain];
                         the simulator's [world.wind]
    [formation] [goal] [planner] [safety]   the service's
    [sim]                the simulator's

Every check raises :class:`~offboard.common.config.ConfigError` naming the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offboard.common.config import ConfigError, TableReader
from offboard.common.geometry import NoFlyZone, Obstacle, Peak, Terrain
from offboard.common.signing import load_key

__all__ = [
    "TOP_KEYS",
    "MISSION_KEYS",
    "VEHICLE_KEYS",
    "SIM_VEHICLE_KEYS",
    "SERVICE_VEHICLE_KEYS",
    "WORLD_KEYS",
    "Origin",
    "WorldItems",
    "read_mission_toml",
    "parse_origin",
    "vehicle_tables",
    "signing_keys",
    "parse_vehicle_name",
    "parse_world",
]

TOP_KEYS = frozenset({"mission", "vehicles", "formation", "goal", "planner", "safety", "world",
                      "tracking", "sim"})
MISSION_KEYS = frozenset({"name", "origin", "takeoff_alt_m", "time_limit_s", "log_path",
                          "frame", "client_base_port", "link_timeout_s", "ready_timeout_s",
                          "signing_key_file"})
SIM_VEHICLE_KEYS = frozenset({"spawn_yaw_deg", "link", "signing_key_file"})
SERVICE_VEHICLE_KEYS = frozenset({"connection", "autopilot", "sysid", "compid", "goal_ned_m",
                                  "waypoints_ned_m", "times_s"})
VEHICLE_KEYS = frozenset({"name", "spawn_ned_m"}) | SIM_VEHICLE_KEYS | SERVICE_VEHICLE_KEYS
WORLD_KEYS = frozenset({"obstacles", "no_fly_zones", "terrain", "wind"})


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the common world NED frame."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    @property
    def lat_lon_alt(self) -> tuple[float, float, float]:
        return (self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True)
class WorldItems:
    """What the mission declares about the world, for both programs."""

    obstacles: tuple[Obstacle, ...] = ()
    no_fly_zones: tuple[NoFlyZone, ...] = ()
    terrain: Terrain | None = None


def read_mission_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """(parsed table, text) of a mission file; a file that cannot be read is a ConfigError."""
    p = Path(path)
    try:
        is_dir, is_file = p.is_dir(), p.is_file()
    except OSError as exc:  # a directory on the way that cannot be entered
        raise ConfigError(str(p), "<file>", f"cannot be looked at: {exc.strerror}") from exc
    if is_dir:
        raise ConfigError(str(p), "<file>", "is a directory, not a mission file")
    if not is_file:
        raise ConfigError(str(p), "<file>", "no such file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(str(p), "<file>", f"cannot be read: {exc.strerror}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), "<file>", f"not UTF-8 text (byte {exc.start}); TOML files "
                                            f"are UTF-8") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "<toml>", f"not valid TOML: {exc}") from exc
    return data, text


def parse_origin(root: TableReader) -> Origin:
    """``[mission].origin``; the defaults are PX4 SITL's home (Zurich)."""
    origin_r = root.table("mission").table("origin")
    origin_r.only({"lat_deg", "lon_deg", "alt_m"})
    d = Origin()
    return Origin(
        lat_deg=origin_r.number("lat_deg", d.lat_deg, lo=-89.0, hi=89.0),
        lon_deg=origin_r.number("lon_deg", d.lon_deg, lo=-180.0, hi=180.0),
        alt_m=origin_r.number("alt_m", d.alt_m, lo=-500.0, hi=9000.0),
    )


def signing_keys(root: TableReader, base_dir: Path | None) -> list[bytes | None]:
    """Each vehicle's MAVLink 2 signing key, or None: the vehicle's ``signing_key_file``,
    else the fleet's (``[mission] signing_key_file``). A relative path is relative to the
    mission file's directory. The mission names the file, never the key: missions are
    stored in every log."""

    def key(r: TableReader) -> bytes | None:
        if "signing_key_file" not in r.data:
            return None
        path = Path(r.string("signing_key_file"))
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        try:
            return load_key(path, r.key("signing_key_file"))
        except ConfigError as exc:
            raise r.fail("signing_key_file", f"{path}: {exc.problem}") from None

    fleet = key(root.table("mission"))
    return [own if (own := key(vr)) is not None else fleet for vr in vehicle_tables(root)]


def vehicle_tables(root: TableReader) -> list[TableReader]:
    """The ``[[vehicles]]`` entries (at least one), each checked for unknown keys."""
    tables = root.array_of_tables("vehicles")
    if not tables:
        raise root.fail("vehicles", "at least one [[vehicles]] entry is required")
    names: set[str] = set()
    for i, vr in enumerate(tables):
        vr.only(VEHICLE_KEYS)
        name = parse_vehicle_name(vr, i)
        if name in names:
            raise vr.fail("name", f"duplicate vehicle name {name!r}")
        names.add(name)
    return tables


def parse_vehicle_name(vr: TableReader, index: int) -> str:
    name = vr.string("name", f"uav{index + 1}")
    if "/" in name or name.strip() != name:
        raise vr.fail("name", f"must not contain '/' or surrounding spaces, got {name!r}")
    return name


def _obstacle(r: TableReader, index: int) -> Obstacle:
    r.only({"id", "kind", "center_ned_m", "radius_m", "height_m", "velocity_ned_m_s",
            "path_ned_m", "path_speed_m_s", "known"})
    kind = r.string("kind")
    if kind not in ("sphere", "cylinder"):
        raise r.fail("kind", f"must be 'sphere' or 'cylinder', got {kind!r}")
    path = r.points("path_ned_m") if "path_ned_m" in r.data else ()
    velocity = r.vector("velocity_ned_m_s", 3, (0.0, 0.0, 0.0))
    if path and any(velocity):
        raise r.fail("path_ned_m", "give either velocity_ned_m_s or path_ned_m, not both")
    speed = r.number("path_speed_m_s", 1.0 if path else 0.0, lo=0.0)
    return Obstacle(
        obstacle_id=r.integer("id", index + 1, lo=0, hi=65534),
        kind=kind,
        center_ned_m=r.vector("center_ned_m", 3),  # type: ignore[arg-type]
        radius_m=r.number("radius_m", lo=0.0, lo_open=True),
        height_m=r.number("height_m", math.inf, lo=0.0, lo_open=True),
        velocity_ned_m_s=velocity,  # type: ignore[arg-type]
        path_ned_m=path,  # type: ignore[arg-type]
        path_speed_m_s=speed,
        known=r.boolean("known", True),
    )


def _no_fly_zone(r: TableReader, index: int) -> NoFlyZone:
    r.only({"id", "center_ne_m", "radius_m", "height_m"})
    return NoFlyZone(
        zone_id=r.integer("id", index + 1, lo=0),
        center_ne_m=r.vector("center_ne_m", 2),  # type: ignore[arg-type]
        radius_m=r.number("radius_m", lo=0.0, lo_open=True),
        height_m=r.number("height_m", math.inf, lo=0.0, lo_open=True),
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


def parse_world(root: TableReader) -> WorldItems:
    """``[world]``: obstacles, no-fly zones and terrain (``wind`` is the simulator's)."""
    world = root.table("world")
    world.only(WORLD_KEYS)
    obstacles = tuple(_obstacle(o, i) for i, o in enumerate(world.array_of_tables("obstacles")))
    ids = [o.obstacle_id for o in obstacles]
    if len(set(ids)) != len(ids):
        raise world.fail("obstacles", f"obstacle ids must be unique, got {ids}")
    zones = tuple(_no_fly_zone(z, i) for i, z in enumerate(world.array_of_tables("no_fly_zones")))
    zids = [z.zone_id for z in zones]
    if len(set(zids)) != len(zids):
        raise world.fail("no_fly_zones", f"no-fly zone ids must be unique, got {zids}")
    return WorldItems(obstacles=obstacles, no_fly_zones=zones,
                      terrain=_terrain(world.table("terrain")))
