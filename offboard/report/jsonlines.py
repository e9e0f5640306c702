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
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any, TextIO

from offboard.fleet import FleetSnapshot, FlightResult

__all__ = ["JsonLines"]


def _clean(x: Any) -> Any:
    """JSON without NaN or infinity: those become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


class JsonLines:
    def __init__(self, out: TextIO | None = None) -> None:
        self.out = out if out is not None else sys.stdout

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def _write(self, obj: dict[str, Any]) -> None:
        self.out.write(json.dumps(_clean(obj), separators=(",", ":")) + "\n")
        self.out.flush()

    def update(self, snap: FleetSnapshot) -> None:
        d = asdict(snap)
        d.pop("outcome")
        self._write({"event": "state", **d})

    def result(self, r: FlightResult, log_path: Path | None, truth_path: Path | None,
               p99_ms: float) -> None:
        self._write({
            "event": "result", "success": r.success, "reason": r.reason,
            "mission_time_s": r.mission_time_s, "min_separation_m": r.min_separation_m,
            "min_obstacle_clearance_m": r.min_obstacle_clearance_m,
            "worst_formation_error_m": r.worst_formation_error_after_settling_m,
            "worst_formation_error_at_s": r.worst_formation_error_at_s,
            "planner_tick_p99_ms": p99_ms, "fallbacks": r.fallbacks,
            "truth_collisions": list(r.truth_collisions), "lost_vehicles": list(r.lost_vehicles),
            "left_armed": [{"name": a.name, "detail": a.detail} for a in r.left_armed],
            "flight_log": str(log_path) if log_path is not None else None,
            "truth_log": str(truth_path) if truth_path is not None else None,
        })
