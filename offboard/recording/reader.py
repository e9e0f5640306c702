"""Read a flight log written by :class:`~offboard.recording.writer.FlightRecorder`.

:func:`read_log` walks the file's records in file order, the order they were written,
and survives damage: a file that was never closed (the recorder was killed), one cut at
any byte (a full disk, a partial copy) and one with corrupt bytes inside. It walks the
MCAP record framing (opcode u8, length u64, body) itself, so that a damaged record is
skipped and named (``RecordedLog.damage``) and everything readable around it is kept:
a chunk whose CRC or compression fails loses its own messages (at most the recorder's
flush interval, a second), a cut loses the record it falls in. A closed file's summary
section is not needed, since every record it indexes is also in the data section.

:func:`read_flight` is the same walk, sorted into frames, setpoints, phases and ticks.
:func:`decode_frames` turns recorded frames back into pymavlink messages with a plain
``pymavlink.dialects.v20.ardupilotmega.MAVLink`` parser and no project code.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, NamedTuple

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as _mavlink

from offboard.recording.writer import TOPIC_PHASE, TOPIC_SETPOINTS, TOPIC_TICK

__all__ = [
    "Flight",
    "LogEntry",
    "RecordedLog",
    "read_log",
    "PhaseEvent",
    "SetpointSample",
    "TickSample",
    "VehicleChannels",
    "decode_frames",
    "read_flight",
    "setpoint_sample",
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
    damage: tuple[str, ...] = ()  # what could not be read, and where (see read_log)


class LogEntry(NamedTuple):
    """One message of a log: its topic, its channel's encoding and its bytes."""

    topic: str
    encoding: str
    log_time: int
    data: bytes


@dataclass(frozen=True)
class RecordedLog:
    """Every message of a log in file order, what it holds besides, and its damage.

    ``complete``: the file ends with its footer and magic (it was closed).
    ``damage``: one line per damaged place (empty for an intact file; a file that was
    merely not closed has no damage but is not complete). ``size`` and ``read`` are the
    file's length and the bytes of it whose records were read."""

    path: str
    entries: list[LogEntry]
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    attachments: dict[str, bytes]
    metadata: dict[str, dict[str, str]]
    complete: bool
    damage: tuple[str, ...]
    size: int
    read: int

    @property
    def mission_text(self) -> str | None:
        raw = self.attachments.get("mission.toml")
        return None if raw is None else raw.decode("utf-8", errors="replace")


_OPCODES = {int(op) for op in Opcode}
_INDEX_OPCODES = {int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK_INDEX),
                  int(Opcode.ATTACHMENT_INDEX), int(Opcode.METADATA_INDEX),
                  int(Opcode.STATISTICS), int(Opcode.SUMMARY_OFFSET), int(Opcode.DATA_END)}
# a record longer than the rest of the file, or than this, means the framing itself is
# damaged: the walk cannot find the next record and stops
_MAX_RECORD = 1 << 31


def read_log(path: str | Path) -> RecordedLog:
    """Walk the log's records in file order; see the module doc. Raises ValueError for
    a file that is not MCAP at all (no magic) and OSError for one that cannot be read."""
    data = Path(path).read_bytes()
    if not data.startswith(_MAGIC):
        raise ValueError(f"{path}: not an MCAP file (it does not start with the MCAP "
                         f"magic; {len(data)} bytes)")
    entries: list[LogEntry] = []
    channels: dict[int, Channel] = {}
    attachments: dict[str, bytes] = {}
    metadata: dict[str, dict[str, str]] = {}
    damage: list[str] = []
    complete = False
    off, n = len(_MAGIC), len(data)
    read = off

    orphans = 0  # messages on a channel that no readable record defines

    def take(record: Any) -> None:
        nonlocal orphans
        if isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is not None:
                entries.append(LogEntry(ch.topic, ch.message_encoding, record.log_time,
                                        bytes(record.data)))
            else:
                orphans += 1
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Attachment):
            attachments[record.name] = bytes(record.data)
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)

    # A closed file repeats its channels in the summary section: read them first, so
    # that a corrupt chunk which defined a channel does not cost the channel's later
    # messages too
    schemas: dict[int, Schema] = {}
    for record in _summary_records(data):
        if isinstance(record, Channel):
            channels.setdefault(record.id, record)
        elif isinstance(record, Schema):
            schemas.setdefault(record.id, record)
    while off < n:
        if off + _RECORD_HEADER.size > n:
            damage.append(f"cut at byte {n} of {n}: {n - off} bytes of a record header")
            break
        opcode, length = _RECORD_HEADER.unpack_from(data, off)
        if opcode not in _OPCODES or length > _MAX_RECORD:
            damage.append(f"unreadable from byte {off} of {n}: no MCAP record there "
                          f"(opcode 0x{opcode:02x}, length {length}); the rest is lost")
            break
        end = off + _RECORD_HEADER.size + length
        if end > n:
            what = Opcode(opcode).name.lower()
            damage.append(f"cut at byte {n} of {n}: inside a {what} record that began at "
                          f"byte {off} ({end - n} bytes missing); its messages are lost")
            break
        if opcode == Opcode.FOOTER:
            complete = data[end:end + len(_MAGIC)] == _MAGIC
            read = end + (len(_MAGIC) if complete else 0)
            if not complete:
                damage.append(f"cut at byte {n} of {n}: after the footer, in the "
                              f"closing magic")
            break
        got: list[Any] = []
        if opcode in _INDEX_OPCODES:  # indexes of what the walk reads anyway
            off = read = end
            continue
        try:
            if opcode == Opcode.CHUNK:  # most of the file: read here, 5x faster
                body, spans = _chunk_records(data, off + _RECORD_HEADER.size, end)
                unpack = _MESSAGE_HEAD.unpack_from
                skip = _RECORD_HEADER.size + _MESSAGE_HEAD.size
                for kind, i, k in spans:
                    if kind == Opcode.MESSAGE:
                        cid, _seq, log_time, _pub = unpack(body, i + _RECORD_HEADER.size)
                        ch = channels.get(cid)
                        if ch is not None:
                            entries.append(LogEntry(ch.topic, ch.message_encoding,
                                                    log_time, body[i + skip:k]))
                        else:
                            orphans += 1
                    else:
                        for rec in _records_of(body[i:k]):
                            if isinstance(rec, Channel):
                                channels[rec.id] = rec
                            got.append(rec)
            else:
                reader = StreamReader(io.BytesIO(data[off:end]), skip_magic=True,
                                      validate_crcs=True)
                for record in reader.records:
                    got.append(record)
        except EndOfFile:
            pass  # the end of this one record's bytes (its framing was checked above)
        except Exception as exc:  # a corrupt record: CRC, compression, a bad field
            what = Opcode(opcode).name.lower()
            damage.append(f"corrupt {what} record at bytes {off}-{end} of {n} "
                          f"({type(exc).__name__}: {exc}); its messages are lost")
            got = []
        for record in got:
            if isinstance(record, Schema):
                schemas[record.id] = record
            else:
                take(record)
        off = end
        read = end
    if orphans:
        damage.append(f"{orphans} messages on channels defined only in the damaged part "
                      f"are lost")
    return RecordedLog(str(path), entries, channels, schemas, attachments, metadata,
                       complete, tuple(damage), n, read)


_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(data: bytes, start: int, end: int) -> tuple[bytes, list[tuple[int, int, int]]]:
    """The chunk record body ``data[start:end]`` decompressed (its CRC checked), and its
    records as ``(opcode, start, end)`` spans of it."""
    _t0, _t1, size, crc = _CHUNK_HEAD.unpack_from(data, start)
    off = start + _CHUNK_HEAD.size
    (n,) = _U32.unpack_from(data, off)
    compression = bytes(data[off + 4:off + 4 + n]).decode()
    off += 4 + n
    (n,) = _U64.unpack_from(data, off)
    off += 8
    if off + n > end:
        raise ValueError("chunk records run past the chunk")
    raw = data[off:off + n]
    if compression == "zstd":
        body = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
    elif compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        body = lz4.frame.decompress(raw)
    elif compression == "":
        body = bytes(raw)
    else:
        raise ValueError(f"unknown chunk compression {compression!r}")
    if len(body) != size:
        raise ValueError(f"chunk holds {len(body)} bytes, its header says {size}")
    if crc and zlib.crc32(body) != crc:
        raise ValueError("chunk CRC mismatch")
    spans = []
    i, m = 0, len(body)
    unpack = _RECORD_HEADER.unpack_from
    h = _RECORD_HEADER.size
    while i < m:
        if i + h > m:
            raise ValueError("a record is cut inside the chunk")
        opcode, length = unpack(body, i)
        k = i + h + length
        if k > m:
            raise ValueError("a record runs past the chunk's end")
        spans.append((opcode, i, k))
        i = k
    return body, spans


def _records_of(one: bytes) -> list[Any]:
    out: list[Any] = []
    try:
        for rec in StreamReader(io.BytesIO(one), skip_magic=True).records:
            out.append(rec)
    except EndOfFile:
        pass
    return out


_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, crc


def _summary_records(data: bytes) -> list[Any]:
    """The records of a closed file's summary section (none if it has no readable one)."""
    end = len(data) - len(_MAGIC) - _FOOTER.size
    if end < len(_MAGIC) or not data.endswith(_MAGIC):
        return []
    opcode, _length, start, _offsets, _crc = _FOOTER.unpack_from(data, end)
    if opcode != Opcode.FOOTER or not len(_MAGIC) <= start < end:
        return []
    out: list[Any] = []
    try:
        for r in StreamReader(io.BytesIO(data[start:end]), skip_magic=True,
                              validate_crcs=True).records:
            out.append(r)
    except Exception:  # its end (EndOfFile), or damage: the walk reads the data section
        pass
    return out


def read_flight(path: str | Path) -> Flight:
    """Read a flight log, closed or not, damaged or not. See :class:`Flight`."""
    log = read_log(path)
    frames: dict[tuple[str, str], FrameList] = {}
    setpoints: list[SetpointSample] = []
    phases: list[PhaseEvent] = []
    ticks: list[TickSample] = []
    vehicles: dict[str, VehicleChannels] = {}
    json_messages: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for ch in log.channels.values():
        parts = ch.topic.split("/")
        if ch.message_encoding == "mavlink" and len(parts) == 4 and parts[1] == "mavlink":
            name, direction = parts[2], parts[3]
            frames.setdefault((name, direction), [])
            md = ch.metadata
            vehicles.setdefault(name, VehicleChannels(
                name=name, sysid=int(md.get("sysid", "0")), compid=int(md.get("compid", "0")),
                remote=md.get("remote", "")))
    for e in log.entries:
        if e.encoding == "mavlink":
            parts = e.topic.split("/")
            if len(parts) == 4 and parts[1] == "mavlink":
                frames.setdefault((parts[2], parts[3]), []).append((e.log_time, e.data))
            continue
        if e.encoding != "json" or e.topic.startswith("/mavlink/") or e.topic in ("/scene",
                                                                                  "/tf"):
            continue
        payload = json.loads(e.data)
        t_ns = e.log_time
        if e.topic == TOPIC_SETPOINTS:
            setpoints.append(setpoint_sample(t_ns, payload))
        elif e.topic == TOPIC_PHASE:
            phases.append(PhaseEvent(t_ns, payload["phase"], payload.get("detail", "")))
        elif e.topic == TOPIC_TICK:
            ticks.append(TickSample(t_ns, float(payload["compute_s"]), payload["planner"]))
        else:
            json_messages.setdefault(e.topic, []).append((t_ns, payload))
    return Flight(mission_text=log.mission_text, metadata=log.metadata.get("offboard", {}),
                  frames=frames, setpoints=setpoints, phases=phases, ticks=ticks,
                  vehicles=vehicles, json_messages=json_messages, complete=log.complete,
                  damage=log.damage)


def setpoint_sample(t_ns: int, payload: dict[str, Any]) -> SetpointSample:
    """A ``/planner/setpoints`` message as arrays (null as NaN)."""
    vs = payload["vehicles"]
    return SetpointSample(
        t_ns=t_ns, vehicle_time_s=float(payload["vehicle_time_s"]),
        names=tuple(v["name"] for v in vs),
        vel_ned_m_s=np.array([[np.nan if x is None else x for x in v["vel_ned_m_s"]]
                              for v in vs], dtype=float).reshape(len(vs), 3),
        yaw_rad=np.array([np.nan if v["yaw_rad"] is None else v["yaw_rad"] for v in vs],
                         dtype=float))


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
