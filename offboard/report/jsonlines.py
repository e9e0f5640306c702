"""``offboard fly --json``: the flight as JSON lines on stdout, for scripts.

One object per line, each with an ``event``:

* ``"state"``: the fleet as the live view shows it, 4 times a second (wall time) and at
  every phase change: ``phase``, ``t_s`` (vehicle time since mission start, negative
  before it), ``vehicles`` (``name``, ``mode``, ``armed``, ``landed_state``,
  ``pos_ned_m``, ``dist_to_goal_m``, ``lost``, ``status_text``), ``min_separation_m``,
  ``min_obstacle_clearance_m``, ``formation_error_m``, ``fallbacks``;
* ``"result"``, the last line: ``success``, ``reason``, the summary's figures and the
  log paths.

A number that is not known yet (no frame, no obstacle) is ``null``.

The flight never waits for the reader: state lines are written without blocking, and
while the reader lags by more than ``MAX_BACKLOG_BYTES`` new state lines are dropped
(counted in the result's ``dropped_state_lines``), whole lines only. A reader that goes
away (``| head -1``) ends the output, not the flight. The result line is written
blocking, at the end.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from offboard.fleet import FleetSnapshot, FlightResult
from offboard.recording.writer import json_safe

__all__ = ["JsonLines"]


class JsonLines:
    MAX_BACKLOG_BYTES = 1 << 20

    def __init__(self, out: TextIO | None = None) -> None:
        self.out = out if out is not None else sys.stdout
        try:
            self._fd: int | None = self.out.fileno()
        except (AttributeError, OSError, ValueError):  # not a file (a test's StringIO)
            self._fd = None
        self._backlog = b""
        self._closed = False
        self.dropped = 0

    def start(self) -> None:
        if self._fd is not None:
            self.out.flush()
            os.set_blocking(self._fd, False)

    def stop(self) -> None:
        if self._fd is not None and not self._closed:
            os.set_blocking(self._fd, True)

    def _write(self, obj: dict[str, Any], final: bool = False) -> None:
        line = (json.dumps(json_safe(obj), separators=(",", ":"), allow_nan=False) + "\n").encode()
        if self._closed:
            return
        if self._fd is None:
            self.out.write(line.decode())
            self.out.flush()
            return
        if not final and len(self._backlog) > self.MAX_BACKLOG_BYTES:
            self.dropped += 1
            return
        self._backlog += line
        try:
            if final:
                os.set_blocking(self._fd, True)
            while self._backlog:
                n = os.write(self._fd, self._backlog)
                self._backlog = self._backlog[n:]
        except BlockingIOError:
            pass  # the reader lags: the rest goes with the next line
        except OSError:  # the reader went away (EPIPE): no more output, the flight goes on
            self._closed = True

    def update(self, snap: FleetSnapshot) -> None:
        d = asdict(snap)
        d.pop("outcome")
        self._write({"event": "state", **d})

    def result(self, r: FlightResult, log_path: Path | None, truth_path: Path | None,
               p99_ms: float) -> None:
        self._write(final=True, obj={
            "event": "result", "success": r.success, "reason": r.reason,
            "mission_time_s": r.mission_time_s, "min_separation_m": r.min_separation_m,
            "min_obstacle_clearance_m": r.min_obstacle_clearance_m,
            "worst_formation_error_m": r.worst_formation_error_after_settling_m,
            "worst_formation_error_at_s": r.worst_formation_error_at_s,
            "planner_tick_p99_ms": p99_ms, "fallbacks": r.fallbacks,
            "truth_collisions": list(r.truth_collisions), "lost_vehicles": list(r.lost_vehicles),
            "left_armed": [{"name": a.name, "detail": a.detail} for a in r.left_armed],
            "stop_errors": list(r.stop_errors),
            "flight_log": str(log_path) if log_path is not None else None,
            "truth_log": str(truth_path) if truth_path is not None else None,
            "dropped_state_lines": self.dropped,
        })
