"""``offboard report LOG.mcap [--truth TRUTH.mcap] -o DIR``: a flight's figures, an
``index.html`` that shows them, and a ``summary.json``.

Everything comes from the log alone (and the simulator's truth log, if given): the
vehicles' positions, velocities and attitudes from the recorded received frames,
decoded afresh with plain pymavlink (``GLOBAL_POSITION_INT`` about the mission's origin,
``LOCAL_POSITION_NED``'s velocity, ``ATTITUDE``, ``VFR_HUD``'s throttle); the setpoints,
the planner's ticks and its diagnostics, the tracks and the phases from the planner's
channels; the obstacles, no-fly zones, terrain, formation and safety distances from the
mission stored in the log.

Definitions (``summary.json``):

* the *mission phase* runs from the ``mission`` phase to the next ``spread``, ``hold``,
  ``unreachable``, ``abort`` or ``aborted`` (or the end of the log), in the log's order;
* *positions at a tick*: at each ``/planner/setpoints`` message of the mission phase,
  each vehicle's latest ``GLOBAL_POSITION_INT`` received before it, in NED metres about
  the mission's origin (WGS-84 tangent plane);
* *separation*: the least distance between two vehicles' positions at a tick;
* *formation error* (missions with a formation): at a tick, the largest distance of a
  vehicle from its slot about the fleet's centroid, ``|(p_i - mean p) - (o_i - mean o)|``
  for the formation offsets ``o``.
"""

from __future__ import annotations

import html
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as _mavlink

from offboard.common.geodesy import geodetic_to_ned
from offboard.common.geometry import ground_down_m, obstacle_centres
from offboard.mission import Mission
from offboard.recording.reader import RecordedLog, read_log
from offboard.recording.writer import (
    TOPIC_PHASE,
    TOPIC_SETPOINTS,
    TOPIC_TICK,
    TOPIC_TRACKS,
    json_safe,
)
from offboard.replay.check import mission_from_log
from offboard.replay.openloop import TOPIC_RECORDED_SETPOINTS
from offboard.replay.summary import summarise

__all__ = ["FlightData", "load_flight", "load_agent_flights", "AgentLogsError", "make_report",
           "FIGURES"]

Array = NDArray[np.float64]

#: every figure a report may hold, and what it shows
FIGURES = {
    "trajectory_3d": "the flight in 3-D: vehicles, obstacles, tracks, no-fly zones, terrain",
    "top_view": "the flight from above",
    "separation": "the distance of every pair of vehicles over time, with the safety lines",
    "formation_error": "the formation error over time",
    "velocity": "each vehicle's setpoint against its achieved velocity",
    "attitude_thrust": "each vehicle's roll, pitch, yaw and throttle",
    "tick_latency": "the histogram of the planner's tick latency",
    "dmpc": "the DMPC's Nash iterations and cost at each tick",
    "setpoint_compare": "a --planner replay's setpoints against the recorded planner's",
}


@dataclass
class Series:
    t_s: list[float] = field(default_factory=list)
    v: list[list[float]] = field(default_factory=list)

    def arrays(self) -> tuple[Array, Array]:
        return np.asarray(self.t_s, dtype=float), np.asarray(self.v, dtype=float)


@dataclass
class FlightData:
    """What a report is made of, in log time (s from the log's first message)."""

    mission: Mission
    names: tuple[str, ...]
    t0_ns: int
    pos: dict[str, Series]  # NED m, from GLOBAL_POSITION_INT
    vel: dict[str, Series]  # NED m/s, from LOCAL_POSITION_NED
    att: dict[str, Series]  # roll, pitch, yaw (rad), from ATTITUDE
    throttle: dict[str, Series]  # % of full thrust, from VFR_HUD
    setpoint_t: list[float]  # log time of each /planner/setpoints
    setpoints: list[Array]  # (N, 3) each
    recorded_t: list[float]  # a --planner replay's recorded setpoints
    recorded: list[Array]
    tick_t: list[float]
    tick_compute_s: list[float]
    tick_diag: list[dict[str, Any]]
    phases: list[tuple[float, str, str]]
    tracks: list[tuple[float, list[dict[str, Any]]]]
    # positions at each mission-phase tick: (T,), (T, N, 3)
    tick_pos_t: Array
    tick_pos: Array
    log: RecordedLog
    #: whether each of ``setpoint_t`` came in the mission phase (as the log's order has it)
    setpoint_in_mission: list[bool] = field(default_factory=list)
    #: a flight of agents (:func:`load_agent_flights`): each agent's log, in the order of
    #: the vehicles (``log`` is the first); empty for one service's log
    agent_logs: tuple[RecordedLog, ...] = ()
    #: and what each agent's log alone holds
    agents: tuple[FlightData, ...] = ()


def _t(log_time: int, t0: int) -> float:
    return (log_time - t0) / 1e9


def load_flight(log: RecordedLog) -> FlightData:
    mission = mission_from_log(log)
    names = tuple(v.name for v in mission.vehicles)
    o = mission.origin
    t0 = min((e.log_time for e in log.entries), default=0)
    pos = {n: Series() for n in names}
    vel = {n: Series() for n in names}
    att = {n: Series() for n in names}
    thr = {n: Series() for n in names}
    latest: dict[str, list[float]] = {}
    setpoint_t: list[float] = []
    setpoints: list[Array] = []
    recorded_t: list[float] = []
    recorded: list[Array] = []
    tick_t: list[float] = []
    compute: list[float] = []
    diag: list[dict[str, Any]] = []
    phases: list[tuple[float, str, str]] = []
    tracks: list[tuple[float, list[dict[str, Any]]]] = []
    tp_t: list[float] = []
    tp: list[list[list[float]]] = []
    in_mission = False
    in_mission_at: list[bool] = []
    sysid = {int(v.sysid): v.name for v in mission.vehicles}
    for e in log.entries:
        t = _t(e.log_time, t0)
        if e.encoding == "mavlink":
            if not e.topic.endswith("/rx"):
                continue
            parser = _mavlink.MAVLink(None)
            parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(bytearray(e.data)) or []
            except Exception:  # pymavlink raises on some malformed input
                continue
            for m in msgs:
                name = sysid.get(m.get_srcSystem())
                if name is None or m.get_srcComponent() != 1:
                    continue
                kind = m.get_type()
                if kind == "GLOBAL_POSITION_INT":
                    p = list(geodetic_to_ned(o.lat_deg, o.lon_deg, o.alt_m, m.lat * 1e-7,
                                             m.lon * 1e-7, m.alt * 1e-3))
                    pos[name].t_s.append(t)
                    pos[name].v.append(p)
                    latest[name] = p
                elif kind == "LOCAL_POSITION_NED":
                    vel[name].t_s.append(t)
                    vel[name].v.append([m.vx, m.vy, m.vz])
                elif kind == "ATTITUDE":
                    att[name].t_s.append(t)
                    att[name].v.append([m.roll, m.pitch, m.yaw])
                elif kind == "VFR_HUD":
                    thr[name].t_s.append(t)
                    thr[name].v.append([float(m.throttle)])
            continue
        if e.encoding != "json":
            continue
        if e.topic == TOPIC_PHASE:
            d = json.loads(e.data)
            phases.append((t, d.get("phase", ""), d.get("detail", "")))
            if d.get("phase") == "mission":
                in_mission = True
            elif d.get("phase") in MISSION_ENDS:
                in_mission = False
        elif e.topic in (TOPIC_SETPOINTS, TOPIC_RECORDED_SETPOINTS):
            d = json.loads(e.data)
            v = np.array([[math.nan if x is None else x for x in s["vel_ned_m_s"]]
                          for s in d["vehicles"]], dtype=float).reshape(-1, 3)
            if e.topic == TOPIC_SETPOINTS:
                setpoint_t.append(t)
                setpoints.append(v)
                in_mission_at.append(in_mission)
                if in_mission and all(n in latest for n in names):
                    tp_t.append(t)
                    tp.append([latest[n] for n in names])
            else:
                recorded_t.append(t)
                recorded.append(v)
        elif e.topic == TOPIC_TICK:
            d = json.loads(e.data)
            c = d.get("compute_s")
            tick_t.append(t)
            compute.append(float(c) if isinstance(c, (int, float)) else math.nan)
            diag.append(dict(d.get("diagnostics") or {}))
        elif e.topic == TOPIC_TRACKS:
            d = json.loads(e.data)
            tracks.append((t, list(d.get("tracks", []))))
    return FlightData(mission, names, t0, pos, vel, att, thr, setpoint_t, setpoints,
                      recorded_t, recorded, tick_t, compute, diag, phases, tracks,
                      np.asarray(tp_t, dtype=float),
                      np.asarray(tp, dtype=float).reshape(len(tp), len(names), 3), log,
                      in_mission_at)


#: the phases that end the mission phase
MISSION_ENDS = ("spread", "hold", "unreachable", "abort", "aborted")

#: in a flight of agents, the key each tick's diagnostics gets for its agent's vehicle
AGENT_KEY = "agent"


def _held(t: Array, series_t: Array, values: Array) -> Array:
    """``values`` (K, ...) at each ``t``: the latest at or before it (NaN before the
    first)."""
    k = np.searchsorted(series_t, t, side="right") - 1
    out = np.full((len(t), *values.shape[1:]), np.nan)
    ok = k >= 0
    if len(values):
        out[ok] = values[k[ok]]
    return out


class AgentLogsError(ValueError):
    """Logs that are not one flight's agents' logs: the message says why."""


def load_agent_flights(logs: list[RecordedLog]) -> FlightData:
    """One flight from its agents' logs (``offboard fly --agents``: one log per vehicle,
    each with its own vehicle's frames, setpoints and ticks, and the same mission).

    Each vehicle's telemetry comes from the log that holds its frames; times are on the
    logs' common clock (log time, from the earliest first message). The setpoints are
    each vehicle's own agent's, held at every setpoint time of any agent; the positions
    at a tick, each vehicle's latest before it, at the mission-phase setpoints of the
    first vehicle's agent (the mission phase is its); the ticks' latencies are every
    agent's; the phases, tracks and diagnostics are the first vehicle's agent's."""
    if not logs:
        raise AgentLogsError("no agent logs")
    fds = [load_flight(log) for log in logs]
    first = fds[0]
    names = first.names
    for log, fd in zip(logs, fds):
        if fd.mission.name != first.mission.name or fd.names != names:
            raise AgentLogsError(f"{log.path}: the log of another flight (mission "
                             f"{fd.mission.name!r}, vehicles {', '.join(fd.names)}; "
                             f"{logs[0].path}: {first.mission.name!r}, {', '.join(names)})")
    owner: dict[str, int] = {}
    for k, fd in enumerate(fds):
        for name in names:
            if fd.pos[name].t_s:
                if name in owner:
                    raise AgentLogsError(f"{logs[owner[name]].path} and {logs[k].path} both "
                                     f"hold {name}'s frames: not one log per agent")
                owner[name] = k
    missing = [n for n in names if n not in owner]
    if missing:
        raise AgentLogsError(f"no log holds the frames of {', '.join(missing)} (an agent's "
                         f"log is missing)")
    idle = [str(logs[k].path) for k in range(len(fds)) if k not in owner.values()]
    if idle:
        raise AgentLogsError(f"{', '.join(idle)}: no vehicle's frames (not an agent's log)")
    # in the order of the vehicles
    order = [owner[n] for n in names]
    logs, fds = [logs[k] for k in order], [fds[k] for k in order]
    owner = {n: i for i, n in enumerate(names)}
    first = fds[0]
    t0 = min(fd.t0_ns for fd in fds)
    shift = [(fd.t0_ns - t0) / 1e9 for fd in fds]

    def moved(series: Series, k: int) -> Series:
        return Series([t + shift[k] for t in series.t_s], list(series.v))

    pos = {n: moved(fds[owner[n]].pos[n], owner[n]) for n in names}
    vel = {n: moved(fds[owner[n]].vel[n], owner[n]) for n in names}
    att = {n: moved(fds[owner[n]].att[n], owner[n]) for n in names}
    thr = {n: moved(fds[owner[n]].throttle[n], owner[n]) for n in names}
    own_sp = []
    for i, n in enumerate(names):
        k = owner[n]
        t = np.asarray(fds[k].setpoint_t, dtype=float) + shift[k]
        v = (np.stack(fds[k].setpoints)[:, i] if fds[k].setpoints else np.zeros((0, 3)))
        own_sp.append((t, v))
    grid = np.unique(np.concatenate([t for t, _v in own_sp])) if own_sp else np.zeros(0)
    sp = np.stack([_held(grid, t, v) for t, v in own_sp], axis=1) if len(grid) else None
    setpoints = [] if sp is None else list(sp)
    # every agent's ticks, in time order, each diagnostics naming its agent's vehicle
    ticks = sorted(((t + shift[k], c, {**d, AGENT_KEY: names[k]})
                    for k, fd in enumerate(fds)
                    for t, c, d in zip(fd.tick_t, fd.tick_compute_s, fd.tick_diag)),
                   key=lambda x: x[0])
    # positions at the first agent's mission-phase ticks (its own log cannot give them:
    # it holds no other vehicle's positions)
    tp_t = _mission_times(first) + shift[0]
    tp = np.stack([_held(tp_t, *pos[n].arrays()) if pos[n].t_s else
                   np.full((len(tp_t), 3), np.nan) for n in names], axis=1) \
        if len(tp_t) else np.zeros((0, len(names), 3))
    # the merged setpoints in the mission phase: within the first agent's mission ticks
    in_mission = ((grid >= tp_t[0]) & (grid <= tp_t[-1]) if len(tp_t)
                  else np.zeros(len(grid), dtype=bool))
    # as load_flight: only the ticks at which every vehicle's position is known
    known = np.isfinite(tp).all(axis=(1, 2))
    tp_t, tp = tp_t[known], tp[known]
    return FlightData(first.mission, names, t0, pos, vel, att, thr, list(grid), setpoints,
                      [], [], [t for t, _c, _d in ticks], [c for _t, c, _d in ticks],
                      [d for _t, _c, d in ticks],
                      [(t + shift[0], p, d) for t, p, d in first.phases],
                      [(t + shift[0], tr) for t, tr in first.tracks],
                      np.asarray(tp_t, dtype=float), tp, logs[0],
                      setpoint_in_mission=[bool(x) for x in in_mission],
                      agent_logs=tuple(logs), agents=tuple(fds))


def separation(fd: FlightData) -> tuple[Array, Array, list[tuple[int, int]]]:
    """(T,) times, (T, P) distances of each pair, the pairs."""
    n = len(fd.names)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if not pairs or len(fd.tick_pos_t) == 0:
        return fd.tick_pos_t, np.zeros((len(fd.tick_pos_t), 0)), pairs
    p = fd.tick_pos
    d = np.stack([np.linalg.norm(p[:, i] - p[:, j], axis=1) for i, j in pairs], axis=1)
    return fd.tick_pos_t, d, pairs


def formation_error(fd: FlightData) -> Array | None:
    """(T,) the formation error at each mission-phase tick; None without a formation."""
    offsets = fd.mission.offsets_array
    if offsets is None or len(fd.tick_pos_t) == 0:
        return None
    rel = fd.tick_pos - fd.tick_pos.mean(axis=1, keepdims=True)
    want = offsets - offsets.mean(axis=0, keepdims=True)
    return np.asarray(np.linalg.norm(rel - want[None], axis=2).max(axis=1), dtype=float)


def _mission_times(fd: FlightData) -> Array:
    """The times of ``fd``'s setpoints in its mission phase (see the module's text)."""
    t = np.asarray(fd.setpoint_t, dtype=np.float64)
    keep = np.asarray(fd.setpoint_in_mission, dtype=np.bool_)
    return np.asarray(t[keep], dtype=np.float64)


def _result(fd: FlightData) -> dict[str, Any]:
    if fd.agents:
        return _agents_result(fd)
    names = [p for _t, p, _d in fd.phases]
    t_mission = next((t for t, p, _d in fd.phases if p == "mission"), math.nan)
    t_end = next((t for t, p, _d in fd.phases if p in ("spread", "hold", "unreachable", "abort")
                  and t >= t_mission), math.nan)
    abort = next(((p, d) for _t, p, d in fd.phases if p in ("abort", "unreachable")), None)
    if abort is not None:
        result, reason = ("aborted" if abort[0] == "abort" else "unreachable"), abort[1]
    elif names and names[-1] == "done":
        result, reason = "completed", ""
    else:
        result, reason = "incomplete", f"the log ends in the {names[-1] if names else '?'} phase"
    return {"name": fd.mission.name, "planner": fd.mission.planner.kind, "result": result,
            "reason": reason, "phases": names,
            "mission_time_s": t_end - t_mission}


def _agents_result(fd: FlightData) -> dict[str, Any]:
    """A flight of agents' result: "completed" if every agent's is, else the first
    vehicle's agent's that is not, with its reason; the mission time is the longest."""
    each = {_own(a): _result(a) for a in fd.agents}
    out = dict(next(iter(each.values())))
    worse = next(((n, r) for n, r in each.items() if r["result"] != "completed"), None)
    if worse is not None:
        out["result"] = worse[1]["result"]
        out["reason"] = f"{worse[0]}'s agent: {worse[1]['reason'] or worse[1]['result']}"
    out["mission_time_s"] = max((r["mission_time_s"] for r in each.values()), default=math.nan)
    out["agents"] = {n: r["result"] for n, r in each.items()}
    return out


def _own(fd: FlightData) -> str:
    """The vehicle whose frames one agent's log holds."""
    return next(n for n in fd.names if fd.pos[n].t_s)


def _truth_summary(path: Path, mission: Mission) -> dict[str, Any]:
    tr = read_log(path)
    pos, ts = [], []
    collisions = []
    obstacles: list[dict[str, Any]] = []
    clearance = math.inf
    for e in tr.entries:
        if e.encoding != "json":
            continue
        d = json.loads(e.data)
        if e.topic == "/truth/vehicles":
            ts.append(float(d["t_s"]))
            p = np.array([v["pos_ned_m"] for v in d["vehicles"]], dtype=float)
            pos.append(p)
            for o in obstacles:
                c = np.asarray(o["center_ned_m"], dtype=float)
                r = float(o["radius_m"])
                if o.get("kind") == "cylinder":
                    dist = np.linalg.norm(p[:, :2] - c[None, :2], axis=1) - r
                else:
                    dist = np.linalg.norm(p - c[None], axis=1) - r
                clearance = min(clearance, float(dist.min()))
        elif e.topic == "/truth/collisions":
            collisions.append(d)
        elif e.topic == "/truth/obstacles":
            obstacles = list(d.get("obstacles", []))
    out: dict[str, Any] = {"path": str(path), "collisions": collisions,
                           "damage": list(tr.damage)}
    if pos:
        p = np.stack(pos)
        n = p.shape[1]
        best = (math.inf, -1, -1, math.nan)
        for i in range(n):
            for j in range(i + 1, n):
                dist = np.linalg.norm(p[:, i] - p[:, j], axis=1)
                k = int(np.argmin(dist))
                if dist[k] < best[0]:
                    best = (float(dist[k]), i, j, ts[k])
        names = [v.name for v in mission.vehicles]
        out["min_separation_m"] = (None if best[1] < 0 else {
            "value": best[0], "pair": [names[best[1]], names[best[2]]], "t_s": best[3]})
        out["min_obstacle_clearance_m"] = clearance if math.isfinite(clearance) else None
    return out


def summary(fd: FlightData, truth: Path | None = None) -> dict[str, Any]:
    t, d, pairs = separation(fd)
    sep: dict[str, Any] | None = None
    if d.size:
        k, p = np.unravel_index(int(np.argmin(d)), d.shape)
        i, j = pairs[int(p)]
        sep = {"value": float(d[k, p]), "pair": [fd.names[i], fd.names[j]],
               "t_s": float(t[k])}
    fe = formation_error(fd)
    logs = fd.agent_logs or (fd.log,)
    # a flight of agents: each vehicle's link from its own agent's log (each registers
    # every vehicle, and hears only its own)
    links = ([v for a, log in zip(fd.agents, logs) for v in summarise(log).vehicles
              if v.name == _own(a)] if fd.agent_logs
             else list(summarise(fd.log).vehicles))
    damage = ([f"{log.path}: {d}" for log in logs for d in log.damage] if fd.agent_logs
              else list(fd.log.damage))
    out: dict[str, Any] = {
        "log": [log.path for log in logs] if fd.agent_logs else fd.log.path,
        "complete": all(log.complete for log in logs), "damage": damage,
        "mission": _result(fd),
        "min_separation_m": sep,
        "safety": {"d_safe_vehicle_m": fd.mission.safety.d_safe_vehicle_m,
                   "min_separation_m": fd.mission.safety.min_separation_m},
        "formation_error_m": None if fe is None else {
            "max": float(fe.max()), "mean": float(fe.mean()), "final": float(fe[-1])},
        "ticks": len(fd.tick_t),
        "link": {v.name: {"rx_frames": v.rx_frames, "rx_rate_hz": v.rx_rate_hz,
                          "tx_frames": v.tx_frames, "bad_frames": v.bad_frames,
                          "gaps": v.gaps, "longest_gap_s": v.longest_gap_s}
                 for v in links},
    }
    if truth is not None:
        out["truth"] = _truth_summary(truth, fd.mission)
    return json_safe(out)


# ---------------------------------------------------------------------- figures
def _sphere(ax: Any, c: Any, r: float, color: str) -> None:
    u, v = np.mgrid[0:2 * np.pi:16j, 0:np.pi:9j]
    ax.plot_wireframe(c[1] + r * np.cos(u) * np.sin(v), c[0] + r * np.sin(u) * np.sin(v),
                      -c[2] + r * np.cos(v), color=color, linewidth=0.4, alpha=0.6)


def _cylinder(ax: Any, c: Any, r: float, h: float, color: str) -> None:
    a, z = np.mgrid[0:2 * np.pi:20j, 0:1:2j]
    ax.plot_wireframe(c[1] + r * np.cos(a), c[0] + r * np.sin(a), z * h, color=color,
                      linewidth=0.4, alpha=0.6)


def _extent(fd: FlightData) -> float:
    zs = [np.abs(s.arrays()[1]).max() for s in fd.pos.values() if s.v]
    return float(max(zs)) if zs else 10.0


def _fig_trajectory_3d(fd: FlightData, plt: Any) -> Any:
    fig = plt.figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    top = 2.0 * max(5.0, max((-s.arrays()[1][:, 2].min() for s in fd.pos.values() if s.v),
                             default=5.0))
    terrain = fd.mission.terrain
    if terrain is not None:
        xs = [s.arrays()[1] for s in fd.pos.values() if s.v]
        allp = np.concatenate(xs) if xs else np.zeros((1, 3))
        n_ = np.linspace(allp[:, 0].min() - 10, allp[:, 0].max() + 10, 40)
        e_ = np.linspace(allp[:, 1].min() - 10, allp[:, 1].max() + 10, 40)
        N, E = np.meshgrid(n_, e_)
        up = -ground_down_m(terrain, N.ravel(), E.ravel()).reshape(N.shape)
        ax.plot_surface(E, N, up, cmap="terrain", alpha=0.35, linewidth=0)
    for o in fd.mission.world.obstacles:
        c = obstacle_centres((o,), 0.0)[0]
        color = "tab:red" if o.known else "tab:purple"
        if o.kind == "cylinder":
            _cylinder(ax, c, o.radius_m, min(o.height_m, top), color)
        else:
            _sphere(ax, c, o.radius_m, color)
    for z in fd.mission.no_fly_zones:
        _cylinder(ax, (z.center_ne_m[0], z.center_ne_m[1], 0.0), z.radius_m,
                  min(z.height_m, top), "tab:orange")
    for name, s in fd.pos.items():
        if s.v:
            _t, p = s.arrays()
            ax.plot(p[:, 1], p[:, 0], -p[:, 2], label=name, linewidth=1.2)
    if fd.tracks:
        tp = np.array([tr["position_ned_m"] for _t, trs in fd.tracks for tr in trs
                       if tr.get("status") == "confirmed"], dtype=float).reshape(-1, 3)
        if len(tp):
            ax.scatter(tp[:, 1], tp[:, 0], -tp[:, 2], s=2, color="k", alpha=0.3,
                       label="tracks (confirmed)")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.set_title(f"{fd.mission.name}: trajectories (red: known obstacles, purple: "
                 f"sensed only, orange: no-fly)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def _fig_top_view(fd: FlightData, plt: Any) -> Any:
    fig, ax = plt.subplots(figsize=(7, 6.5))
    for o in fd.mission.world.obstacles:
        c = obstacle_centres((o,), 0.0)[0]
        ax.add_patch(plt.Circle((c[1], c[0]), o.radius_m, fill=False,
                                color="tab:red" if o.known else "tab:purple"))
        if o.moving:  # its path over the flight (vehicle time ~ log time from start)
            path = np.array([obstacle_centres((o,), t)[0] for t in
                             np.linspace(0.0, max(fd.setpoint_t or [1.0]), 50)])
            ax.plot(path[:, 1], path[:, 0], ":", color="tab:red", linewidth=0.8)
    for z in fd.mission.no_fly_zones:
        ax.add_patch(plt.Circle((z.center_ne_m[1], z.center_ne_m[0]), z.radius_m,
                                color="tab:orange", alpha=0.3))
    for name, s in fd.pos.items():
        if s.v:
            _t, p = s.arrays()
            ax.plot(p[:, 1], p[:, 0], label=name, linewidth=1.2)
            ax.plot(p[0, 1], p[0, 0], "o", color="k", markersize=3)
    slots = fd.mission.final_slots_ned_m()
    if len(slots):
        ax.plot(slots[:, 1], slots[:, 0], "x", color="k", label="goal slots")
    if fd.tracks:
        tp = np.array([tr["position_ned_m"] for _t, trs in fd.tracks for tr in trs
                       if tr.get("status") == "confirmed"], dtype=float).reshape(-1, 3)
        if len(tp):
            ax.plot(tp[:, 1], tp[:, 0], ".", color="k", markersize=1, alpha=0.3,
                    label="tracks (confirmed)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{fd.mission.name}: top view")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return fig


def _fig_separation(fd: FlightData, plt: Any) -> Any:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t, d, pairs = separation(fd)
    if d.size:
        for k, (i, j) in enumerate(pairs):
            ax.plot(t, d[:, k], linewidth=0.8,
                    label=f"{fd.names[i]}-{fd.names[j]}" if len(pairs) <= 10 else None)
        ax.plot(t, d.min(axis=1), color="k", linewidth=1.5, label="least")
    s = fd.mission.safety
    ax.axhline(s.d_safe_vehicle_m, color="tab:red", linestyle="--",
               label=f"d_safe_vehicle_m = {s.d_safe_vehicle_m:g} m")
    ax.axhline(s.min_separation_m, color="tab:red", linestyle=":",
               label=f"min_separation_m = {s.min_separation_m:g} m")
    ax.set_xlabel("log time (s)")
    ax.set_ylabel("distance between vehicles (m)")
    ax.set_title("pairwise distances in the mission phase" if d.size else
                 "pairwise distances: one vehicle, no pairs")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return fig


def _fig_formation_error(fd: FlightData, plt: Any) -> Any:
    fig, ax = plt.subplots(figsize=(8, 4))
    fe = formation_error(fd)
    if fe is not None:
        ax.plot(fd.tick_pos_t, fe, color="tab:blue")
        lim = fd.mission.safety.max_formation_error_m
        if math.isfinite(lim):
            ax.axhline(lim, color="tab:red", linestyle="--",
                       label=f"max_formation_error_m = {lim:g} m")
            ax.legend(fontsize=8)
        ax.set_title("formation error (the largest distance from a slot about the centroid)")
    else:
        ax.text(0.5, 0.5, "no formation in this mission (each vehicle has its own goal)",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_title("formation error")
    ax.set_xlabel("log time (s)")
    ax.set_ylabel("m")
    ax.grid(alpha=0.3)
    return fig


def _rows(n: int) -> int:
    return max(1, min(n, 8))


def _fig_velocity(fd: FlightData, plt: Any) -> Any:
    shown = fd.names[:_rows(len(fd.names))]
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.2 * len(shown)), sharex=True,
                             squeeze=False)
    sp = np.stack(fd.setpoints) if fd.setpoints else np.zeros((0, len(fd.names), 3))
    for r, name in enumerate(shown):
        ax = axes[r, 0]
        i = fd.names.index(name)
        t, v = fd.vel[name].arrays()
        for c, (lab, col) in enumerate(zip("NED", ("tab:blue", "tab:green", "tab:red"))):
            if len(t):
                ax.plot(t, v[:, c], color=col, linewidth=1.0, label=f"v{lab} achieved")
            if len(sp):
                ax.plot(fd.setpoint_t, sp[:, i, c], color=col, linewidth=0.8,
                        linestyle="--", label=f"v{lab} setpoint")
        ax.set_ylabel(f"{name} (m/s)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=6, ncol=6)
    axes[-1, 0].set_xlabel("log time (s)")
    fig.suptitle("velocity setpoint (dashed) against achieved (LOCAL_POSITION_NED)")
    return fig


def _fig_attitude(fd: FlightData, plt: Any) -> Any:
    shown = fd.names[:_rows(len(fd.names))]
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.2 * len(shown)), sharex=True,
                             squeeze=False)
    for r, name in enumerate(shown):
        ax = axes[r, 0]
        t, a = fd.att[name].arrays()
        if len(t):
            for c, lab in enumerate(("roll", "pitch", "yaw")):
                ax.plot(t, np.degrees(a[:, c]), linewidth=0.9, label=lab)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        tt, th = fd.throttle[name].arrays()
        if len(tt):
            ax2.plot(tt, th[:, 0], color="k", linewidth=0.8, label="throttle")
        else:
            ax2.text(0.99, 0.9, "no VFR_HUD in the log: no throttle", ha="right",
                     transform=ax.transAxes, fontsize=7)
        ax2.set_ylabel("throttle (%)")
    axes[0, 0].legend(fontsize=7, ncol=3, loc="upper left")
    axes[-1, 0].set_xlabel("log time (s)")
    fig.suptitle("attitude (ATTITUDE) and throttle (VFR_HUD)")
    return fig


def _fig_latency(fd: FlightData, plt: Any) -> Any:
    fig, ax = plt.subplots(figsize=(7, 4))
    c = np.asarray([x for x in fd.tick_compute_s if math.isfinite(x)], dtype=float) * 1e3
    if len(c):
        ax.hist(c, bins=50, color="tab:blue")
        ax.axvline(float(np.percentile(c, 50)), color="k", linestyle="--",
                   label=f"p50 {np.percentile(c, 50):.2f} ms")
        ax.axvline(float(np.percentile(c, 99)), color="tab:red", linestyle="--",
                   label=f"p99 {np.percentile(c, 99):.2f} ms")
        budget = fd.mission.planner.budget_s * 1e3
        ax.axvline(budget, color="tab:orange", label=f"budget {budget:.0f} ms")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no tick latency in the log", ha="center", transform=ax.transAxes)
    ax.set_xlabel("tick latency: telemetry in to setpoints out (ms)")
    ax.set_ylabel("ticks")
    ax.set_title(f"planner tick latency ({len(c)} ticks)")
    return fig


def _fig_dmpc(fd: FlightData, plt: Any) -> Any:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    by: dict[str, list[tuple[float, Any, Any]]] = {}
    for t, d in zip(fd.tick_t, fd.tick_diag):
        if "nash_iterations" in d:
            by.setdefault(str(d.get(AGENT_KEY, "")), []).append(
                (t, d.get("nash_iterations"), d.get("cost")))
    for agent, it in by.items():
        ts = [x[0] for x in it]
        a1.step(ts, [x[1] for x in it], where="post", label=agent or None)
        a2.plot(ts, [math.nan if x[2] is None else x[2] for x in it], label=agent or None)
    if len(by) > 1:
        a1.legend(fontsize=6, ncol=6)
    a1.set_ylabel("Nash iterations")
    a2.set_ylabel("cost (sum of J_i)" if not fd.agents else "cost (each agent's)")
    a2.set_xlabel("log time (s)")
    a1.set_title("DMPC solver: iterations and cost of the plan flown")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    return fig


def _fig_compare(fd: FlightData, plt: Any) -> Any:
    shown = fd.names[:_rows(len(fd.names))]
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.2 * len(shown)), sharex=True,
                             squeeze=False)
    mine = np.stack(fd.setpoints)
    theirs = np.stack(fd.recorded)
    for r, name in enumerate(shown):
        i = fd.names.index(name)
        ax = axes[r, 0]
        ax.plot(fd.recorded_t, np.linalg.norm(theirs[:, i], axis=1), label="recorded planner")
        ax.plot(fd.setpoint_t, np.linalg.norm(mine[:, i], axis=1), label=f"replayed "
                f"({fd.mission.planner.kind})", linestyle="--")
        ax.set_ylabel(f"{name} |v| (m/s)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("log time (s)")
    fig.suptitle("setpoint speed: the recorded planner against the replayed one (open loop)")
    return fig


def make_report(log_path: Path | list[Path], out_dir: Path,
                truth: Path | None = None) -> dict[str, Any]:
    """Write the figures, ``index.html`` and ``summary.json`` to ``out_dir``; return the
    summary (with ``figures`` and ``report_s``, the time it took). ``log_path`` is one
    service's log, or a list of a flight's agents' logs (:func:`load_agent_flights`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w0 = time.perf_counter()
    if isinstance(log_path, list):
        fd = load_agent_flights([read_log(p) for p in log_path])
    else:
        fd = load_flight(read_log(log_path))
    out_dir.mkdir(parents=True, exist_ok=True)
    makers = {"trajectory_3d": _fig_trajectory_3d, "top_view": _fig_top_view,
              "separation": _fig_separation, "formation_error": _fig_formation_error,
              "velocity": _fig_velocity, "attitude_thrust": _fig_attitude,
              "tick_latency": _fig_latency}
    if fd.mission.planner.kind == "dmpc" or any("nash_iterations" in d for d in fd.tick_diag):
        makers["dmpc"] = _fig_dmpc
    if fd.recorded and fd.setpoints:
        makers["setpoint_compare"] = _fig_compare
    written = []
    for name, make in makers.items():
        fig = make(fd, plt)
        fig.tight_layout()
        fig.savefig(out_dir / f"{name}.png", dpi=90)
        plt.close(fig)
        written.append(name)
    s = summary(fd, truth)
    s["figures"] = [f"{n}.png" for n in written]
    (out_dir / "summary.json").write_text(json.dumps(s, indent=1) + "\n")
    _index(out_dir, fd, s, written)
    s["report_s"] = time.perf_counter() - w0
    return s


def _index(out_dir: Path, fd: FlightData, s: dict[str, Any], figures: list[str]) -> None:
    m = s["mission"]
    rows = [f"<li>{html.escape(k)}: {html.escape(json.dumps(v))}</li>"
            for k, v in (("result", m["result"] + (f" ({m['reason']})" if m["reason"] else "")),
                         ("least separation", s["min_separation_m"]),
                         ("formation error", s["formation_error_m"]),
                         ("damage", s["damage"] or "none"))]
    if "truth" in s:
        rows.append(f"<li>truth: {html.escape(json.dumps({k: v for k, v in s['truth'].items() if k != 'path'}))}</li>")
    figs = "\n".join(f'<h2>{html.escape(FIGURES[n])}</h2><img src="{n}.png" alt="{n}">'
                     for n in figures)
    (out_dir / "index.html").write_text(
        "<!doctype html><html><head><meta charset=\"utf-8\">"
        f"<title>{html.escape(fd.mission.name)}: flight report</title>"
        "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}"
        "img{max-width:100%}</style></head><body>"
        f"<h1>{html.escape(fd.mission.name)} ({html.escape(fd.mission.planner.kind)})</h1>"
        f"<p>{html.escape(', '.join(str(log.path) for log in fd.agent_logs or (fd.log,)))}</p>"
        f"<ul>{''.join(rows)}</ul>"
        f"<p><a href=\"summary.json\">summary.json</a></p>{figs}</body></html>\n")
