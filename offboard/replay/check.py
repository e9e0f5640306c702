"""``offboard replay LOG --check``: the recorded frames through the live tick pipeline
again, every setpoint compared with the one the flight sent.

The received frames are handed, in their recorded order and at their recorded times,
to the same :class:`~offboard.link.mavlink_link.MavlinkLink` decoders as in flight
(over a transport that holds the recording). At each recorded tick, the same
:class:`~offboard.fleet.tick.TickPipeline` observes the links' telemetry, estimates the
fleet and the world (the tracker included), asks the planner and puts the answer
through the :class:`~offboard.safety.layer.SafetyLayer`. What it sends is compared,
bit for bit, with what the log says was sent; so are the tick's inputs (the estimate
stage) and the guard's verdict. The first difference is reported with its vehicle time,
vehicle and field.

What the flight decided on the wall clock is taken from the log, as an input: the fleet
clock's calibration (``/planner/clock``), the tick schedule (each ``/planner/setpoints``
message's ``vehicle_time_s``), a planner call that overran its budget (it is made, as in
flight, and its answer discarded) or was not made because an earlier one was still
running, and the links found lost (a recorded input whose vehicle is inactive while its
telemetry says armed). Frames of a link the flight found lost were not read, so they are
not in the log either.

An agent's log (:func:`agent_log_vehicle`) is refused (:class:`AgentLogError`): its ticks
planned on its neighbours' messages, which the replay does not feed back to their links.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from offboard.domain import FleetState, Setpoints, World
from offboard.fleet.clock import FleetClock
from offboard.fleet.core import world_estimator_for
from offboard.fleet.metrics import FlightMetrics
from offboard.fleet.tick import CLOCK_TOPIC, RESET_TOPIC, TickPipeline
from offboard.link.transport import Address
from offboard.mission import Mission, MissionError, parse_mission
from offboard.planning.base import Planner
from offboard.recording.reader import RecordedLog
from offboard.recording.writer import (
    TOPIC_INPUTS,
    TOPIC_PHASE,
    TOPIC_SETPOINTS,
    TOPIC_TICK,
    json_safe,
)
from offboard.replay.tomlw import dumps
from offboard.safety.layer import SafetyLayer
from offboard.safety.runner import PlannerFault, PlanOutcome
from offboard.service import build_links, build_planner

__all__ = ["Divergence", "CheckResult", "ReplayError", "AgentLogError", "agent_log_vehicle",
           "refuse_agent_log", "mission_from_log", "mission_with", "check", "TickSink"]

_ADDR: Address = ("127.0.0.1", 14540)


class ReplayError(RuntimeError):
    """The log cannot be replayed (no mission in it, no clock record, ...): the message
    says why."""


@dataclass(frozen=True)
class Divergence:
    """The first place where the replay differs from the recording."""

    t_s: float  # vehicle time of the tick
    tick: int  # its index among the recorded ticks
    vehicle: str  # "" for a fleet-wide field
    field: str
    recorded: Any
    replayed: Any
    note: str = ""  # what the replay saw that may explain it

    def describe(self) -> str:
        who = f", {self.vehicle}" if self.vehicle else ""
        return (f"first divergence at t = {self.t_s:.3f} s (tick {self.tick}{who}): "
                f"{self.field} was {self.recorded!r}, the replay gives {self.replayed!r}"
                + (f" ({self.note})" if self.note else ""))


@dataclass(frozen=True)
class CheckResult:
    ticks: int  # recorded ticks replayed
    planning_ticks: int
    divergence: Divergence | None
    wall_s: float
    flight_s: float  # vehicle time the log spans


class _Clock:
    """The wall clock of the replay: the recorded time of the frame being read."""

    real_time = False

    def __init__(self) -> None:
        self.t_ns = 0

    def monotonic_s(self) -> float:
        return self.t_ns / 1e9

    def time_ns(self) -> int:
        return self.t_ns

    def perf_s(self) -> float:
        return time.perf_counter()

    def wait(self, timeout_s: float, fds: Any) -> None:
        return None


class _Transport:
    """A link's transport that holds the recorded frames handed to it."""

    stream = False

    def __init__(self) -> None:
        self.queue: deque[bytes] = deque()

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def fileno(self) -> int | None:
        return None

    def recv(self) -> tuple[bytes, Address] | None:
        return (self.queue.popleft(), _ADDR) if self.queue else None

    def send(self, data: bytes, addr: Address) -> bool:
        return True


class _Capture:
    """A recorder that keeps the last tick's setpoints, verdict and inputs."""

    def __init__(self) -> None:
        self.last_setpoints: tuple[float, np.ndarray, np.ndarray] | None = None
        self.last_tick: dict[str, Any] | None = None
        self.last_inputs: dict[str, Any] | None = None

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None:
        pass

    def setpoints(self, t_ns: int, vehicle_time_s: float, names: Any, vel_ned_m_s: Any,
                  yaw_rad: Any) -> None:
        self.last_setpoints = (vehicle_time_s, np.array(vel_ned_m_s, dtype=float),
                          np.array(yaw_rad, dtype=float))

    def tick(self, t_ns: int, compute_s: float, planner: str,
             extra: dict[str, Any] | None = None) -> None:
        self.last_tick = dict(extra or {})

    def inputs(self, t_ns: int, payload: dict[str, Any]) -> None:
        self.last_inputs = payload

    def tracks(self, t_ns: int, payload: dict[str, Any]) -> None:
        pass

    def json(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None:
        pass

    def scene(self, *args: Any, **kwargs: Any) -> None:
        pass


class _RecordedRunner:
    """The planner called as the flight called it: the recorded verdict of the tick says
    whether the call was made and whether its answer was in time."""

    def __init__(self, planner: Planner) -> None:
        self.planner = planner
        self.recorded_reason = ""

    def reset(self, fleet: FleetState, world: World, budget_s: float = 5.0) -> str | None:
        try:
            self.planner.reset(fleet, world)
        except Exception as exc:
            return f"planner raised {type(exc).__name__}: {exc}"
        return None

    def plan(self, t_s: float, fleet: FleetState, world: World) -> PlanOutcome:
        why = self.recorded_reason
        if why.startswith("planner still running"):  # the flight made no call this tick
            return PlanOutcome(None, why, math.nan)
        try:
            result = self.planner.plan(t_s, fleet, world)
        except Exception as exc:
            return PlanOutcome(None, f"planner raised {type(exc).__name__}: {exc}", math.nan)
        if why.startswith("planner overran"):  # made, and its answer came too late
            return PlanOutcome(None, why, math.nan)
        if not isinstance(result, Setpoints):
            return PlanOutcome(None, f"planner returned {type(result).__name__}, not "
                                     f"Setpoints", math.nan)
        return PlanOutcome(result, None, 0.0)


class AgentLogError(ReplayError):
    """The log is one agent's (``offboard agent``, ``fly --agents``), whose ticks the
    replay cannot run again: the message says so."""


def agent_log_vehicle(log: RecordedLog) -> str | None:
    """The vehicle whose agent wrote ``log`` (its frames are the only ones in it, and it
    holds the agents' network's messages), or None for a log of the service."""
    if not any(e.topic.startswith("/agents/") for e in log.entries):
        return None
    return next((e.topic.split("/")[2] for e in log.entries
                 if e.encoding == "mavlink" and e.topic.endswith("/rx")), "")


def refuse_agent_log(log: RecordedLog) -> None:
    """Raise :class:`AgentLogError` if ``log`` is an agent's."""
    name = agent_log_vehicle(log)
    if name is not None:
        raise AgentLogError(
            f"{log.path}: an agent's log (vehicle {name or '?'}): its ticks planned on its "
            f"neighbours' states and plans as the agents' network brought them, which a "
            f"replay does not feed back yet, so they cannot be run again and compared; "
            f"the summary (offboard replay LOG), --to, --live and offboard report read it")


def mission_from_log(log: RecordedLog) -> Mission:
    """The mission the log was flown with (its ``mission.toml`` attachment)."""
    text = log.mission_text
    if text is None:
        raise ReplayError(f"{log.path}: the log holds no mission (no mission.toml "
                          f"attachment)")
    try:
        return parse_mission(tomllib.loads(text), f"{log.path} (mission.toml)", text,
                             Path(log.path).parent)
    except (tomllib.TOMLDecodeError, MissionError) as exc:
        raise ReplayError(f"{log.path}: the stored mission does not load: {exc}") from None


def mission_with(log: RecordedLog, kind: str | None = None,
                 sets: list[str] | tuple[str, ...] = ()) -> Mission:
    """The log's mission with another planner ``kind`` and parameters changed by
    ``sets`` ("key=value", a TOML value; a bare key is in ``[planner.<kind>]``, a dotted
    one is a path from the file's root, e.g. ``planner.rate_hz=20``). The result is
    checked as a mission file is: an unknown key or a bad value is a ReplayError."""
    text = log.mission_text
    if text is None:
        raise ReplayError(f"{log.path}: the log holds no mission (no mission.toml "
                          f"attachment)")
    data = tomllib.loads(text)
    planner = data.setdefault("planner", {})
    if kind is not None:
        planner["kind"] = kind
        # the other planner's rate and budget stay; its parameters are its defaults
    kind = str(planner.get("kind", "nsb"))
    for item in sets:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ReplayError(f"--set {item!r}: expected key=value")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word: a string
        path = key.split(".") if "." in key else ["planner", kind, key]
        table = data
        for part in path[:-1]:
            nxt = table.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ReplayError(f"--set {item!r}: {part} is not a table")
            table = nxt
        table[path[-1]] = value
    # the mission attached to a replay's output is the one it ran
    text = (f"# {Path(log.path).name}'s mission, replayed with: "
            + (f"planner {kind}; " if kind else "") + "; ".join(sets) + "\n" + dumps(data))
    try:
        return parse_mission(data, f"{log.path} (mission.toml with --set)", text,
                             Path(log.path).parent)
    except MissionError as exc:
        raise ReplayError(f"--set: {exc}") from None


def _same(a: float, b: float) -> bool:
    return a == b or (a != a and b != b)


def _first_json_difference(rec: Any, rep: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first place (a dotted path) where two JSON values differ."""
    if isinstance(rec, dict) and isinstance(rep, dict):
        for k in rec:
            if k not in rep:
                return f"{path}.{k}".lstrip("."), rec[k], None
            d = _first_json_difference(rec[k], rep[k], f"{path}.{k}")
            if d is not None:
                return d
        return None
    if isinstance(rec, list) and isinstance(rep, list):
        if len(rec) != len(rep):
            return f"{path} (length)", len(rec), len(rep)
        for i, (x, y) in enumerate(zip(rec, rep)):
            d = _first_json_difference(x, y, f"{path}[{i}]")
            if d is not None:
                return d
        return None
    return None if rec == rep else (path.lstrip("."), rec, rep)


class TickSink(Protocol):
    """Where an open-loop replay puts each tick: the index of its recorded setpoints in
    the log's entries, their log time and message, what the replay sent and its
    verdict."""

    def __call__(self, entry: int, log_time: int, recorded: dict[str, Any], t_s: float,
                 vel_ned_m_s: np.ndarray, yaw_rad: np.ndarray,
                 tick: dict[str, Any] | None) -> None: ...


def check(log: RecordedLog, planner: Planner | None = None,
          mission: Mission | None = None,
          on_tick: Callable[[int, float], None] | None = None,
          sink: TickSink | None = None) -> CheckResult:
    """Replay ``log`` through the tick pipeline and compare (see the module doc).
    ``planner`` (default: the mission's) and ``mission`` (default: the log's) replace
    what the flight used; a planner or parameter change shows up as a divergence.

    With ``sink`` the replay is open loop instead: every tick's setpoints go to the
    sink and are not compared (the recorded vehicles flew the recorded planner's), and
    a planner fault does not stop it."""
    w0 = time.perf_counter()
    refuse_agent_log(log)
    mission = mission if mission is not None else mission_from_log(log)
    planner = planner if planner is not None else build_planner(mission)
    names = tuple(v.name for v in mission.vehicles)
    n = len(names)
    entries = log.entries
    cal = next((json.loads(e.data) for e in entries if e.topic == CLOCK_TOPIC), None)
    if cal is None:
        raise ReplayError(f"{log.path}: the log has no {CLOCK_TOPIC} record (it was "
                          f"recorded before replay existed, or it was cut before the "
                          f"first tick)")
    wall = _Clock()
    transports = [_Transport() for _ in range(n)]
    links = build_links(mission, None, clock=wall, transport=lambda i, _c: transports[i])
    for lk in links:
        lk.open()
    rx = {f"/mavlink/{name}/rx": i for i, name in enumerate(names)}
    fclock = FleetClock(wall, links)
    safety = SafetyLayer.for_mission(mission)
    guard = safety.guard
    metrics = FlightMetrics(mission)
    lost = np.zeros(n, dtype=bool)
    capture = _Capture()
    pipe = TickPipeline(names, links, fclock, wall, world_estimator_for(mission), safety,
                        metrics, lost, capture, planner.name)
    runner = _RecordedRunner(planner)
    pipe.runner = runner  # type: ignore[assignment]
    calibrated = False
    origins_set = False
    ticks = planning_ticks = 0
    spreading = False  # the fleet spaces its vehicles before landing (phase "spread")
    t_first = t_last = math.nan

    def diverged(t_s: float, vehicle: str, field: str, rec: Any, rep: Any) -> CheckResult:
        return CheckResult(ticks, planning_ticks, Divergence(t_s, ticks - 1, vehicle, field,
                                                             rec, rep, _refusals(links)),
                           time.perf_counter() - w0, t_last - t_first)

    for k, e in enumerate(entries):
        if e.encoding == "mavlink":
            i = rx.get(e.topic)
            if i is None:
                continue
            wall.t_ns = e.log_time
            transports[i].queue.append(e.data)
            links[i].poll(wall.monotonic_s())
            if not calibrated:
                fclock.observe()
            continue
        if e.topic == TOPIC_PHASE:
            wall.t_ns = e.log_time
            phase = json.loads(e.data).get("phase", "")
            spreading = phase == "spread"
            if phase in ("mode", "arm") and not origins_set:
                origins_set = True  # the frame was resolved just before these phases
                _set_origins(pipe, mission, links)
            elif phase == "mission":
                if not calibrated:
                    raise ReplayError(f"{log.path}: the mission began before the fleet "
                                      f"clock was recorded")
                t0 = fclock.vehicle_s(~lost)
                metrics.start(t0)
                start = pipe.inputs(t0)
                rec_start = next((json.loads(x.data) for x in entries[k + 1:k + 64]
                                  if x.topic == RESET_TOPIC), None)
                if rec_start is not None:
                    d = _first_json_difference(rec_start, json.loads(json.dumps(
                        json_safe(start.to_json()))))
                    if d is not None:
                        return diverged(rec_start["vehicle_time_s"], "",
                                        f"reset.{d[0]} (the planner's start)", d[1], d[2])
                error = runner.reset(start.fleet, start.world)
                if error is not None:
                    raise ReplayError(f"planner reset failed: {error}")
            continue
        if e.topic == CLOCK_TOPIC:
            fclock.calibrate(cal)
            calibrated = True
            continue
        if e.topic != TOPIC_SETPOINTS:
            continue
        # a tick: its setpoints, then (a mission tick) its verdict and its inputs
        recorded = json.loads(e.data)
        tick_rec, inputs_rec, whole = _following(entries, k)
        if not whole and log.damage and (tick_rec is None or inputs_rec is None):
            break  # the damaged log's last tick, its own records cut off: checked up to it
        t_s = float(recorded["vehicle_time_s"])
        ticks += 1
        t_first = t_s if ticks == 1 else t_first
        t_last = t_s
        if not calibrated:  # the clock record precedes the first tick's setpoints
            fclock.calibrate(cal)
            calibrated = True
        if not origins_set:
            origins_set = True
            _set_origins(pipe, mission, links)
        planning = tick_rec is not None
        if inputs_rec is not None:  # the links the flight had found lost
            for i in range(n):
                active = bool(inputs_rec["active"][i])
                lost[i] = (not active) and bool(links[i].telemetry.armed)
        t_now = fclock.vehicle_s(~lost)
        if not _same(t_now, t_s):
            return diverged(t_s, "", "vehicle_time_s (the fleet clock)", t_s, t_now)
        # the recorded planner's timing verdicts are the flight's; open loop, another
        # planner is called at every tick
        runner.recorded_reason = (str(tick_rec.get("reason", "")) if sink is None
                                  and tick_rec is not None and tick_rec.get("fallback")
                                  else "")
        capture.last_setpoints = capture.last_tick = capture.last_inputs = None
        try:
            pipe.run(t_s, planning, wall.perf_s(), spread=spreading and not planning)
        except PlannerFault as exc:
            if sink is None:
                return diverged(t_s, "", "guard", "setpoints sent", f"planner fault: {exc}")
            guard.stats.consecutive = 0  # open loop: the flight went on, and so do we
            capture.last_setpoints = (t_s, np.zeros((n, 3)), np.full(n, np.nan))
            capture.last_tick = {"fallback": True, "reason": str(exc), "limited": 0,
                                 "diagnostics": {}}
        planning_ticks += planning
        if sink is not None:
            assert capture.last_setpoints is not None
            sink(k, e.log_time, recorded, t_s, capture.last_setpoints[1],
                 capture.last_setpoints[2], capture.last_tick if planning else None)
            if on_tick is not None:
                on_tick(ticks, t_s)
            continue
        if inputs_rec is not None and capture.last_inputs is not None:
            d = _first_json_difference(inputs_rec, json.loads(json.dumps(
                json_safe(capture.last_inputs))))
            if d is not None:
                return diverged(t_s, "", f"inputs.{d[0]} (the estimate stage)", d[1], d[2])
        if tick_rec is not None and capture.last_tick is not None:
            for key in ("fallback", "reason", "limited"):
                if tick_rec.get(key) != capture.last_tick.get(key):
                    return diverged(t_s, "", f"guard.{key}", tick_rec.get(key),
                                    capture.last_tick.get(key))
        assert capture.last_setpoints is not None
        _t, vel, yaw = capture.last_setpoints
        for i, v in enumerate(recorded["vehicles"]):
            rv = [math.nan if x is None else float(x) for x in v["vel_ned_m_s"]]
            for c in range(3):
                if not _same(rv[c], float(vel[i, c])):
                    return diverged(t_s, v["name"], f"vel_ned_m_s[{c}]", rv[c], float(vel[i, c]))
            ry = math.nan if v["yaw_rad"] is None else float(v["yaw_rad"])
            if not _same(ry, float(yaw[i])):
                return diverged(t_s, v["name"], "yaw_rad", ry, float(yaw[i]))
        if on_tick is not None:
            on_tick(ticks, t_s)
    return CheckResult(ticks, planning_ticks, None, time.perf_counter() - w0,
                       0.0 if ticks == 0 else t_last - t_first)


def _following(entries: list[Any], k: int) -> tuple[dict[str, Any] | None,
                                                    dict[str, Any] | None, bool]:
    """The ``/planner/tick`` and ``/planner/inputs`` records of the tick whose setpoints
    are ``entries[k]``: they follow it, before the next tick's setpoints. The flag is
    False when the log ends first (the tick's own records may have been cut off)."""
    tick_rec = inputs_rec = None
    for e in entries[k + 1:]:
        if e.topic == TOPIC_SETPOINTS:
            return tick_rec, inputs_rec, True
        if e.topic == TOPIC_TICK and tick_rec is None:
            tick_rec = json.loads(e.data)
        elif e.topic == TOPIC_INPUTS and inputs_rec is None:
            inputs_rec = json.loads(e.data)
            return tick_rec, inputs_rec, True
    return tick_rec, inputs_rec, False


def _refusals(links: list[Any]) -> str:
    """The signed frames the replay's links refused: a log replayed with another key
    than its flight's refuses every frame, and the divergence is then at the first tick."""
    bad = [(lk.name, lk.verifier.rejected.bad_signature) for lk in links
           if lk.verifier is not None and lk.verifier.rejected.bad_signature]
    if not bad:
        return ""
    total = sum(n for _, n in bad)
    return (f"the replay refused {total} recorded frame(s) for a bad signature, "
            f"{', '.join(f'{name} {n}' for name, n in bad)}: is the mission's signing key "
            f"the flight's?")


def _set_origins(pipe: TickPipeline, mission: Mission, links: list[Any]) -> None:
    """Each vehicle's local-frame origin, as the fleet resolved it before arming."""
    if mission.frame == "spawn":
        pipe.origins_ned_m[:] = [v.spawn_ned_m for v in mission.vehicles]
        return
    for i, lk in enumerate(links):
        origin = lk.local_origin_ned_m()
        if origin is not None:
            pipe.origins_ned_m[i] = origin
