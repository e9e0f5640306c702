"""The raw MAVLink frames of a flight log, decoded with plain pymavlink, placed with the
tests' own WGS-84 tangent plane and judged against the mission file's own goal (no
service code)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as plain

from tests.reference import geodetic_to_ned, goal_slots_ned_m


def raw_frames(log: Path) -> dict[str, list[tuple[int, Any]]]:
    """``/mavlink/<vehicle>/<rx|tx>`` -> [(log_time ns, message)] in file order; the
    garbage a link received (recorded too, as it came) is left out."""
    frames: dict[str, list[tuple[int, Any]]] = {}
    with open(log, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "mavlink":
                continue
            parser = plain.MAVLink(None)
            parser.robust_parsing = True
            for m in parser.parse_buffer(message.data) or []:
                if m.get_type() != "BAD_DATA":
                    frames.setdefault(channel.topic, []).append((message.log_time, m))
    return frames


def of_type(frames: list[tuple[int, Any]], *types: str) -> list[Any]:
    return [m for _, m in frames if m.get_type() in types]


def world_ned_m_at(rx: list[tuple[int, Any]], origin: tuple[float, float, float],
                   t_ns: float = float("inf")) -> tuple[float, float, float]:
    """The vehicle's last GLOBAL_POSITION_INT received by ``t_ns``, in the mission's
    world NED."""
    g = [m for t, m in rx if m.get_type() == "GLOBAL_POSITION_INT" and t <= t_ns][-1]
    return geodetic_to_ned(*origin, g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)


def final_world_ned_m(rx: list[tuple[int, Any]], origin: tuple[float, float, float]
                      ) -> tuple[float, float, float]:
    """The vehicle's last GLOBAL_POSITION_INT, in the mission's world NED."""
    return world_ned_m_at(rx, origin)


def _is_land_command(m: Any) -> bool:
    """NAV_LAND, or DO_SET_MODE to a LAND mode (ArduPilot's 9; PX4's AUTO (4) / LAND (6))."""
    if m.get_type() != "COMMAND_LONG":
        return False
    return m.command == 21 or (m.command == 176 and (
        int(m.param2) == 9 or (int(m.param2), int(m.param3)) == (4, 6)))


def assert_landed_at_goal(log: Path, mission: Any, autopilot_id: int,
                          landing_drift_m: float, only: str | None = None) -> None:
    """Every vehicle of ``mission``: heartbeats of the right autopilot and system id; when
    the service sent its land command, its position within the goal radius of its slot
    (horizontally: the goal the flight claims was reached); its last position within
    ``landing_drift_m`` of that one (it landed where it was told to); on the ground (its
    last EXTENDED_SYS_STATE) and its last heartbeat disarmed; from the raw frames alone.
    (The estimated altitude of a landed PX4 SIH wanders by more than half a metre.)
    ``only``: that vehicle alone (an agent's log holds its own vehicle's frames)."""
    frames = raw_frames(log)
    slots = goal_slots_ned_m(mission.text)
    origin = mission.origin.lat_lon_alt
    for v in mission.vehicles:
        if only is not None and v.name != only:
            continue
        rx = frames[f"/mavlink/{v.name}/rx"]
        hb = [m for m in of_type(rx, "HEARTBEAT") if m.get_srcComponent() == v.compid]
        assert hb and all(m.autopilot == autopilot_id and m.get_srcSystem() == v.sysid
                          for m in hb), v.name
        t_land = min(t for t, m in frames[f"/mavlink/{v.name}/tx"] if _is_land_command(m))
        n, e, _d = world_ned_m_at(rx, origin, t_land)
        off = ((n - slots[v.index][0]) ** 2 + (e - slots[v.index][1]) ** 2) ** 0.5
        assert off <= mission.goal.radius_m, (v.name, "at the land command", n, e,
                                              slots[v.index])
        n2, e2, _d = final_world_ned_m(rx, origin)
        drift = ((n2 - n) ** 2 + (e2 - e) ** 2) ** 0.5
        assert drift <= landing_drift_m, (v.name, "landed away from where it was", drift)
        assert of_type(rx, "EXTENDED_SYS_STATE")[-1].landed_state == 1, f"{v.name} not landed"
        assert not hb[-1].base_mode & 0x80, f"{v.name} still armed"
