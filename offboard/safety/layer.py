"""The safety layer: the one stage of the tick between the planner and the links.

Whatever the planner (a built-in one or a plug-in), its answer goes through, in order:

1. the guard (:mod:`offboard.safety.guard`): the right shape, finite, within ``v_max``,
   in time (:mod:`offboard.safety.runner`), else the fallback (brake to zero); the
   step limit;
1b. liveness (:mod:`offboard.safety.liveness`): a vehicle that has stopped making
   progress flies a detour round the obstacles in place of the planner's command, and
   a goal that cannot be reached ends the mission;
2. the evasion (:mod:`offboard.safety.evasion`): against a moving obstacle that the
   command would meet within ``d_safe_obstacle_m``, the escape that keeps furthest away;
3. the filter (:mod:`offboard.safety.filter`): the smallest change that keeps every
   vehicle, obstacle, no-fly zone and the ground at a stopping distance, with the
   sidestep that keeps a held vehicle moving.

The fallback goes through 2 and 3 as well: braking to zero is not safe against an
obstacle that comes on. What each stage did is returned per vehicle, counted in
:class:`SafetyStats` and recorded with the tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.domain import FleetState, ObstacleEstimate, World
from offboard.safety.evasion import Evasion
from offboard.safety.filter import FilterResult, SafetyFilter
from offboard.safety.guard import GuardResult, SetpointGuard
from offboard.safety.liveness import Liveness
from offboard.safety.params import EvasionParams, FilterParams, LivenessParams
from offboard.safety.runner import PlanOutcome

__all__ = ["SafetyLayer", "SafetyResult", "SafetyStats"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SafetyResult:
    """What goes out this tick, with the guard's verdict and what the filter did."""

    vel_ned_m_s: Array  # (N, 3)
    yaw_rad: Array  # (N,)
    guard: GuardResult
    evading: NDArray[np.bool_]  # (N,)
    filter: FilterResult | None
    detouring: NDArray[np.bool_] | None = None  # (N,) flown on a detour (liveness)
    unreachable: str | None = None  # liveness: why the goal cannot be reached
    requested_ned_m_s: Array | None = None  # (N, 3) what reached the filter

    @property
    def fallback(self) -> bool:
        return self.guard.fallback

    def record(self) -> dict[str, Any]:
        """The tick's ``safety`` entry on ``/planner/tick``."""
        out: dict[str, Any] = {"evading": self.evading.tolist()}
        if self.detouring is not None:
            out["detouring"] = self.detouring.tolist()
        if self.unreachable:
            out["unreachable"] = self.unreachable
        f = self.filter
        if f is not None and self.requested_ned_m_s is not None:
            out["requested_ned_m_s"] = np.round(self.requested_ned_m_s, 4).tolist()
        if f is not None:
            out.update({"filter_changed": f.changed.tolist(),
                        "filter_change_m_s": [round(float(x), 4) for x in f.change_m_s],
                        "filter_soft": f.soft.tolist(), "sidestep": f.sidestep.tolist(),
                        "binding": list(f.binding), "rows": f.rows})
        return out


@dataclass
class SafetyStats:
    """Counts over the mission's ticks (vehicle-ticks of active vehicles)."""

    enabled: bool = True  # the filter ran
    ticks: int = 0
    vehicle_ticks: int = 0
    filter_vehicle_ticks: int = 0  # the filter changed the command
    soft_vehicle_ticks: int = 0
    sidestep_vehicle_ticks: int = 0
    evading_vehicle_ticks: int = 0
    detour_vehicle_ticks: int = 0
    detours: int = 0
    max_change_m_s: float = 0.0
    per_vehicle: list[int] = field(default_factory=list)  # filter ticks of each vehicle
    binding: dict[str, int] = field(default_factory=dict)  # what held, by kind

    @property
    def active_share(self) -> float:
        """Share of vehicle-ticks in which the filter changed the planner's command."""
        return self.filter_vehicle_ticks / self.vehicle_ticks if self.vehicle_ticks else 0.0

    def summary(self) -> dict[str, Any]:
        return {"enabled": self.enabled, "active_share": self.active_share, "filter_vehicle_ticks":
                self.filter_vehicle_ticks, "vehicle_ticks": self.vehicle_ticks,
                "soft_vehicle_ticks": self.soft_vehicle_ticks,
                "sidestep_vehicle_ticks": self.sidestep_vehicle_ticks,
                "evading_vehicle_ticks": self.evading_vehicle_ticks,
                "detour_vehicle_ticks": self.detour_vehicle_ticks, "detours": self.detours,
                "max_change_m_s": self.max_change_m_s, "per_vehicle": list(self.per_vehicle),
                "binding": dict(self.binding)}


def _evasion_obstacles(world: World, sigmas: float) -> tuple[ObstacleEstimate, ...]:
    """The obstacles the evasion scores escapes against: every obstacle (a track grown
    by ``sigmas`` of its position), and the no-fly zones as columns."""
    out = []
    for o in world.obstacles:
        if o.source == "track" and sigmas > 0.0:
            o = replace(o, radius_m=o.radius_m + sigmas * o.position_sigma_m)
        out.append(o)
    for z in world.no_fly_zones:
        c = z.center_ne_m
        out.append(ObstacleEstimate(z.zone_id, "cylinder", np.array([c[0], c[1], 0.0]),
                                    z.radius_m, np.zeros(3), z.height_m))
    return tuple(out)


class SafetyLayer:
    """Guard, evasion and filter for a fleet of ``names``."""

    def __init__(self, names: tuple[str, ...], v_max_m_s: float, max_step_m_s: float,
                 max_fallbacks: int, d_safe_obstacle_m: float, d_safe_vehicle_m: float,
                 filter_params: FilterParams | None = None,
                 evasion_params: EvasionParams | None = None,
                 liveness_params: LivenessParams | None = None) -> None:
        self.names = names
        self.n = len(names)
        self.v_max_m_s = float(v_max_m_s)
        self.d_safe_obstacle_m = float(d_safe_obstacle_m)
        self.d_safe_vehicle_m = float(d_safe_vehicle_m)
        self.guard = SetpointGuard(names, v_max_m_s, max_step_m_s, max_fallbacks)
        self.filter_params = filter_params if filter_params is not None else FilterParams()
        self.evasion_params = evasion_params if evasion_params is not None else EvasionParams()
        self.filter = (SafetyFilter(names, self.filter_params, v_max_m_s, d_safe_vehicle_m)
                       if self.filter_params.enabled else None)
        self.evasion = Evasion(self.evasion_params) if self.evasion_params.evade else None
        self.liveness_params = (liveness_params if liveness_params is not None
                                else LivenessParams())
        self.liveness = Liveness(names, self.liveness_params, v_max_m_s,
                                 self.filter_params.obstacle_margin_m
                                 if self.filter_params.enabled else 0.0)
        self.stats = SafetyStats(enabled=self.filter is not None, per_vehicle=[0] * self.n)

    @classmethod
    def for_mission(cls, mission: Any, filter_enabled: bool | None = None) -> SafetyLayer:
        """The layer of a :class:`~offboard.mission.Mission`; ``filter_enabled`` overrides
        the mission's ``[safety.filter] enabled`` (``--no-safety-filter``)."""
        s = mission.safety
        fp: FilterParams = s.filter
        if filter_enabled is not None and filter_enabled != fp.enabled:
            fp = replace(fp, enabled=filter_enabled)
        return cls(tuple(v.name for v in mission.vehicles), s.v_max_m_s,
                   s.max_setpoint_step_m_s, s.max_fallbacks, s.d_safe_obstacle_m,
                   s.d_safe_vehicle_m, fp, s.evasion, s.liveness)

    def reset(self) -> None:
        if self.filter is not None:
            self.filter.reset()
        if self.evasion is not None:
            self.evasion.reset()

    def sent(self, vel_ned_m_s: Array) -> None:
        """Tell the layer what went out without it (the zero pre-stream, hold)."""
        self.guard.sent(vel_ned_m_s)

    #: horizontal distance two vehicles keep before they land: one never comes down on
    #: another (two airframes and the landing's drift)
    LAND_SPACING_M = 1.5
    SPREAD_SPEED_M_S = 1.0

    def spread_command(self, fleet: FleetState, world: World) -> tuple[Array, bool]:
        """Before landing: level velocities (N, 3) that move vehicles closer than
        :attr:`LAND_SPACING_M` horizontally apart, at :attr:`SPREAD_SPEED_M_S` each (all
        of it where the other is not commanded), through the filter; and whether every
        pair is spaced already (then the command is zero)."""
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        act = np.asarray(fleet.active, dtype=bool)
        ok = np.all(np.isfinite(pos), axis=1)
        push = np.zeros((self.n, 3))
        spaced = True
        for i in range(self.n):
            for j in range(i + 1, self.n):
                if not (ok[i] and ok[j]):
                    continue
                d = pos[i, :2] - pos[j, :2]
                dist = float(np.hypot(d[0], d[1]))
                if dist >= self.LAND_SPACING_M:
                    continue
                spaced = False
                u = d / dist if dist > 1e-6 else np.array([1.0, 0.0])  # apart, by index
                share = 0.5 if act[i] and act[j] else 1.0
                push[i, :2] += share * self.SPREAD_SPEED_M_S * u
                push[j, :2] -= share * self.SPREAD_SPEED_M_S * u
        if spaced:
            return np.zeros((self.n, 3)), True
        speed = np.linalg.norm(push, axis=1)
        push *= np.minimum(1.0, self.SPREAD_SPEED_M_S / np.maximum(speed, 1e-12))[:, None]
        push = np.where(act[:, None], push, 0.0)
        if self.filter is not None:
            push = self.filter.apply(push, fleet, world).vel_ned_m_s
        push = np.where(act[:, None], push, 0.0)
        self.guard.sent(push)
        return push, False

    def check(self, t_s: float, outcome: PlanOutcome, fleet: FleetState,
              world: World) -> SafetyResult:
        """What goes out at ``t_s``. Raises :class:`~offboard.safety.runner.PlannerFault`
        after too many guard fallbacks in a row."""
        verdict = self.guard.check(t_s, outcome, fleet)
        vel = np.asarray(verdict.vel_ned_m_s, dtype=float)
        act = np.asarray(fleet.active, dtype=bool)
        pos = np.asarray(fleet.pos_ned_m, dtype=float)
        live = self.liveness.apply(t_s, vel, fleet, world)
        vel = live.vel_ned_m_s
        evading = np.zeros(self.n, dtype=bool)
        if self.evasion is not None and world.obstacles:
            before = vel
            vel, _ = self.evasion.apply(
                vel, pos, np.asarray(fleet.vel_ned_m_s, dtype=float), act,
                _evasion_obstacles(world, self.evasion_params.track_margin_sigma),
                self.d_safe_obstacle_m, self.v_max_m_s, d_safe_vehicle_m=self.d_safe_vehicle_m)
            evading = np.any(vel != before, axis=1) & act
        result: FilterResult | None = None
        requested = vel
        if self.filter is not None:
            result = self.filter.apply(vel, fleet, world)
            vel = result.vel_ned_m_s
        vel = np.where(act[:, None], vel, 0.0)
        self.guard.sent(vel)  # the step limit is judged against what went out
        self._count(act, evading, result)
        self.stats.detour_vehicle_ticks += int(live.detouring.sum())
        self.stats.detours = self.liveness.detours
        # a vehicle on a detour faces its way where its planner faces somewhere (a forward
        # sensor looks where it goes), else keeps its heading
        yaw = np.array(verdict.yaw_rad, dtype=float, copy=True)
        if live.detouring.any():
            faced = live.detouring & np.isfinite(yaw) & (np.hypot(vel[:, 0], vel[:, 1]) > 0.5)
            yaw = np.where(live.detouring, np.nan, yaw)
            yaw[faced] = np.arctan2(vel[faced, 1], vel[faced, 0])
        return SafetyResult(vel, yaw, verdict, evading, result, live.detouring,
                            live.unreachable, requested)

    def _count(self, act: NDArray[np.bool_], evading: NDArray[np.bool_],
               result: FilterResult | None) -> None:
        st = self.stats
        st.ticks += 1
        st.vehicle_ticks += int(act.sum())
        st.evading_vehicle_ticks += int(evading.sum())
        if result is None:
            return
        changed = result.changed & act
        st.filter_vehicle_ticks += int(changed.sum())
        st.soft_vehicle_ticks += int(result.soft.sum())
        st.sidestep_vehicle_ticks += int(result.sidestep.sum())
        if changed.any():
            st.max_change_m_s = max(st.max_change_m_s,
                                    float(np.max(np.where(changed, result.change_m_s, 0.0))))
            for i in np.flatnonzero(changed):
                st.per_vehicle[i] += 1
                kind = result.binding[i].split(" ")[0] or "speed"
                st.binding[kind] = st.binding.get(kind, 0) + 1
