"""``offboard replay LOG --to URL [--rate R]``: a recorded flight's vehicle-side traffic
sent again, to a ground station or MAVProxy.

Every frame the vehicles sent (the ``/mavlink/<vehicle>/rx`` channels, garbage
included, as received) goes out in its recorded order, at its recorded time divided by
``rate`` from the start. QGroundControl, MAVProxy or a pymavlink script listening on
the URL then sees the fleet fly again, each vehicle under its own system id. What the
service sent (``tx``) is not re-sent: the listener plays the ground station's part.
``udpout:HOST:PORT`` sends datagrams (QGroundControl and MAVProxy listen on 14550);
``tcp:HOST:PORT`` dials a TCP server.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from offboard.link.mavlink_link import parse_connection
from offboard.recording.reader import RecordedLog

__all__ = ["StreamResult", "restream"]


@dataclass(frozen=True)
class StreamResult:
    frames: int
    log_span_s: float  # from the first frame to the last, in log time
    wall_s: float
    late_s: float  # the largest delay of a frame behind its due time


def restream(log: RecordedLog, url: str, rate: float = 1.0,
             progress: Callable[[int, int], None] | None = None) -> StreamResult:
    """Send ``log``'s vehicle frames to ``url`` at ``rate`` times real time."""
    if not rate > 0.0:
        raise ValueError(f"rate must be > 0, got {rate!r}")
    kind, addr = parse_connection(url)
    if kind not in ("udpout", "tcp"):
        raise ValueError(f"{url!r}: give udpout:HOST:PORT or tcp:HOST:PORT (the listener's "
                         f"address)")
    frames = [(e.log_time, e.data) for e in log.entries
              if e.encoding == "mavlink" and e.topic.startswith("/mavlink/")
              and e.topic.endswith("/rx")]
    if kind == "tcp":
        sock = socket.create_connection(addr, timeout=10.0)
        sock.settimeout(None)
        send: Callable[[bytes], object] = sock.sendall
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send(data: bytes) -> object:
            return sock.sendto(data, addr)
    late = 0.0
    w0 = time.monotonic()
    try:
        t0 = frames[0][0] if frames else 0
        for k, (t_ns, data) in enumerate(frames):
            due = w0 + (t_ns - t0) / 1e9 / rate
            wait = due - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            else:
                late = max(late, -wait)
            try:
                send(data)
            except OSError as exc:
                raise OSError(exc.errno, f"{url}: cannot send: {exc.strerror or exc}") from exc
            if progress is not None and k % 1000 == 0:
                progress(k, len(frames))
    finally:
        sock.close()
    span = (frames[-1][0] - frames[0][0]) / 1e9 if frames else 0.0
    return StreamResult(len(frames), span, time.monotonic() - w0, late)
