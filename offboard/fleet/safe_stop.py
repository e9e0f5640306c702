"""How a flight ends: the vehicles spaced for landing, the safe stop, and the account.

:meth:`SafeStop.spread_before_landing` moves vehicles one above another apart before any
of them lands (at the mission's end and in a safe stop). :meth:`SafeStop.run` is the safe
stop: every airborne vehicle is put in Hold and landed, and every armed vehicle on the
ground disarmed, its commands re-issued until they are disarmed or the time is up; a
command that fails is said (:meth:`SafeStop.stop_failed`) and the other vehicles still
land. :meth:`SafeStop.report_armed` and :meth:`SafeStop.finish` then fill the result:
what was left armed, the metrics, the safety layer's figures, and the outcome.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.fleet.errors import FleetError, StopRequested
from offboard.fleet.loop import FleetLoop
from offboard.fleet.result import ArmedReport
from offboard.link.base import CommandError, LinkLost, Mode
from offboard.safety.layer import SafetyLayer
from offboard.safety.runner import PlannerFault

__all__ = ["SafeStop"]


class SafeStop:
    """Lands ``loop``'s vehicles, whatever ended the sequence, and accounts for them."""

    SPREAD_TIMEOUT_S = 20.0

    def __init__(self, loop: FleetLoop) -> None:
        self.loop = loop

    def spread_before_landing(self) -> bool:
        """Vehicles one above another (closer than the landing spacing horizontally) are
        moved apart, still in offboard, before any of them lands: a vehicle would come
        down on the one below. Up to :attr:`SPREAD_TIMEOUT_S` of vehicle time; then they
        land as they are, and the phase says so. Returns whether there was a spread phase."""
        loop = self.loop
        pos = loop.tick.positions(loop.vehicle_time_s())
        ok = np.all(np.isfinite(pos), axis=1)
        p = pos[ok, :2]
        d = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
        d[np.diag_indices(len(p))] = np.inf
        if not len(p) or d.min() >= SafetyLayer.LAND_SPACING_M:
            return False
        loop.set_phase("spread", f"vehicles within {SafetyLayer.LAND_SPACING_M} m of another "
                                 "horizontally move apart before landing")
        loop.tick.spaced = False
        loop.stream_mode = "spread"
        t0 = loop.vehicle_time_s()
        loop.wait("the vehicles spaced for landing",
                  lambda: loop.tick.spaced or loop.vehicle_time_s() - t0 >= self.SPREAD_TIMEOUT_S,
                  self.SPREAD_TIMEOUT_S + 5.0)
        if not loop.tick.spaced:
            loop.set_phase("spread", f"not spaced after {self.SPREAD_TIMEOUT_S:.0f} s: "
                                     "landing as they are")
        loop.stream_mode = "zero"
        return True

    def run(self) -> None:
        """Hold then land every airborne vehicle; disarm armed ones on the ground. A
        mission that ended with every vehicle still in offboard and heard (its time
        limit, a planner fault, Ctrl-C) first spaces the vehicles for landing."""
        loop = self.loop
        in_mission = not math.isnan(loop.mission_t0) and math.isnan(loop.mission_end_t)
        if in_mission:
            loop.mission_end_t = loop.vehicle_time_s()
        loop.set_phase("abort", loop.result.reason)
        if (in_mission and loop.streaming and not (loop.lost & loop.commanded).any()
                and not loop.released.any()):
            loop.stop_requested = False
            try:
                if self.spread_before_landing():
                    loop.set_phase("abort", loop.result.reason)
            except (FleetError, CommandError, LinkLost, StopRequested, PlannerFault) as exc:
                loop.set_phase("abort", f"spacing for landing stopped: {exc}")
        loop.streaming = False
        loop.stop_requested = False
        ok = [i for i in range(loop.n)
              if loop.commanded[i] and not loop.lost[i] and not loop.released[i]]
        for i in ok:
            lk = loop.links[i]
            try:
                # disarm only what says it is on the ground: an armed vehicle whose
                # landed state is unknown is landed first
                if lk.telemetry.in_air or (lk.telemetry.armed and not lk.telemetry.on_ground):
                    lk.set_mode(Mode.HOLD)
                    lk.land()
                elif lk.telemetry.armed:
                    lk.arm(False)
            except Exception as exc:  # said, recorded; the other vehicles still land
                self.stop_failed(lk.name, "hold and land" if lk.telemetry.in_air
                                 else "disarm", exc)
        wall = loop.wall
        deadline = wall.monotonic_s() + loop.wall_timeout(
            60.0 + 3.0 * loop.mission.takeoff_alt_m) + 10.0
        retry_at = wall.monotonic_s() + 2.0
        while wall.monotonic_s() < deadline:
            try:
                loop.spin(0.01)
            except LinkLost:
                ok = [i for i in ok if not loop.lost[i]]
            except StopRequested:
                pass
            if all(not loop.links[i].telemetry.armed for i in ok):
                break
            if wall.monotonic_s() >= retry_at:  # re-issue to anyone still armed
                retry_at = wall.monotonic_s() + 2.0
                for i in ok:
                    lk = loop.links[i]
                    try:
                        if lk.telemetry.armed and lk.telemetry.on_ground:
                            lk.arm(False)
                        elif lk.telemetry.armed and lk.telemetry.mode != Mode.LAND:
                            lk.land()
                    except Exception as exc:
                        self.stop_failed(lk.name, "land or disarm again", exc)
        loop.set_phase("aborted")

    def stop_failed(self, name: str, what: str, exc: Exception) -> None:
        """A safe stop's command that failed: in the result (the summary says it) and in
        the log's phases, with the vehicle and the cause."""
        why = f"{name}: {what} failed: {type(exc).__name__}: {exc}"
        self.loop.result.stop_errors.append(why)
        self.loop.set_phase("abort", f"safe stop: {why}")

    def report_armed(self, touched: bool) -> None:
        """Every vehicle still armed, or last known armed when its link was lost, goes in
        the result with why. ``touched``: whether the service sent the fleet anything."""
        loop = self.loop
        for i, lk in enumerate(loop.links):
            if not loop.commanded[i]:  # a neighbour: its own agent's account
                continue
            if loop.lost[i]:
                if "armed," in loop.last_state[i] and "disarmed" not in loop.last_state[i]:
                    loop.result.left_armed.append(ArmedReport(
                        lk.name, True, f"link lost; last known: {loop.last_state[i]}"))
            elif lk.telemetry.armed:
                why = "" if touched else "armed before the service connected; not touched: "
                if loop.released[i]:
                    why = "left offboard, flown by its pilot or autopilot; not touched since: "
                loop.result.left_armed.append(ArmedReport(lk.name, False,
                                                          why + loop.describe(i)))

    def finish(self) -> None:
        """The result's figures (metrics, guard, safety layer, compute times), a bound
        breached or a vehicle left armed as failures, and the outcome to the live view."""
        loop = self.loop
        r, m, g = loop.result, loop.metrics, loop.safety.guard.stats
        r.tick_compute_s = loop.tick.stats.latency_s
        r.plan_compute_s = loop.tick.stats.plan_s
        r.tick_stages_s = loop.tick.stats.stages_s
        if not math.isnan(loop.mission_t0):
            r.mission_phase_s = (loop.mission_end_t if not math.isnan(loop.mission_end_t)
                                 else loop.vehicle_time_s()) - loop.mission_t0
        r.min_separation_m = m.min_separation_m
        r.min_obstacle_clearance_m = m.min_obstacle_clearance_m
        r.worst_formation_error_after_settling_m = m.worst_formation_error_settled_m
        r.worst_formation_error_at_s = m.worst_formation_error_at_s
        r.settled_from_s = m.settled_from_s
        r.fallbacks = g.fallbacks
        r.first_fallback = g.first_fallback
        r.limited_ticks = g.limited_ticks
        r.safety = loop.safety.stats.summary()
        if r.success:
            breach = m.breach()
            if breach is not None:
                r.fail(breach)
        elif (breach := m.breach()) is not None and breach not in r.reason:
            r.reason = f"{r.reason}; {breach}"
        if r.left_armed:
            r.fail("still armed: " + ", ".join(a.name for a in r.left_armed))
        loop.update_view(force=True, outcome=("SUCCESS: " if r.success else "FAILED: ")
                         + r.reason)
