"""The lockstep harness: the planner service and the simulator in one process, one clock.

The simulator's MAVLink endpoint and the service's links exchange their real MAVLink
bytes through a :class:`~offboard.harness.memory.MemoryNetwork`, so the same codec,
link, fleet, guard and planner code run as in a UDP flight. The service's wall clock is
a :class:`LockstepClock`: whenever the fleet waits for input, the simulation advances by
one I/O period (10 ms of vehicle time, as ``sitl-sim`` polls and sends), and the wall
clock reads the simulated time. A flight is therefore deterministic for a seed and runs
as fast as the CPU allows.

One thing stays on the machine's real clock: the planner's tick budget, which the guard
enforces in real time whatever clock drives the flight. A planner that finishes within
its budget leaves the flight deterministic. The tick latency figures are measured on the
machine's clock too, for the flight's summary; the log records them on the flight's
clock, on which a tick takes no time. A planner that decides off the tick (dmpc) is waited for: the fleet's
:class:`~offboard.safety.runner.InlineRunner` has its decision ready at the vehicle time
it is due (the planner's ``await_due``, outside the budget), so such a flight is
deterministic too.

In a lockstep flight log, ``log_time`` is the simulated time since the simulation
started, in nanoseconds; ``started_utc`` is that clock's zero (1970-01-01T00:00:00Z);
``compute_s`` and ``plan_s`` of ``/planner/tick`` are 0; MAVLink signing timestamps
count on from the signing epoch's zero, one per frame. Two runs with one seed, no planner
call over its budget, write the same flight and truth logs, byte for byte.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from offboard.fleet import Fleet, FleetSnapshot, FlightResult
from offboard.harness.memory import MemoryNetwork
from offboard.harness.truth import TruthCollision, judge
from offboard.link.flavours import flavour
from offboard.link.mavlink_link import MavlinkLink
from offboard.mission import Mission
from offboard.planning.base import Planner
from offboard.service import build_planner, open_recorder
from sitl_sim.core import Simulation
from sitl_sim.endpoint import MavlinkEndpoint, PortConfig
from sitl_sim.scenario import Scenario, load_scenario
from sitl_sim.truth import TruthRecorder

__all__ = ["LockstepClock", "Lockstep", "LockstepFlight", "fly_lockstep", "load_sim_scenario"]

HOST = "127.0.0.1"
IO_PERIOD_S = 0.01  # the simulator's socket and telemetry period (as sitl_sim.endpoint.run)


class LockstepClock:
    """A wall clock whose time is the simulation's, advanced by ``step`` in ``wait``."""

    real_time = False

    def __init__(self, step: Callable[[], None], now_s: Callable[[], float]) -> None:
        self._step = step
        self._now_s = now_s

    def monotonic_s(self) -> float:
        return self._now_s()

    def time_ns(self) -> int:
        return int(round(self._now_s() * 1e9))

    def perf_s(self) -> float:
        return time.perf_counter()

    def wait(self, timeout_s: float, fds: Sequence[int]) -> Sequence[int] | None:
        self._step()
        return None  # in-memory ports have no descriptors: every link is read


def load_sim_scenario(mission: Mission, loss: float | None = None,
                      latency_ms: float | None = None) -> Scenario:
    """The simulator's reading of the mission file, with optional link faults on every link."""
    scenario = load_scenario(mission.source)
    if loss is None and latency_ms is None:
        return scenario
    return replace(scenario, vehicles=tuple(
        replace(v, link=replace(
            v.link, loss=v.link.loss if loss is None else loss,
            latency_ms=v.link.latency_ms if latency_ms is None else latency_ms))
        for v in scenario.vehicles))


class Lockstep:
    """A :class:`Simulation` behind its MAVLink endpoint on an in-memory network.

    ``links`` are built on the mission's vehicle order; vehicle i's link listens where
    the endpoint sends it (``client_base_port + i``), whatever the mission's connection
    strings say, since no socket is involved.
    """

    def __init__(self, mission: Mission, scenario: Scenario, seed: int = 0,
                 truth_path: Path | None = None) -> None:
        if len(scenario.vehicles) != len(mission.vehicles):
            raise ValueError("the scenario and the mission have different vehicles")
        self.mission = mission
        self.net = MemoryNetwork()
        self.sim = Simulation(scenario)
        n = len(mission.vehicles)
        # PX4 SITL's layout (vehicle ports 40 above the links') while it does not overlap
        base = mission.client_base_port + (40 if n <= 40 else n + 100)
        self.ports = PortConfig(host=HOST, base_port=base,
                                client_base_port=mission.client_base_port, gcs_port=None)
        self.endpoint = MavlinkEndpoint(self.sim, self.ports, seed=seed,
                                        port_factory=self.net.bind,
                                        wall_s=lambda: self.sim.t_s)
        self._chunk = max(1, round(IO_PERIOD_S / self.sim.dt_s))
        self.clock = LockstepClock(self.step, lambda: self.sim.t_s)
        self.truth = (None if truth_path is None
                      else TruthRecorder(truth_path, self.sim, mission_text=mission.text))
        self.steps = 0
        self.on_step: Callable[[], None] | None = None  # after each step (evaluation's truth)

    def open(self) -> None:
        self.endpoint.open()
        if self.truth is not None:
            self.truth.open()

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()
        self.endpoint.close()

    def step(self) -> None:
        """One I/O period: deliver what the links sent, step the physics, send telemetry."""
        self.endpoint.poll(0.0)
        self.sim.step(self._chunk)
        self.endpoint.emit_due()
        if self.truth is not None:
            self.truth.sample()
        self.steps += 1
        if self.on_step is not None:
            self.on_step()

    def links(self, tap: Callable[[str, str, bytes, int], None] | None = None
              ) -> list[MavlinkLink]:
        out = []
        for v in self.mission.vehicles:
            conn = f"udpin:{HOST}:{self.mission.client_base_port + v.index}"
            out.append(MavlinkLink(v.name, v.sysid, conn, flavour(v.autopilot),
                                   self.mission.origin.lat_lon_alt, tap=tap, clock=self.clock,
                                   signing_key=v.signing_key, signing_link_id=v.index,
                                   transport=self.net.port(HOST, self.mission.client_base_port
                                                           + v.index)))
        return out

    def collisions(self) -> list[TruthCollision]:
        return [TruthCollision(c.t_s, c.kind, c.vehicle, c.other, c.distance_m)
                for c in self.sim.collisions]


@dataclass
class LockstepFlight:
    result: FlightResult
    vehicle_time_s: float  # simulated time flown
    wall_s: float
    log_path: Path | None
    truth_path: Path | None

    @property
    def real_time_factor(self) -> float:
        return self.vehicle_time_s / self.wall_s if self.wall_s > 0 else math.inf


def fly_lockstep(mission: Mission, log_path: Path | None, *, seed: int = 0,
                 planner: Planner | None = None, scenario: Scenario | None = None,
                 truth_path: Path | None = None,
                 on_update: Callable[[FleetSnapshot], None] | None = None,
                 fleet_hook: Callable[[Fleet], None] | None = None,
                 live_port: int | None = None, enforce_budget: bool = False) -> LockstepFlight:
    """Fly ``mission`` in lockstep with the bundled simulator, judged on its truth.

    ``log_path`` None records nothing (``live_port``: the recorder serves the Foxglove
    views live on it too). ``planner`` defaults to the mission's;
    ``scenario`` to the simulator's reading of the mission file. ``fleet_hook`` sees the
    fleet before it flies (tests use it to ask for a stop). ``enforce_budget`` judges the
    planner's budget on the machine's clock, as in real time (:class:`Fleet`); by
    default a lockstep flight does not depend on the machine's load.
    """
    scenario = scenario if scenario is not None else load_sim_scenario(mission)
    harness = Lockstep(mission, scenario, seed=seed, truth_path=truth_path)
    recorder = (open_recorder(mission, log_path, live_port=live_port, clock=harness.clock)
                if log_path is not None else None)
    w0 = time.perf_counter()
    try:
        harness.open()
        links = harness.links(tap=recorder.frame if recorder is not None else None)
        fleet = Fleet(mission, links, planner if planner is not None else build_planner(mission),
                      recorder=recorder, clock=harness.clock, on_update=on_update,
                      enforce_budget=enforce_budget)
        if fleet_hook is not None:
            fleet_hook(fleet)
        result = fleet.run()
    finally:
        wall = time.perf_counter() - w0
        harness.close()
        if recorder is not None:
            recorder.close()
    judge(result, harness.collisions(), mission)
    return LockstepFlight(result, harness.sim.t_s, wall, log_path, truth_path)
