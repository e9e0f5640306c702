"""The mission sequence: connect ... land, step by step through the fleet's loop.

:meth:`Sequencer.run` waits for a HEARTBEAT from every vehicle, refuses a vehicle of
another autopilot than its mission flavour and a fleet with one already armed or flying,
negotiates the telemetry streams, waits until every vehicle can arm, fixes the common
frame, sets the mode to arm in where the flavour has one, arms, takes off, pre-streams
setpoints, enters offboard, runs the mission to its goal, spaces the vehicles for landing,
holds and lands. Each step waits on :meth:`~offboard.fleet.loop.FleetLoop.wait` and
raises when it fails; what then happens to the vehicles is the safe stop's
(:mod:`offboard.fleet.safe_stop`).

The steps act on the vehicles the loop commands (all of them in ``offboard fly``). After
each of the steps that the fleet takes together (every vehicle ready, armed, airborne,
in offboard, at the goal) the sequence calls :meth:`Sequencer.reached`, which does
nothing here; an agent's sequence (:class:`~offboard.agents.sequence.AgentSequencer`)
announces the step there and waits until every neighbour has announced it too.
"""

from __future__ import annotations

import math

from offboard.fleet.errors import FleetError, TakeoverRefused
from offboard.fleet.loop import FleetLoop
from offboard.fleet.safe_stop import SafeStop
from offboard.link.base import CommandError, CommandResult, Mode, VehicleLink
from offboard.safety.runner import PlannerFault

__all__ = ["Sequencer", "TAKEOFF_HEIGHT_TOLERANCE_M", "TAKEOFF_HOLD_TOLERANCE_M"]

# not ready yet: the arm is sent again
_RETRY_ARM_RESULTS = (CommandResult.TEMPORARILY_REJECTED, CommandResult.FAILED)
# A takeoff is over when the vehicle is in the air this close below the takeoff altitude
# (above home, in its own estimate): where the autopilot does not say so itself ...
TAKEOFF_HEIGHT_TOLERANCE_M = 0.3
# ... and where it does (it left its TAKEOFF mode for HOLD): PX4's NAV_MC_ALT_RAD
# default (0.8 m) and a margin for the estimate's drift in hover
TAKEOFF_HOLD_TOLERANCE_M = 1.0


class Sequencer:
    """Flies ``loop``'s vehicles through its mission; ``landing`` spaces them before they
    land."""

    ARM_RETRY_S = 1.0  # vehicle time between arm attempts while the vehicle is not ready

    def __init__(self, loop: FleetLoop, landing: SafeStop) -> None:
        self.loop = loop
        self.landing = landing
        self._refused_streams: dict[str, list[str]] = {}

    @property
    def own(self) -> list[int]:
        """The vehicles this sequence commands (indices into the loop's links)."""
        return [i for i in range(self.loop.n) if self.loop.commanded[i]]

    def reached(self, step: str) -> None:
        """The commanded vehicles have done ``step`` (one of ``ready``, ``armed``,
        ``airborne``, ``offboard``, ``goal``, ``landing``). A sequence of one fleet
        goes on; an agent's waits for its neighbours here."""

    def _check_identity(self) -> None:
        """Refuse, before any command, a vehicle whose HEARTBEAT names another autopilot
        than its mission flavour, and a fleet with a vehicle already armed or flying."""
        wrong = []
        mine = [self.loop.links[i] for i in self.own]
        for lk in mine:
            why = lk.wrong_autopilot()
            if why is not None:
                wrong.append(f"{lk.name} (system id {lk.sysid}): {why}")
        if wrong:
            raise TakeoverRefused("; ".join(wrong) + "; refusing to fly (no command was sent)")
        busy = [lk.name for lk in mine if lk.telemetry.armed or lk.telemetry.in_air]
        if busy:
            raise TakeoverRefused(f"{', '.join(busy)}: already armed or flying; refusing to "
                                  f"take over (no command was sent)")

    def _negotiate_streams(self) -> None:
        """Ask every vehicle for the telemetry the fleet reads (SET_MESSAGE_INTERVAL, and
        REQUEST_DATA_STREAM where that is refused). That each required message comes is
        part of readiness (an autopilot may hold some back until its estimator has an
        origin, as ArduPilot does LOCAL_POSITION_NED)."""
        pending = [(lk, lk.request_streams()) for lk in (self.loop.links[i] for i in self.own)]
        # one request at a time per link (an ACK names only the command), each done when
        # ACKed or after its last retry (MavlinkLink: 20 x 0.3 s): on a lossy link that
        # can take a while, and it always ends
        self.loop.wait("the telemetry requests to be answered",
                       lambda: all(pc.done for _, pcs in pending for pc in pcs), 60.0,
                       wall_floor_s=60.0)
        for lk, pcs in pending:
            refused = [pc for pc in pcs if not pc.ok]
            if refused:
                self._refused_streams[lk.name] = [pc.error or pc.description for pc in refused]
                lk.fall_back_streams(refused)

    def _not_ready(self, lk: VehicleLink) -> str | None:
        missing = lk.missing_streams()
        if missing:
            refused = self._refused_streams.get(lk.name)
            return (f"no {', '.join(missing)} has come"
                    + (f" ({'; '.join(refused)})" if refused else ""))
        return lk.readiness()

    def _wait_ready(self) -> None:
        """Wait until every vehicle streams what the fleet reads and reports it can arm,
        up to ``ready_timeout_s``; the error names what each vehicle still lacks."""
        links = [self.loop.links[i] for i in self.own]
        timeout = self.loop.mission.ready_timeout_s
        try:
            self.loop.wait("every vehicle ready to arm",
                           lambda: all(self._not_ready(lk) is None for lk in links), timeout)
        except FleetError as exc:
            why = [f"{lk.name}: {self._not_ready(lk)}" for lk in links
                   if self._not_ready(lk) is not None]
            raise FleetError(f"{exc}: " + "; ".join(why)) from None

    def _resolve_frame(self) -> None:
        """The common frame: each vehicle's local origin, from its spawn point or from
        its HOME_POSITION (asked for, and asked again if it was lost on the way)."""
        loop = self.loop
        n, links, tick = loop.n, loop.links, loop.tick
        if loop.mission.frame == "spawn":
            tick.origins_ned_m[:] = [v.spawn_ned_m for v in loop.mission.vehicles]
            return
        pend = {i: links[i].request_home() for i in range(n)}
        asked = {"at": loop.wall.monotonic_s()}

        def have_all() -> bool:
            missing = [i for i in range(n) if links[i].local_origin_ned_m() is None]
            if not missing:
                return True
            for i in missing:
                if pend[i].error:
                    raise CommandError(pend[i].error)
            # an ACKed request whose HOME_POSITION was lost on the way: ask again
            if loop.wall.monotonic_s() - asked["at"] >= max(loop.wall_timeout(1.0), 0.2):
                asked["at"] = loop.wall.monotonic_s()
                for i in missing:
                    if pend[i].done:
                        pend[i] = links[i].request_home()
            return False

        loop.wait("HOME_POSITION from every vehicle", have_all, 20.0)
        for i in range(n):
            origin = links[i].local_origin_ned_m()
            assert origin is not None
            tick.origins_ned_m[i] = origin

    def _arm_all(self) -> None:
        """Arm every vehicle. An arm refused as TEMPORARILY_REJECTED or FAILED (the
        vehicle is not ready after all) is sent again every second until
        ``ready_timeout_s``; DENIED or UNSUPPORTED, or the timeout, ends the run with the
        vehicle's own reason."""
        loop = self.loop
        links = loop.links
        t0 = loop.vehicle_time_s()
        own = self.own
        pending = {i: links[i].arm(True) for i in own}
        again_at: dict[int, float] = {}
        last_error: dict[int, str] = {}
        timeout = loop.mission.ready_timeout_s

        def armed() -> bool:
            t = loop.vehicle_time_s()
            for i, pc in list(pending.items()):
                if not pc.done:
                    continue
                if pc.error is not None:
                    if pc.result not in _RETRY_ARM_RESULTS or t - t0 > timeout:
                        raise CommandError(pc.error)
                    last_error[i] = pc.error
                    if i not in again_at:
                        again_at[i] = t + self.ARM_RETRY_S
                    if t >= again_at[i]:
                        del again_at[i]
                        pending[i] = links[i].arm(True)
            return all(pc.ok for pc in pending.values()) and all(
                links[i].telemetry.armed for i in own)

        try:
            loop.wait("every vehicle armed", armed, timeout + 5.0)
        except FleetError as exc:
            raise FleetError(f"{exc}: " + "; ".join(last_error.values())) from None

    def run(self) -> None:
        """The sequence, from the first HEARTBEAT to every vehicle landed and disarmed."""
        loop = self.loop
        m, links, n, tick = loop.mission, loop.links, loop.n, loop.tick
        own = self.own
        mine = [links[i] for i in own]
        loop.set_phase("connect")
        loop.wait("a HEARTBEAT from every vehicle",
                  lambda: all(links[i].telemetry.heartbeat_wall_s > -math.inf for i in own),
                  15.0, wall_floor_s=15.0,
                  behind=lambda: [i for i in own
                                  if links[i].telemetry.heartbeat_wall_s == -math.inf])
        self._check_identity()
        loop.set_phase("streams")
        self._negotiate_streams()
        loop.set_phase("health")
        self._wait_ready()
        self.reached("ready")
        self._resolve_frame()
        before = [(lk, lk.set_mode_before_arm()) for lk in mine]
        pcs = [(lk, pc) for lk, pc in before if pc is not None]
        if pcs:
            loop.set_phase("mode")
            loop.wait("the mode to arm in", lambda: all(pc.done for _, pc in pcs), 10.0)
            errors = [pc.error for _, pc in pcs if pc.error]
            if errors:
                raise CommandError("; ".join(errors))
        loop.set_phase("arm")
        self._arm_all()
        self.reached("armed")
        loop.set_phase("takeoff")
        alt = m.takeoff_alt_m
        loop.command_all("takeoff", lambda lk: lk.takeoff(alt))

        took_off = [False] * n

        def is_up(i: int) -> bool:
            lk = links[i]
            tel = lk.telemetry
            height = tel.home_local_ned_m[2] - tel.pos_local_ned_m[2]  # above home
            if not lk.takeoff_ends_in_hold:  # (ArduPilot) the height alone tells
                return tel.in_air and height >= alt - TAKEOFF_HEIGHT_TOLERANCE_M
            if tel.mode == Mode.TAKEOFF:
                took_off[i] = True
                return False
            if took_off[i] and tel.mode != Mode.HOLD:
                raise FleetError(f"{lk.name}: left its takeoff for mode {tel.mode_name} "
                                 f"({loop.describe(i)})")
            # the autopilot's own judgement that the altitude is reached, which an
            # estimate wandering a few decimetres keeps (PX4 SIH hovers 2.5-2.9 m
            # above home after a takeoff to 3 m); a stale HOLD from before the takeoff
            # is on the ground
            return (tel.mode == Mode.HOLD and tel.in_air
                    and height >= alt - min(TAKEOFF_HOLD_TOLERANCE_M, 0.5 * alt))

        # every vehicle is looked at each pass (a list, not a short-circuit), so that each
        # one's TAKEOFF is seen
        loop.wait(f"takeoff to {alt:.1f} m", lambda: all([is_up(i) for i in own]),
                  30.0 + 3.0 * alt, behind=lambda: [i for i in own if not is_up(i)])
        self.reached("airborne")
        loop.set_phase("prestream")
        loop.streaming = True
        loop.stream_mode = "zero"
        t0 = loop.vehicle_time_s()
        loop.wait("setpoint pre-stream", lambda: loop.vehicle_time_s() - t0 >= 1.0, 5.0)
        loop.set_phase("offboard")
        loop.command_all("offboard", lambda lk: lk.set_mode(Mode.OFFBOARD))
        loop.wait("every vehicle in offboard",
                  lambda: all(lk.telemetry.mode == Mode.OFFBOARD for lk in mine), 5.0,
                  behind=lambda: [i for i in own if links[i].telemetry.mode != Mode.OFFBOARD])
        self.reached("offboard")
        loop.set_phase("mission")
        loop.mission_t0 = loop.vehicle_time_s()
        loop.metrics.start(loop.mission_t0)
        start = tick.start_inputs(loop.mission_t0)
        assert tick.runner is not None
        error = tick.runner.reset(start.fleet, start.world)
        if error is not None:
            raise PlannerFault(f"planner fault: reset failed: {error}")
        loop.stream_mode = "plan"
        loop.wait("the goal", lambda: loop.metrics.goal_reached or tick.unreachable is not None,
                  m.time_limit_s)
        if tick.unreachable is not None and not loop.metrics.goal_reached:
            # the planner found no way: a defined end, not a wait for the time limit
            loop.result.fail(f"goal unreachable: {tick.unreachable}")
            loop.set_phase("unreachable", tick.unreachable)
        loop.result.mission_time_s = loop.vehicle_time_s() - loop.mission_t0
        loop.mission_end_t = loop.vehicle_time_s()
        self.reached("goal")
        self.landing.spread_before_landing()
        loop.set_phase("hold")
        loop.stream_mode = "zero"
        loop.command_all("hold", lambda lk: lk.set_mode(Mode.HOLD))
        loop.streaming = False
        loop.set_phase("land")
        loop.command_all("landing", lambda lk: lk.land())
        self.reached("landing")
        loop.wait("every vehicle landed and disarmed",
                  lambda: all(not lk.telemetry.armed for lk in mine), 60.0 + 3.0 * alt,
                  behind=lambda: [i for i in own if links[i].telemetry.armed])
        loop.set_phase("done")
