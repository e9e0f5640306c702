"""Every vehicle's agent and the simulator in one process, in lockstep: ``fly --agents --lockstep``.

The simulator runs behind its MAVLink endpoint on an in-memory network as in
:mod:`offboard.harness.lockstep`; each vehicle's agent (:class:`~offboard.agents.Agent`)
has its own MAVLink link to its own vehicle, its own planner, safety layer and log, and
its end of an in-memory stand-in for the agents' network
(:class:`~offboard.agents.bus.MemoryNetwork`) that delays and loses messages by the
same seeded model as the test transport over Zenoh (:class:`~offboard.agents.bus.LinkModel`).

The agents take turns (:class:`Turns`): each runs in a thread of its own, but only one
runs at a time, in the mission's vehicle order, each until it waits for input; after
the last, the simulation advances one I/O period. A flight is therefore deterministic
for a seed, as a lockstep flight of the service is.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.agents.agent import DEFAULT_DELAY_BUDGET_S, Agent
from offboard.agents.bus import LinkModel, mission_key
from offboard.agents.bus import MemoryNetwork as AgentMemoryNetwork
from offboard.agents.network import AgentNetwork
from offboard.fleet import ArmedReport, FlightResult
from offboard.harness.agent_procs import AgentProcess, start_agents, stop_agent, wait_agents
from offboard.harness.lockstep import HOST, Lockstep, LockstepClock, load_sim_scenario
from offboard.harness.truth import judge
from offboard.link.flavours import flavour
from offboard.link.mavlink_link import MavlinkLink
from offboard.mission import Mission
from offboard.service import build_planner, open_recorder
from sitl_sim.scenario import Scenario

__all__ = ["Turns", "AgentClock", "AgentsFlight", "fly_agents_lockstep", "AgentKilled",
           "agents_log_dir", "combine_results", "fly_agent_processes"]


def agents_log_dir(log_path: Path) -> Path:
    """Where a flight's agents' logs go: ``<log without .mcap>.agents/``."""
    return log_path.with_name(log_path.stem + ".agents")


class AgentKilled(BaseException):
    """Raised in an agent's thread to end it at once, as a process killed ends: no safe
    stop, no goodbye on the network (a BaseException: the fleet's handlers let it by)."""


class Turns:
    """Threads that run one at a time, in order, each until it calls :meth:`wait`;
    ``step`` runs after the last of each round."""

    def __init__(self, step: Callable[[], None]) -> None:
        self._step = step
        self._order: list[int] = []
        self._sem: dict[int, threading.Semaphore] = {}
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._kill: set[int] = set()
        self.errors: dict[int, BaseException] = {}

    def add(self, key: int) -> None:
        self._order.append(key)
        self._sem[key] = threading.Semaphore(0)

    def _pass_on(self, key: int, leaving: bool) -> None:
        with self._lock:
            pos = self._order.index(key)
            if leaving:
                self._order.pop(pos)
                if not self._order:
                    self._done.set()
                    return
                wrapped = pos == len(self._order)  # it was the round's last
                nxt_pos = 0 if wrapped else pos
            else:
                nxt_pos = (pos + 1) % len(self._order)
                wrapped = nxt_pos == 0
            nxt = self._order[nxt_pos]
        if wrapped:
            self._step()
        self._sem[nxt].release()

    def wait(self, key: int) -> None:
        """Agent ``key`` waits for input: the next one runs (the simulation steps after
        the last of the round), and ``key`` runs again on its turn."""
        self._pass_on(key, leaving=False)
        self._sem[key].acquire()
        if key in self._kill:
            raise AgentKilled(f"agent {key} killed")

    def kill(self, key: int) -> None:
        """End agent ``key`` at its next wait (called from another agent's turn)."""
        self._kill.add(key)

    def run(self, bodies: dict[int, Callable[[], None]], timeout_s: float) -> None:
        """Run each body in its thread, taking turns, until every one has returned."""
        def main(key: int, body: Callable[[], None]) -> None:
            self._sem[key].acquire()
            try:
                if key not in self._kill:
                    body()
            except AgentKilled:
                pass
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                self.errors[key] = exc
            finally:
                self._pass_on(key, leaving=True)

        threads = [threading.Thread(target=main, args=(k, b), name=f"agent-{k}", daemon=True)
                   for k, b in bodies.items()]
        for t in threads:
            t.start()
        self._sem[self._order[0]].release()
        if not self._done.wait(timeout_s):
            raise TimeoutError(f"the agents did not finish in {timeout_s:.0f} s of wall time")
        for t in threads:
            t.join(1.0)


class AgentClock(LockstepClock):
    """One agent's wall clock in lockstep: the simulation's time; waiting is its turn."""

    def __init__(self, turns: Turns, key: int, now_s: Callable[[], float]) -> None:
        super().__init__(lambda: turns.wait(key), now_s)


@dataclass
class AgentsFlight:
    results: dict[str, FlightResult]  # each agent's own, by vehicle
    result: FlightResult  # the flight's: every agent's, judged on the truth
    vehicle_time_s: float
    wall_s: float
    log_paths: dict[str, Path] = field(default_factory=dict)
    truth_path: Path | None = None
    messages: dict[str, dict[str, int]] = field(default_factory=dict)  # per agent
    killed: list[str] = field(default_factory=list)
    # every agent's planner's decisions' compute (ms), where it decides off the tick (dmpc)
    decision_ms: list[float] = field(default_factory=list)


def combine_results(results: dict[str, FlightResult],
                    killed: Sequence[str] = ()) -> FlightResult:
    """The flight's result from its agents': a success when every agent not killed
    succeeded; the figures are the worst of theirs."""
    alive = {n: r for n, r in results.items() if n not in killed}
    ok = all(r.success for r in alive.values())
    if ok:
        why = "every agent's mission complete: every vehicle reached the goal and landed"
        if killed:
            why = (f"every agent's mission complete but {', '.join(killed)} "
                   f"(killed): the others reached the goal and landed")
    else:
        why = "; ".join(f"{n}: {r.reason}" for n, r in alive.items() if not r.success)
    out = FlightResult(ok, why)
    seps = [r.min_separation_m for r in alive.values() if math.isfinite(r.min_separation_m)]
    out.min_separation_m = min(seps) if seps else math.inf
    times = [r.mission_time_s for r in alive.values() if math.isfinite(r.mission_time_s)]
    out.mission_time_s = max(times) if times else math.nan
    for r in alive.values():
        out.left_armed.extend(r.left_armed)
        out.lost_vehicles.extend(v for v in r.lost_vehicles if v not in out.lost_vehicles)
        out.fallbacks += r.fallbacks
    # the first fallback of the first agent, in the mission's order, that fell back, named
    out.first_fallback = next((f"{n}: {r.first_fallback}" for n, r in alive.items()
                               if r.fallbacks and r.first_fallback), "")
    return out


def fly_agents_lockstep(mission: Mission, log_dir: Path | None, *, seed: int = 0,
                        network: LinkModel | None = None,
                        delay_budget_s: float | None = None,
                        scenario: Scenario | None = None, truth_path: Path | None = None,
                        kill: tuple[str, float] | None = None,
                        timeout_s: float = 1800.0,
                        fleet_hook: Callable[[Any], None] | None = None) -> AgentsFlight:
    """Fly ``mission`` with one agent per vehicle, in lockstep, judged on the truth.

    ``network`` is the agents' network's delay, jitter and loss (perfect by default);
    ``delay_budget_s`` what the agents allow for it (default: its delay and jitter, and
    at least :data:`~offboard.agents.agent.DEFAULT_DELAY_BUDGET_S`). ``log_dir`` gets one
    log per agent, ``<vehicle>.mcap``. ``kill`` = (vehicle, mission seconds) ends that
    agent then, as a killed process ends. ``fleet_hook`` sees each agent's fleet before
    it flies (a signal's stop request goes to all of them).
    """
    model = network if network is not None else LinkModel(seed=seed)
    if delay_budget_s is None:
        delay_budget_s = max(DEFAULT_DELAY_BUDGET_S, model.delay_s + model.jitter_s)
    scenario = scenario if scenario is not None else load_sim_scenario(mission)
    harness = Lockstep(mission, scenario, seed=seed, truth_path=truth_path)
    turns = Turns(harness.step)
    net = AgentMemoryNetwork(mission_key(mission.name), lambda: int(round(harness.sim.t_s * 1e9)),
                             model)
    agents: dict[int, Agent] = {}
    recorders = []
    results: dict[str, FlightResult] = {}
    logs: dict[str, Path] = {}
    killed: list[str] = []
    w0 = time.perf_counter()
    try:
        harness.open()
        for v in mission.vehicles:
            turns.add(v.index)
            clock = AgentClock(turns, v.index, lambda: harness.sim.t_s)
            rec = None
            if log_dir is not None:
                logs[v.name] = log_dir / f"{v.name}.mcap"
                rec = open_recorder(mission, logs[v.name], clock=clock)
                recorders.append(rec)
            port = mission.client_base_port + v.index
            link = MavlinkLink(v.name, v.sysid, f"udpin:{HOST}:{port}", flavour(v.autopilot),
                               mission.origin.lat_lon_alt,
                               tap=rec.frame if rec is not None else None, clock=clock,
                               signing_key=v.signing_key, signing_link_id=v.index,
                               transport=harness.net.port(HOST, port))
            an = AgentNetwork(net.join(v.name), clock.time_ns,
                              expected=tuple(u.name for u in mission.vehicles), recorder=rec)
            agents[v.index] = Agent(mission, v.name, link, an, build_planner(mission),
                                    recorder=rec, clock=clock, delay_budget_s=delay_budget_s)
            if fleet_hook is not None:
                fleet_hook(agents[v.index].fleet)
        if kill is not None:
            victim_name, kill_at_s = kill
            victim = next((a for a in agents.values() if a.name == victim_name), None)
            if victim is None:
                raise ValueError(f"no vehicle {victim_name!r} to kill")

            def watch(agent: Agent) -> None:
                loop = agent.fleet.loop
                if (not killed and not math.isnan(loop.mission_t0)
                        and loop.vehicle_time_s() - loop.mission_t0 >= kill_at_s):
                    killed.append(agent.name)
                    turns.kill(agent.index)
                    agent.network.bus.close()  # the token goes, as a dead process's does
            victim.on_pass = watch

        def body(agent: Agent) -> Callable[[], None]:
            def fly() -> None:
                results[agent.name] = agent.run()
            return fly

        turns.run({k: body(a) for k, a in agents.items()}, timeout_s)
    finally:
        wall = time.perf_counter() - w0
        harness.close()
        for rec in recorders:
            rec.close()
    for k, exc in turns.errors.items():
        raise RuntimeError(f"agent {mission.vehicles[k].name}: {type(exc).__name__}: {exc}") \
            from exc
    for name in killed:
        results.setdefault(name, FlightResult(False, "killed"))
    result = combine_results(results, killed)
    judge(result, harness.collisions(), mission)
    msgs = {a.name: {"sent": sum(a.network.sent.values()), "sent_bytes": a.network.sent_bytes,
                     "received": sum(a.network.received.values())} for a in agents.values()}
    decisions = [float(x) for a in agents.values()
                 for x in getattr(a.fleet.planner, "decision_ms", [])]
    return AgentsFlight(results, result, harness.sim.t_s, wall, logs, truth_path, msgs, killed,
                        decisions)


def _from_json(d: dict[str, Any] | None, proc: AgentProcess) -> FlightResult:
    if d is None:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return FlightResult(False, f"the agent gave no result (exit {proc.returncode}: {tail})")
    r = FlightResult(bool(d["success"]), str(d["reason"]))
    r.mission_time_s = math.nan if d["mission_time_s"] is None else float(d["mission_time_s"])
    sep = d["min_separation_m"]
    r.min_separation_m = math.inf if sep is None else float(sep)
    r.fallbacks = int(d["fallbacks"])
    r.first_fallback = str(d.get("first_fallback", ""))
    r.lost_vehicles = list(d["lost_vehicles"])
    r.left_armed = [ArmedReport(a["name"], False, a["detail"]) for a in d["left_armed"]]
    r.stop_errors = list(d["stop_errors"])
    r.plan_compute_s = [math.nan if x is None else float(x) for x in d.get("plan_compute_s", [])]
    return r


class _StopAll:
    """A stop request to every agent process: SIGTERM, which each takes as a safe stop."""

    def __init__(self, procs: list[AgentProcess]) -> None:
        self.procs = procs

    def request_stop(self) -> None:
        for a in self.procs:
            if a.proc.poll() is None:
                a.proc.send_signal(signal.SIGTERM)


def fly_agent_processes(mission: Mission, log_dir: Path, speed: float, base_port: int,
                        delay_budget_ms: float | None = None,
                        on_start: Callable[[Any], None] | None = None
                        ) -> tuple[FlightResult, list[AgentProcess]]:
    """Every vehicle's agent as a process (:mod:`offboard.harness.agent_procs`), against
    vehicles already up (``--sitl``'s simulator, or real ones); their combined result.
    ``on_start`` gets an object whose ``request_stop()`` asks every agent for its safe
    stop."""
    procs = start_agents(mission, log_dir, speed, base_port, delay_budget_ms)
    if on_start is not None:
        on_start(_StopAll(procs))
    try:
        wait_agents(procs, timeout_s=(mission.time_limit_s + 180.0) / speed + 120.0)
    finally:
        for a in procs:
            stop_agent(a, grace_s=5.0)
    results = {a.name: _from_json(a.result, a) for a in procs}
    return combine_results(results), procs
