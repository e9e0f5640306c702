"""Read a flight log written by :class:`~offboard.recording.writer.FlightRecorder`.

:func:`read_flight` reads the whole file in one linear scan, in file order. The same
path serves a closed file and one that was never closed (the recorder crashed): the
scan stops at the last complete record, so everything up to the last forced chunk
boundary is returned and ``Flight.complete`` is False. A closed file's summary
section is not needed, since every record it indexes is also in the data section.

:func:`decode_frames` turns recorded frames back into pymavlink messages with a plain
``pymavlink.dialects.v20.ardupilotmega.MAVLink`` parser and no project code.
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as _mavlink

from offboard.recording.writer import TOPIC_PHASE, TOPIC_SETPOINTS, TOPIC_TICK

__all__ = [
    "Flight",
    "PhaseEvent",
    "SetpointSample",
    "TickSample",
    "VehicleChannels",
    "decode_frames",
    "read_flight",
]

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length

FrameList = list[tuple[int, bytes]]


@dataclass(frozen=True)
class SetpointSample:
    """One planner tick's setpoints; arrays in vehicle order of ``names``."""

    t_ns: int
    vehicle_time_s: float
    names: tuple[str, ...]
    vel_ned_m_s: NDArray[np.float64]  # (N, 3), NaN where null was recorded
    yaw_rad: NDArray[np.float64]  # (N,)


@dataclass(frozen=True)
class PhaseEvent:
    t_ns: int
    phase: str
    detail: str


@dataclass(frozen=True)
class TickSample:
    t_ns: int
    compute_s: float
    planner: str


@dataclass(frozen=True)
class VehicleChannels:
    """The MAVLink identity of one vehicle, from its raw channels' metadata."""

    name: str
    sysid: int
    compid: int
    remote: str


@dataclass(frozen=True)
class Flight:
    """Everything :func:`read_flight` found in one log.

    ``frames[(vehicle, direction)]`` lists ``(t_ns, frame bytes)`` in recording order,
    with direction ``"rx"`` or ``"tx"``. ``json_messages[topic]`` holds ``(t_ns,
    payload)`` of every other planner JSON channel (not the decoded, scene and tf
    views). ``complete`` is False when the file has no footer (it was not closed).
    """

    mission_text: str | None
    metadata: dict[str, str]
    frames: dict[tuple[str, str], FrameList]
    setpoints: list[SetpointSample]
    phases: list[PhaseEvent]
    ticks: list[TickSample]
    vehicles: dict[str, VehicleChannels]
    json_messages: dict[str, list[tuple[int, dict[str, Any]]]]
    complete: bool


def _complete_prefix(data: bytes) -> tuple[int, bool]:
    """Length of the prefix of ``data`` made of whole records, and whether it is closed.

    A file that was not closed ends anywhere, possibly inside a record; we walk the
    record framing (opcode u8, length u64, body) and stop before the first record that
    does not fit. A closed file ends with the footer record and the magic.
    """
    if not data.startswith(_MAGIC):
        raise ValueError("not an MCAP file (bad magic)")
    off, n = len(_MAGIC), len(data)
    while off + _RECORD_HEADER.size <= n:
        opcode, length = _RECORD_HEADER.unpack_from(data, off)
        end = off + _RECORD_HEADER.size + length
        if end > n:
            break
        off = end
        if opcode == Opcode.FOOTER:
            closed = data[off:off + len(_MAGIC)] == _MAGIC
            return (off + len(_MAGIC) if closed else off), closed
    return off, False


def read_flight(path: str | Path) -> Flight:
    """Read a flight log, closed or not. See :class:`Flight`."""
    data = Path(path).read_bytes()
    end, complete = _complete_prefix(data)
    reader = StreamReader(io.BytesIO(data[:end]), validate_crcs=True)

    channels: dict[int, Channel] = {}
    mission_text: str | None = None
    metadata: dict[str, str] = {}
    frames: dict[tuple[str, str], FrameList] = {}
    setpoints: list[SetpointSample] = []
    phases: list[PhaseEvent] = []
    ticks: list[TickSample] = []
    vehicles: dict[str, VehicleChannels] = {}
    json_messages: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    raw_key: dict[int, tuple[str, str]] = {}

    records = reader.records
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except EndOfFile:
            if complete:
                raise
            break  # an unclosed file: the scan reached the end of its whole records
        if isinstance(record, Channel):
            channels[record.id] = record
            parts = record.topic.split("/")
            if record.message_encoding == "mavlink" and len(parts) == 4 and parts[1] == "mavlink":
                name, direction = parts[2], parts[3]
                raw_key[record.id] = (name, direction)
                frames.setdefault((name, direction), [])
                md = record.metadata
                vehicles.setdefault(name, VehicleChannels(
                    name=name, sysid=int(md.get("sysid", "0")), compid=int(md.get("compid", "0")),
                    remote=md.get("remote", "")))
        elif isinstance(record, Message):
            key = raw_key.get(record.channel_id)
            if key is not None:
                frames[key].append((record.log_time, bytes(record.data)))
                continue
            ch = channels.get(record.channel_id)
            if ch is None or ch.message_encoding != "json":
                continue
            topic = ch.topic
            if topic.startswith("/mavlink/") or topic in ("/scene", "/tf"):
                continue
            payload = json.loads(record.data)
            t_ns = record.log_time
            if topic == TOPIC_SETPOINTS:
                vs = payload["vehicles"]
                setpoints.append(SetpointSample(
                    t_ns=t_ns, vehicle_time_s=float(payload["vehicle_time_s"]),
                    names=tuple(v["name"] for v in vs),
                    vel_ned_m_s=np.array([[np.nan if x is None else x for x in v["vel_ned_m_s"]]
                                          for v in vs], dtype=float).reshape(len(vs), 3),
                    yaw_rad=np.array([np.nan if v["yaw_rad"] is None else v["yaw_rad"]
                                      for v in vs], dtype=float)))
            elif topic == TOPIC_PHASE:
                phases.append(PhaseEvent(t_ns, payload["phase"], payload.get("detail", "")))
            elif topic == TOPIC_TICK:
                ticks.append(TickSample(t_ns, float(payload["compute_s"]), payload["planner"]))
            else:
                json_messages.setdefault(topic, []).append((t_ns, payload))
        elif isinstance(record, Attachment):
            if record.name == "mission.toml":
                mission_text = bytes(record.data).decode()
        elif isinstance(record, Metadata):
            if record.name == "offboard":
                metadata = dict(record.metadata)

    return Flight(mission_text=mission_text, metadata=metadata, frames=frames,
                  setpoints=setpoints, phases=phases, ticks=ticks, vehicles=vehicles,
                  json_messages=json_messages, complete=complete)


def decode_frames(frames: Iterable[tuple[int, bytes]]) -> list[_mavlink.MAVLink_message]:
    """Decode recorded ``(t_ns, frame)`` pairs with plain pymavlink, in order.

    Each frame gets a fresh ``ardupilotmega.MAVLink(None)`` parser (2.5 µs), so a
    malformed frame cannot swallow the next one. ``robust_parsing`` is on: a frame
    pymavlink rejects (bad CRC, bad length) comes back as ``MAVLink_bad_data``
    instead of raising, and a truncated frame yields nothing.
    """
    out: list[_mavlink.MAVLink_message] = []
    for _t_ns, data in frames:
        parser = _mavlink.MAVLink(None)
        parser.robust_parsing = True
        msgs = parser.parse_buffer(bytearray(data))
        if msgs:
            out.extend(msgs)
    return out
