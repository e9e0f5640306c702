"""``offboard replay LOG --live [--port P] [--rate R]``: a recorded flight served to
Foxglove over its WebSocket protocol, as ``offboard fly --live`` serves a flying one.

Every recorded channel but the raw and decoded MAVLink ones (the Foxglove views
``/scene``, ``/tf``, ``/location/<vehicle>``, and the planner's JSON channels:
setpoints, ticks, inputs, tracks, phases) is advertised with its recorded schema, and
each message is logged at its recorded time divided by ``rate`` from the start, with
its recorded log time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from offboard.recording.live import FoxgloveLive
from offboard.recording.reader import RecordedLog

__all__ = ["ServeResult", "serve"]


@dataclass(frozen=True)
class ServeResult:
    messages: int
    topics: int
    wall_s: float


def serve(log: RecordedLog, port: int, rate: float = 1.0, wait_s: float = 0.0,
          on_ready: Callable[[int], None] | None = None) -> ServeResult:
    """Serve ``log`` on ``port`` (0: any free one); ``wait_s`` before the first message
    (for a viewer to connect); ``on_ready(port)`` once the server listens."""
    if not rate > 0.0:
        raise ValueError(f"rate must be > 0, got {rate!r}")
    live = FoxgloveLive(port, name=f"offboard replay {log.path}")
    try:
        if on_ready is not None:
            on_ready(live.port)
        by_topic = {}
        for ch in log.channels.values():
            if ch.topic.startswith("/mavlink/") or ch.message_encoding not in ("json",
                                                                                "protobuf"):
                continue
            sc = log.schemas.get(ch.schema_id)
            schema = None if sc is None else (sc.name, sc.encoding, bytes(sc.data))
            by_topic[ch.topic] = (schema, ch.message_encoding)
        msgs = [e for e in log.entries if e.topic in by_topic]
        if wait_s > 0:
            time.sleep(wait_s)
        w0 = time.monotonic()
        t0 = msgs[0].log_time if msgs else 0
        for e in msgs:
            wait = w0 + (e.log_time - t0) / 1e9 / rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            schema, encoding = by_topic[e.topic]
            live.log_raw(e.topic, schema, encoding, e.data, e.log_time)
        return ServeResult(len(msgs), len(by_topic), time.monotonic() - w0)
    finally:
        live.close()
