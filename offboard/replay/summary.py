"""``offboard replay LOG``: what a flight log holds, per vehicle, without writing code.

The summary is made from the log alone (:func:`~offboard.recording.reader.read_log`,
which reads a damaged file up to and around its damage): the mission stored in it, the
sequence's phases, and per vehicle the frames in and out, their rates, the message
types, the frames plain pymavlink rejects, and the gaps in what the vehicle sent.
Every figure is computed from the recorded frames themselves (the log's ``decoded``
view is not used): a clean MAVLink 2 frame is named by its checked header, anything
else by ``pymavlink.dialects.v20.ardupilotmega``'s parser.
"""

from __future__ import annotations

import json
import tomllib
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as _mavlink

from offboard.common.mavwire import split_frames
from offboard.recording.reader import RecordedLog
from offboard.recording.writer import TOPIC_PHASE, TOPIC_TICK

__all__ = ["VehicleSummary", "LogSummary", "summarise", "GAP_S"]

#: a silence of the vehicle longer than this is a link gap (s of log time)
GAP_S = 0.5


@dataclass
class VehicleSummary:
    name: str
    sysid: int
    rx_frames: int = 0
    tx_frames: int = 0
    rx_rate_hz: float = 0.0
    tx_rate_hz: float = 0.0
    bad_frames: int = 0  # received frames plain pymavlink rejects (or cannot complete)
    rx_types: dict[str, int] = field(default_factory=dict)
    tx_types: dict[str, int] = field(default_factory=dict)
    gaps: int = 0  # silences longer than GAP_S between received frames
    longest_gap_s: float = 0.0
    longest_gap_at_s: float = 0.0  # log time of its start, from the log's first message


@dataclass
class LogSummary:
    path: str
    size_bytes: int
    complete: bool  # the file was closed
    damage: list[str]
    metadata: dict[str, str]
    mission_name: str
    planner: str
    duration_s: float
    messages: int
    phases: list[dict[str, Any]]
    ticks: int
    tick_rate_hz: float
    tick_compute_p50_ms: float
    tick_compute_p99_ms: float
    fallbacks: int
    vehicles: list[VehicleSummary]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


_NAMES = {msgid: cls.msgname for msgid, cls in _mavlink.mavlink_map.items()}


def _decode(data: bytes) -> str:
    """The type of one recorded frame: BAD_DATA for a frame plain pymavlink rejects, ""
    for bytes that hold no whole frame. A clean MAVLink 2 frame (known id, good
    checksum) is named from its header (:func:`~offboard.common.mavwire.split_frames`,
    5x faster); anything else goes through pymavlink's own parser."""
    frames = split_frames(data)
    if frames is not None and len(frames) == 1:
        return _NAMES[frames[0][0]]
    parser = _mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(bytearray(data)) or []
    except Exception:  # pymavlink raises on some malformed input despite robust mode
        return "BAD_DATA"
    return msgs[0].get_type() if msgs else ""


def _rate(n: int, span_s: float) -> float:
    return (n - 1) / span_s if n > 1 and span_s > 0 else 0.0


def summarise(log: RecordedLog, gap_s: float = GAP_S) -> LogSummary:
    """The summary of ``log`` (see the module doc)."""
    t0 = min((e.log_time for e in log.entries), default=0)
    t1 = max((e.log_time for e in log.entries), default=0)
    vehicles: dict[str, VehicleSummary] = {}
    for ch in log.channels.values():
        parts = ch.topic.split("/")
        if ch.message_encoding == "mavlink" and len(parts) == 4 and parts[1] == "mavlink":
            vehicles.setdefault(parts[2], VehicleSummary(parts[2], int(ch.metadata.get(
                "sysid", "0") or 0)))
    times: dict[tuple[str, str], list[int]] = {}
    types: dict[tuple[str, str], Counter[str]] = {}
    phases: list[dict[str, Any]] = []
    compute: list[float] = []
    tick_t: list[int] = []
    fallbacks = 0
    for e in log.entries:
        if e.encoding == "mavlink":
            parts = e.topic.split("/")
            if len(parts) != 4 or parts[2] not in vehicles:
                continue
            key = (parts[2], parts[3])
            times.setdefault(key, []).append(e.log_time)
            types.setdefault(key, Counter())[_decode(e.data) or "BAD_DATA"] += 1
        elif e.topic == TOPIC_PHASE:
            d = json.loads(e.data)
            phases.append({"t_s": (e.log_time - t0) / 1e9, "phase": d.get("phase", ""),
                           "detail": d.get("detail", "")})
        elif e.topic == TOPIC_TICK:
            d = json.loads(e.data)
            tick_t.append(e.log_time)
            c = d.get("compute_s")
            compute.append(float(c) if isinstance(c, (int, float)) else float("nan"))
            fallbacks += bool(d.get("fallback"))
    for name, v in vehicles.items():
        rx, tx = times.get((name, "rx"), []), times.get((name, "tx"), [])
        v.rx_frames, v.tx_frames = len(rx), len(tx)
        if rx:
            v.rx_rate_hz = _rate(len(rx), (rx[-1] - rx[0]) / 1e9)
            d = np.diff(np.asarray(rx, dtype=np.int64)).astype(np.float64) / 1e9
            if len(d):
                k = int(np.argmax(d))
                v.gaps = int(np.count_nonzero(d > gap_s))
                v.longest_gap_s = float(d[k])
                v.longest_gap_at_s = (rx[k] - t0) / 1e9
        if tx:
            v.tx_rate_hz = _rate(len(tx), (tx[-1] - tx[0]) / 1e9)
        rxt = types.get((name, "rx"), Counter())
        v.bad_frames = rxt.pop("BAD_DATA", 0)
        v.rx_types = dict(sorted(rxt.items(), key=lambda kv: -kv[1]))
        v.tx_types = dict(sorted(types.get((name, "tx"), Counter()).items(),
                                 key=lambda kv: -kv[1]))
    mission_name, planner = log.metadata.get("offboard", {}).get("mission_name", ""), ""
    text = log.mission_text
    if text is not None:
        try:
            data = tomllib.loads(text)
            mission_name = str(data.get("mission", {}).get("name", mission_name))
            planner = str(data.get("planner", {}).get("kind", "nsb"))
        except tomllib.TOMLDecodeError:
            planner = "(the stored mission does not parse)"
    c = np.asarray([x for x in compute if x == x], dtype=float) * 1e3
    return LogSummary(
        path=log.path, size_bytes=log.size, complete=log.complete, damage=list(log.damage),
        metadata=dict(log.metadata.get("offboard", {})), mission_name=mission_name,
        planner=planner, duration_s=(t1 - t0) / 1e9, messages=len(log.entries),
        phases=phases, ticks=len(tick_t),
        tick_rate_hz=_rate(len(tick_t), (tick_t[-1] - tick_t[0]) / 1e9) if tick_t else 0.0,
        tick_compute_p50_ms=float(np.median(c)) if len(c) else float("nan"),
        tick_compute_p99_ms=float(np.percentile(c, 99)) if len(c) else float("nan"),
        fallbacks=fallbacks, vehicles=list(vehicles.values()))


def render(s: LogSummary) -> str:
    """The summary as text for a terminal."""
    out = [f"{s.path}: {s.size_bytes} bytes, "
           + ("closed" if s.complete else "not closed (the recorder did not finish it)")]
    for d in s.damage:
        out.append(f"  damaged: {d}")
    meta = s.metadata
    out.append(f"mission {s.mission_name!r}, planner {s.planner or '?'}; recorded by offboard "
               f"{meta.get('software_version', '?')} (log contract "
               f"{meta.get('log_contract', '?')}), started {meta.get('started_utc', '?')}")
    out.append(f"{s.messages} messages over {s.duration_s:.1f} s of log time")
    if s.phases:
        out.append("phases: " + ", ".join(
            f"{p['phase']} {p['t_s']:.1f} s" + (f" ({p['detail']})" if p["detail"] else "")
            for p in s.phases))
    if s.ticks:
        out.append(f"planner ticks: {s.ticks} at {s.tick_rate_hz:.1f} Hz, compute p50 "
                   f"{s.tick_compute_p50_ms:.2f} ms, p99 {s.tick_compute_p99_ms:.2f} ms, "
                   f"{s.fallbacks} fallbacks")
    out.append(f"{'vehicle':10} {'sysid':>5} {'rx':>7} {'rx Hz':>7} {'tx':>7} {'tx Hz':>7} "
               f"{'bad':>5} {'gaps':>5} {'longest gap':>16}  most received")
    for v in s.vehicles:
        top = ", ".join(f"{k} {n}" for k, n in list(v.rx_types.items())[:4])
        out.append(f"{v.name:10} {v.sysid:>5} {v.rx_frames:>7} {v.rx_rate_hz:>7.1f} "
                   f"{v.tx_frames:>7} {v.tx_rate_hz:>7.1f} {v.bad_frames:>5} {v.gaps:>5} "
                   f"{v.longest_gap_s:>6.2f} s at {v.longest_gap_at_s:>5.1f}  {top}")
    return "\n".join(out)
