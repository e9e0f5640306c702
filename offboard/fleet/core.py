"""The fleet: the loop, the mission sequence and the safe stop, composed.

:class:`Fleet` builds one flight's parts and runs them: the loop
(:class:`~offboard.fleet.loop.FleetLoop`: every pass reads the links, sends heartbeats,
checks liveness and runs the tick on its schedule), the sequence
(:class:`~offboard.fleet.sequencer.Sequencer`: connect, wait for health, arm, take off,
pre-stream setpoints, enter offboard, run the mission, hold, land, disarm) and the safe
stop (:class:`~offboard.fleet.safe_stop.SafeStop`).

:meth:`Fleet.run` is all or nothing: if any step fails for any vehicle, if a link is
lost, if the planner faults or if the user presses Ctrl-C, every airborne vehicle is
put in Hold and landed, and every armed vehicle on the ground is disarmed. A fleet in
which a vehicle is already armed or flying is refused before any command is sent, and
left as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from offboard.clock import SystemClock, WallClock
from offboard.domain import Goal, Route, World
from offboard.estimation import DeclaredWorld
from offboard.estimation.tracker import Tracker
from offboard.estimation.world import TrackedWorld, WorldEstimator
from offboard.fleet.errors import FleetError, LeftOffboard, StopRequested, TakeoverRefused
from offboard.fleet.loop import FleetLoop
from offboard.fleet.metrics import FlightMetrics
from offboard.fleet.result import ArmedReport, FlightResult
from offboard.fleet.safe_stop import SafeStop
from offboard.fleet.sequencer import Sequencer
from offboard.fleet.tick import Recorder, TickInputs
from offboard.fleet.view import FleetSnapshot
from offboard.link.base import CommandError, LinkLost, VehicleLink
from offboard.mission import Mission, RouteConfig
from offboard.planning.base import Planner
from offboard.safety.layer import SafetyLayer
from offboard.safety.runner import InlineRunner, PlannerFault, PlannerRunner

__all__ = ["Fleet", "FlightResult", "ArmedReport", "TickInputs", "StopRequested", "FleetError",
           "TakeoverRefused", "LeftOffboard", "mission_world"]

Array = NDArray[np.float64]


def _route(r: RouteConfig) -> Route:
    return Route(np.array(r.waypoints_ned_m, dtype=float),
                 None if r.times_s is None else np.array(r.times_s, dtype=float))


def mission_world(mission: Mission) -> World:
    """The static part of the world a planner sees, from the mission."""
    if mission.goal.centre is not None:
        goal = Goal(mission.goal.radius_m, centre=_route(mission.goal.centre))
    else:
        goal = Goal(mission.goal.radius_m, vehicles=tuple(
            _route(v.route) for v in mission.vehicles if v.route is not None))
    s = mission.safety
    return World(obstacles=(), goal=goal, formation_offsets_ned_m=mission.offsets_array,
                 v_max_m_s=s.v_max_m_s, d_safe_obstacle_m=s.d_safe_obstacle_m,
                 d_safe_vehicle_m=s.d_safe_vehicle_m, no_fly_zones=mission.no_fly_zones,
                 terrain=mission.terrain)


def world_estimator_for(mission: Mission) -> WorldEstimator:
    """The mission's declared obstacles, with the tracks of what the vehicles sense beside
    them unless the mission turns tracking off."""
    declared = DeclaredWorld(mission_world(mission), mission.known_obstacles)
    if mission.tracking is None:
        return declared
    return TrackedWorld(declared, Tracker(mission.tracking))


class Fleet:
    """Sequences ``links`` (one per mission vehicle, in order) through ``mission``.

    ``clock`` is the wall clock (:class:`~offboard.clock.SystemClock` by default; the
    lockstep harness passes one that steps the simulation). ``speed`` is how fast the
    vehicles' time runs against it (a simulator's ``--speed``); it scales the wall-time
    timeouts. ``world_estimator`` replaces the declared-obstacle world.

    On a clock that stands still while the service works (lockstep) the planner's budget
    is judged in vehicle time, in which a call takes none: a call longer than the budget
    on the machine's clock is used, and counted in the result's ``ticks_over_budget``
    (:class:`~offboard.safety.runner.InlineRunner`). ``enforce_budget`` judges it on the
    machine's clock there too, as in real time: such a call is the guard's fallback.

    ``commanded`` (all by default), ``clock_of`` and ``sequencer`` are an agent's
    (:mod:`offboard.agents`): the vehicles this fleet commands, the links whose stamps
    are on another link's clock (:class:`~offboard.fleet.clock.FleetClock`), and the
    sequence (made from the loop and the safe stop).
    """

    def __init__(self, mission: Mission, links: Sequence[VehicleLink], planner: Planner,
                 recorder: Recorder | None = None, speed: float = 1.0,
                 clock: WallClock | None = None,
                 on_update: Callable[[FleetSnapshot], None] | None = None,
                 world_estimator: WorldEstimator | None = None,
                 enforce_budget: bool = False, commanded: Sequence[bool] | None = None,
                 clock_of: Sequence[int] | None = None,
                 sequencer: Callable[[FleetLoop, SafeStop], Sequencer] | None = None,
                 safety: SafetyLayer | None = None) -> None:
        if len(links) != len(mission.vehicles):
            raise ValueError("one link per mission vehicle")
        self.planner = planner
        self.enforce_budget = enforce_budget
        self.safety = safety if safety is not None else SafetyLayer.for_mission(mission)
        self.guard = self.safety.guard
        self.metrics = FlightMetrics(mission)
        self.loop = FleetLoop(
            mission, links, clock if clock is not None else SystemClock(), speed, recorder,
            self.safety, self.metrics,
            world_estimator if world_estimator is not None else world_estimator_for(mission),
            planner.name, on_update, commanded=commanded, clock_of=clock_of)
        self.stopper = SafeStop(self.loop)
        self.sequencer = (sequencer or Sequencer)(self.loop, self.stopper)
        loop = self.loop
        self.links, self.n, self.names = loop.links, loop.n, loop.names
        self.recorder, self.speed, self.wall, self.clock = (loop.recorder, loop.speed,
                                                            loop.wall, loop.clock)
        self.tick, self.slots = loop.tick, loop.slots

    @property
    def mission(self) -> Mission:
        return self.loop.mission

    @mission.setter
    def mission(self, mission: Mission) -> None:  # before run: what the sequence reads
        self.loop.mission = mission

    @property
    def phase(self) -> str:
        return self.loop.phase

    @property
    def result(self) -> FlightResult:
        return self.loop.result

    @property
    def view_error(self) -> str:
        """Why the live view was turned off, if its callback failed ("" if it did not)."""
        return self.loop.view_error

    def request_stop(self) -> None:
        """Ask for a safe stop (Hold, land, disarm). Safe to call from a signal handler."""
        self.loop.stop_requested = True

    def run(self) -> FlightResult:
        """Fly the mission. Returns the result; never leaves a vehicle armed on purpose."""
        loop = self.loop
        opened: list[VehicleLink] = []
        loop.result = FlightResult(True, "")
        touched = True
        try:
            try:
                for link in loop.links:
                    link.open()
                    opened.append(link)
            except OSError as exc:
                raise FleetError(str(exc)) from exc
            budget_s = loop.mission.planner.budget_s
            loop.tick.runner = (
                PlannerRunner(self.planner, budget_s, loop.wall.perf_s) if loop.wall.real_time
                else InlineRunner(self.planner, budget_s, loop.wall.perf_s,
                                  enforce=self.enforce_budget))
            self.sequencer.run()
            if loop.result.success:
                loop.result.reason = "mission complete: every vehicle reached the goal and landed"
            else:  # ended by the planner (goal unreachable): landed all the same
                loop.result.reason += "; every vehicle held, landed and disarmed"
        except TakeoverRefused as exc:
            touched = False  # nothing was sent to any vehicle, and nothing will be
            loop.result.fail(str(exc))
            loop.set_phase("refused", str(exc))
        except (FleetError, CommandError, LinkLost, StopRequested, PlannerFault) as exc:
            loop.result.fail(str(exc))
            if opened:
                self.stopper.run()
        except Exception as exc:  # a bug must not leave vehicles flying
            loop.result.fail(f"internal error: {type(exc).__name__}: {exc}")
            if opened:
                self.stopper.run()
        finally:
            loop.streaming = False
            if loop.tick.runner is not None:
                loop.result.ticks_over_budget = getattr(loop.tick.runner, "over_budget", 0)
                left = loop.tick.runner.close()
                if left is not None:
                    loop.result.planner_left_running = left
            self.stopper.report_armed(touched)
            for link in opened:
                link.close()
            self.stopper.finish()
        return loop.result
