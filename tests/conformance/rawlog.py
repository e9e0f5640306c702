"""The raw MAVLink frames of a flight log, decoded with plain pymavlink (no service code)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega as plain

from offboard.common.geodesy import geodetic_to_ned


def raw_frames(log: Path) -> dict[str, list[tuple[int, Any]]]:
    """``/mavlink/<vehicle>/<rx|tx>`` -> [(log_time ns, message)] in file order."""
    frames: dict[str, list[tuple[int, Any]]] = {}
    parser = plain.MAVLink(None)
    with open(log, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "mavlink":
                continue
            for m in parser.parse_buffer(message.data) or []:
                frames.setdefault(channel.topic, []).append((message.log_time, m))
    return frames


def of_type(frames: list[tuple[int, Any]], *types: str) -> list[Any]:
    return [m for _, m in frames if m.get_type() in types]


def final_world_ned_m(rx: list[tuple[int, Any]], origin: tuple[float, float, float]
                      ) -> tuple[float, float, float]:
    """The vehicle's last GLOBAL_POSITION_INT, in the mission's world NED."""
    g = of_type(rx, "GLOBAL_POSITION_INT")[-1]
    return geodetic_to_ned(*origin, g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
