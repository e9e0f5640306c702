"""``offboard replay LOG --planner KIND [--set key=value ...]``: another planner, or other
parameters, run open loop on a flight's recorded inputs.

The recorded frames go through the tick pipeline as in ``--check``
(:func:`offboard.replay.check.check` with a sink), so the planner sees what the flight's
planner saw, tick by tick. Its setpoints cannot change what the vehicles did (they flew
the recorded planner's), so this answers "what would it have sent?". The output is a
flight log in the log contract: the recorded frames, phases, inputs and tracks copied,
the replayed planner's setpoints and verdicts on ``/planner/setpoints`` and
``/planner/tick``, the recorded setpoints beside them on
``/recorded/planner/setpoints``, and the mission it ran (with the ``--set`` changes)
attached. ``offboard report`` on it overlays the two planners.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from offboard import __version__
from offboard.fleet.tick import CLOCK_TOPIC
from offboard.mission import Mission
from offboard.recording.reader import LogEntry, RecordedLog
from offboard.recording.writer import (
    TOPIC_INPUTS,
    TOPIC_PHASE,
    TOPIC_TRACKS,
    FlightRecorder,
)
from offboard.replay.check import CheckResult, check, refuse_agent_log
from offboard.service import build_planner

__all__ = ["TOPIC_RECORDED_SETPOINTS", "open_loop"]

TOPIC_RECORDED_SETPOINTS = "/recorded/planner/setpoints"
_COPIED = (TOPIC_INPUTS, TOPIC_PHASE, TOPIC_TRACKS, CLOCK_TOPIC)


def _copy(rec: FlightRecorder, e: LogEntry) -> None:
    if e.encoding == "mavlink":
        parts = e.topic.split("/")
        rec.frame(parts[2], parts[3], e.data, e.log_time)
        return
    d = json.loads(e.data)
    if e.topic == TOPIC_PHASE:
        rec.phase(e.log_time, d.get("phase", ""), d.get("detail", ""))
    elif e.topic == TOPIC_INPUTS:
        rec.inputs(e.log_time, d)
    elif e.topic == TOPIC_TRACKS:
        rec.tracks(e.log_time, d)
    else:
        rec.json(e.topic, e.log_time, d)


def open_loop(log: RecordedLog, mission: Mission, out: Path) -> CheckResult:
    """Run ``mission``'s planner open loop on ``log``'s inputs; write ``out``."""
    refuse_agent_log(log)  # before ``out`` is made
    planner = build_planner(mission)
    names = tuple(v.name for v in mission.vehicles)
    copied = [(i, e) for i, e in enumerate(log.entries) if e.topic in _COPIED or (
        e.encoding == "mavlink" and e.topic.startswith("/mavlink/")
        and e.topic.rsplit("/", 1)[-1] in ("rx", "tx"))]
    rec = FlightRecorder(out, mission_text=mission.text, software_version=__version__,
                         mission_name=mission.name)
    rec.open()
    for ch in log.channels.values():
        parts = ch.topic.split("/")
        if ch.message_encoding == "mavlink" and len(parts) == 4 and parts[3] == "rx":
            md = ch.metadata
            rec.add_vehicle(parts[2], int(md.get("sysid", "0") or 0),
                            int(md.get("compid", "1") or 1), md.get("remote", ""),
                            md.get("signing") == "on")
    k = 0

    def sink(entry: int, log_time: int, recorded: dict[str, Any], t_s: float,
             vel_ned_m_s: np.ndarray, yaw_rad: np.ndarray, tick: dict[str, Any] | None) -> None:
        nonlocal k  # what came before the tick in the log comes before it here
        while k < len(copied) and copied[k][0] < entry:
            _copy(rec, copied[k][1])
            k += 1
        rec.setpoints(log_time, t_s, names, vel_ned_m_s, yaw_rad)
        rec.json(TOPIC_RECORDED_SETPOINTS, log_time, recorded)
        if tick is not None:
            rec.tick(log_time, float("nan"), planner.name, {
                "plan_s": float("nan"), "fallback": tick.get("fallback", False),
                "reason": tick.get("reason", ""), "limited": tick.get("limited", 0),
                "diagnostics": tick.get("diagnostics", {})})

    try:
        result = check(log, planner=planner, mission=mission, sink=sink)
        for _i, e in copied[k:]:
            _copy(rec, e)
        return result
    finally:
        rec.close()
