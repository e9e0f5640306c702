"""Mission sequencing with the in-process fake link: all or nothing, and nothing left armed."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from offboard.domain import FleetState, Setpoints, World
from offboard.fleet import Fleet
from offboard.link.base import Mode
from offboard.link.fake import FakeClock, FakeFaults, FakeLink
from offboard.mission import Mission, parse_mission

MISSION = """
[mission]
name = "fake"
takeoff_alt_m = 3.0
time_limit_s = 60.0
[[vehicles]]
name = "a"
spawn_ned_m = [0.0, -4.0, 0.0]
[[vehicles]]
name = "b"
spawn_ned_m = [0.0, 0.0, 0.0]
[[vehicles]]
name = "c"
spawn_ned_m = [0.0, 4.0, 0.0]
[formation]
shape = "line"
size_m = 3.0
[goal]
point_ned_m = [20.0, 0.0, -4.0]
radius_m = 0.5
hold_s = 1.0
[safety]
v_max_m_s = 3.0
"""


class SlotPlanner:
    """Reference planner for sequencing tests: fly straight to the goal slot."""

    name = "slot"

    def reset(self, fleet: FleetState, world: World) -> None:
        pass

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        slot = world.goal.final_slots_ned_m(world.formation_offsets_ned_m)
        v = 1.0 * (slot - fleet.pos_ned_m)
        n = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.where(n > world.v_max_m_s, v * world.v_max_m_s / np.maximum(n, 1e-9), v)
        return Setpoints(v, np.full(fleet.n, np.nan))


def mission() -> Mission:
    return parse_mission(tomllib.loads(MISSION), "fake.toml", MISSION)


def make_fleet(faults: dict[int, FakeFaults] | None = None, speed: float = 1.0,
               on_update=None) -> tuple[Fleet, list[FakeLink], FakeClock]:  # type: ignore[no-untyped-def]
    m = mission()
    clock = FakeClock()
    links = [FakeLink(v.name, v.sysid, v.spawn_ned_m, clock.now, speed=speed,
                      faults=(faults or {}).get(i)) for i, v in enumerate(m.vehicles)]
    fleet = Fleet(m, links, SlotPlanner(), speed=speed, clock=clock,
                  on_update=on_update)
    return fleet, links, clock


def assert_all_safe(links: list[FakeLink]) -> None:
    for lk in links:
        if lk.faults.link_lost_at_s == float("inf"):
            assert not lk.armed, f"{lk.name} left armed"
            assert lk.true_pos_ned_m[2] == pytest.approx(0.0, abs=1e-9), f"{lk.name} not on ground"


def test_mission_flies_end_to_end_and_everyone_lands() -> None:
    fleet, links, _ = make_fleet()
    result = fleet.run()
    assert result.success, result.reason
    for lk, off in zip(links, ([0.0, -3.0], [0.0, 0.0], [0.0, 3.0])):
        assert lk.true_pos_ned_m[0:2] == pytest.approx([20.0 + off[0], off[1]], abs=0.6)
    assert_all_safe(links)
    descs = [d for d, _ in links[0].commands]
    assert descs[:4] == ["stream telemetry", "request HOME_POSITION", "arm", "takeoff to 3.0 m"]
    assert "set mode offboard" in descs and descs[-1] == "land"
    assert links[0].velocity_setpoints > 20 * 1.0  # pre-streamed and streamed
    assert 0 < result.mission_time_s < 60
    assert result.min_separation_m > 2.0


def test_a_vehicle_that_refuses_to_arm_aborts_the_whole_fleet_safely() -> None:
    fleet, links, _ = make_fleet({1: FakeFaults(refuse_arm=True)})
    result = fleet.run()
    assert not result.success
    assert "b: arm refused: DENIED" in result.reason
    assert_all_safe(links)
    # the two that armed were disarmed on the ground; nobody took off
    for lk in (links[0], links[2]):
        descs = [d for d, _ in lk.commands]
        assert "arm" in descs and "disarm" in descs
        assert not any(d.startswith("takeoff") for d in descs)
    assert result.left_armed == []


def test_a_vehicle_that_refuses_offboard_makes_everyone_land() -> None:
    fleet, links, _ = make_fleet({2: FakeFaults(refuse_offboard=True)})
    result = fleet.run()
    assert not result.success and "c: set mode offboard refused" in result.reason
    assert_all_safe(links)


def test_a_vehicle_that_loses_its_link_is_reported_and_the_others_hold_and_land() -> None:
    fleet, links, _ = make_fleet({1: FakeFaults(link_lost_at_s=6.0)})
    result = fleet.run()
    assert not result.success
    assert result.lost_vehicles == ["b"]
    assert "b: link lost" in result.reason
    assert math.isnan(result.mission_time_s)  # lost mid-mission, before the goal
    assert_all_safe(links)
    for lk in (links[0], links[2]):
        descs = [d for d, t in lk.commands if t >= 6.0]
        assert descs[:2] == ["set mode hold", "land"]


def test_ctrl_c_lands_every_vehicle() -> None:
    box: dict[str, Fleet] = {}

    def on_update(snap) -> None:  # type: ignore[no-untyped-def]
        if snap.phase == "mission" and snap.t_s >= 2.0:
            box["fleet"].request_stop()  # what the SIGINT handler does

    fleet, links, _ = make_fleet(on_update=on_update)
    box["fleet"] = fleet
    result = fleet.run()
    assert not result.success and "stop requested" in result.reason
    assert_all_safe(links)
    assert all(any(d == "land" for d, _ in lk.commands) for lk in links)


def test_command_timeout_is_an_error_naming_the_vehicle() -> None:
    fleet, links, _ = make_fleet({0: FakeFaults(ignore_commands=True)})
    result = fleet.run()
    assert not result.success and "a: arm: no COMMAND_ACK" in result.reason
    assert_all_safe(links)


def test_a_takeoff_the_autopilot_ends_short_of_the_altitude_is_over() -> None:
    # PX4 leaves Takeoff for Hold within NAV_MC_ALT_RAD (0.8 m) of the altitude, and its
    # estimate then hovers a few decimetres low: its own judgement ends the takeoff
    fleet, links, _ = make_fleet({1: FakeFaults(takeoff_short_m=0.7)})
    result = fleet.run()
    assert result.success, result.reason
    assert_all_safe(links)


def test_a_vehicle_that_leaves_its_takeoff_for_another_mode_ends_the_run_at_once() -> None:
    fleet, links, clock = make_fleet({1: FakeFaults(takeoff_ends_in=Mode.LAND)})
    result = fleet.run()
    assert not result.success
    assert result.reason.startswith("b: left its takeoff for mode fake:land (armed"), result.reason
    assert_all_safe(links)
    took_off = next(t for d, t in links[1].commands if d.startswith("takeoff"))
    hold = next(t for d, t in links[0].commands if d == "set mode hold")
    assert hold - took_off < 6.0  # not the takeoff's 39 s timeout


def test_a_takeoff_timeout_names_each_vehicle_still_climbing_with_its_state() -> None:
    # b's takeoff never ends: it hovers in TAKEOFF at 0.5 m
    fleet, links, _ = make_fleet({1: FakeFaults(takeoff_short_m=2.5,
                                                takeoff_ends_in=Mode.TAKEOFF)})
    result = fleet.run()
    assert not result.success
    assert result.reason.startswith(
        "timed out after 39 s waiting for takeoff to 3.0 m: b armed, taking off, mode fake:takeoff"
    ), result.reason
    assert "0.50 m above home" in result.reason
    assert "a armed" not in result.reason and "c armed" not in result.reason  # only b
    assert_all_safe(links)


def test_a_vehicle_switched_out_of_offboard_is_left_to_whoever_switched_it() -> None:
    # b's pilot (or its autopilot's failsafe) takes it out of offboard mid-mission: the
    # service sends it nothing more, lands the others, and reports b as still armed
    fleet, links, _ = make_fleet({1: FakeFaults(switched_at_s=12.0)})
    result = fleet.run()
    assert not result.success
    assert result.reason.startswith("b: left offboard for mode fake:other (armed, in air"), \
        result.reason
    assert "still armed: b" in result.reason
    b = links[1]
    left_at = 12.0
    assert b.setpoints_when_left is not None and b.velocity_setpoints == b.setpoints_when_left
    assert [d for d, t in b.commands if t >= left_at] == []  # no Hold, no landing, no disarm
    assert b.armed and b.true_pos_ned_m[2] < -2.0  # still up, where its pilot holds it
    assert [a.name for a in result.left_armed] == ["b"]
    assert "left offboard, flown by its pilot or autopilot" in result.left_armed[0].detail
    assert_all_safe([links[0], links[2]])
    for lk in (links[0], links[2]):
        assert [d for d, t in lk.commands if t >= left_at][:2] == ["set mode hold", "land"]


def test_a_vehicle_switched_before_offboard_is_not_put_in_offboard() -> None:
    # between its takeoff's Hold and the switch to offboard, b's pilot takes it
    box: dict[str, FakeLink] = {}

    def on_update(snap) -> None:  # type: ignore[no-untyped-def]
        if snap.phase == "prestream":
            box["b"].faults.switched_at_s = 0.0

    fleet, links, _ = make_fleet(on_update=on_update)
    box["b"] = links[1]
    result = fleet.run()
    assert not result.success
    assert result.reason.startswith(
        "b: left its hold before offboard for mode fake:other (armed, in air"), result.reason
    b = links[1]
    assert "set mode offboard" not in [d for d, _ in b.commands]
    assert b.setpoints_when_left is not None and b.velocity_setpoints == b.setpoints_when_left
    assert [a.name for a in result.left_armed] == ["b"]
    assert_all_safe([links[0], links[2]])


def test_a_vehicle_that_disarms_mid_mission_ends_it_and_the_others_land() -> None:
    fleet, links, _ = make_fleet({1: FakeFaults(disarms_at_s=12.0)})
    result = fleet.run()
    assert not result.success
    assert result.reason.startswith("b: disarmed in the mission (disarmed,"), result.reason
    assert result.left_armed == []
    assert_all_safe([links[0], links[2]])
    assert [d for d, t in links[1].commands if t >= 12.0] == []
    for lk in (links[0], links[2]):
        assert [d for d, t in lk.commands if t >= 12.0][:2] == ["set mode hold", "land"]


def test_sequencing_runs_on_vehicle_time_at_any_speed() -> None:
    slow, _, c1 = make_fleet(speed=1.0)
    fast, _, c10 = make_fleet(speed=10.0)
    t1, t10 = c1.now(), c10.now()
    r1, r10 = slow.run(), fast.run()
    assert r1.success and r10.success
    assert r10.mission_time_s == pytest.approx(r1.mission_time_s, rel=0.05)
    assert (c10.now() - t10) < 0.2 * (c1.now() - t1)


class ConvergingPlanner(SlotPlanner):
    """A bad planner: everyone to the goal point itself, ignoring the formation."""

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        v = np.clip(world.goal.centre.final_ned_m - fleet.pos_ned_m, -2.0, 2.0)
        return Setpoints(v, np.full(fleet.n, np.nan))


def test_a_flight_that_breaks_a_safety_bound_is_a_failure_even_if_it_lands() -> None:
    # the safety filter off: with it, the planner that flies them together is held apart
    # (tests/unit/test_safety_filter.py)
    m = mission()
    m = dataclasses.replace(m, safety=dataclasses.replace(
        m.safety, filter=dataclasses.replace(m.safety.filter, enabled=False)))
    clock = FakeClock()
    links = [FakeLink(v.name, v.sysid, v.spawn_ned_m, clock.now) for v in m.vehicles]
    fleet = Fleet(m, links, ConvergingPlanner(), clock=clock)
    # the goal is never "reached" (the slots are not), so the time limit ends it; either
    # way the separation bound must be what the result reports
    result = fleet.run()
    assert not result.success
    assert result.min_separation_m < m.safety.min_separation_m
    assert_all_safe(links)


def test_setpoints_stream_at_the_planner_rate_in_vehicle_time() -> None:
    fleet, links, _ = make_fleet(speed=1.0)
    result = fleet.run()
    assert result.success
    ticks = len(result.tick_compute_s)
    assert ticks / result.mission_time_s == pytest.approx(fleet.mission.planner.rate_hz, rel=0.05)


# ----------------------------------------------------------------------------- regressions


def test_refusing_to_take_over_sends_nothing_to_any_vehicle() -> None:
    """A fleet in which one vehicle is already flying is refused before any command, and
    that vehicle is left as it was (and reported as still armed)."""
    fleet, links, _ = make_fleet({1: FakeFaults(armed_at_start=True)})
    result = fleet.run()
    assert not result.success
    assert "b: already armed or flying; refusing to take over" in result.reason
    assert all(lk.commands == [] for lk in links)  # no arm, no hold, no land, no disarm
    assert links[1].armed and links[1].true_pos_ned_m[2] < -2.0  # still flying, untouched
    assert [a.name for a in result.left_armed] == ["b"]
    assert "not touched" in result.left_armed[0].detail


def test_a_vehicle_lost_while_armed_is_in_the_armed_report_with_its_last_state() -> None:
    fleet, links, _ = make_fleet({1: FakeFaults(link_lost_at_s=6.0)})
    result = fleet.run()
    assert result.lost_vehicles == ["b"]
    report = {a.name: a for a in result.left_armed}
    assert set(report) == {"b"} and report["b"].lost
    assert "link lost; last known: armed, in air" in report["b"].detail
    assert "NED" in report["b"].detail  # with its last known position


def test_liveness_counts_any_frame_not_only_heartbeats() -> None:
    """Heartbeats stop (lost to the link) while telemetry keeps arriving: not a lost link."""
    fleet, links, _ = make_fleet({0: FakeFaults(no_heartbeat_after_s=4.0)})
    result = fleet.run()
    assert result.success, result.reason
    assert result.lost_vehicles == []


def test_a_vehicle_silent_for_the_link_timeout_is_declared_lost_within_it() -> None:
    seen: list[tuple[str, float]] = []

    def on_update(snap) -> None:  # type: ignore[no-untyped-def]
        seen.append((snap.phase, snap.t_s))

    fleet, links, clock = make_fleet({2: FakeFaults(link_lost_at_s=8.0)}, on_update=on_update)
    result = fleet.run()
    assert result.lost_vehicles == ["c"] and "c: link lost" in result.reason
    # the abort began within link_timeout_s (3 s) of the vehicle's last frame
    abort_t = next(t for p, t in seen if p == "abort")
    start = fleet.loop.mission_t0
    assert 8.0 < abort_t + start <= 8.0 + fleet.mission.link_timeout_s + 0.1


class DriftingPlanner(SlotPlanner):
    """Flies the slots, but sends vehicle a sideways at 2.9 m/s from 12 s to 13 s."""

    def __init__(self) -> None:
        self.t0: float | None = None

    def plan(self, t_s: float, fleet: FleetState, world: World) -> Setpoints:
        if self.t0 is None:
            self.t0 = t_s
        sp = super().plan(t_s, fleet, world)
        v = sp.vel_ned_m_s.copy()
        if 12.0 <= t_s - self.t0 < 13.0:
            v[0] = np.array([0.0, -2.9, 0.0])  # within v_max = 3 m/s: no guard fallback
        return Setpoints(v, sp.yaw_rad)


def test_the_formation_bound_is_enforced_from_mission_start() -> None:
    text = MISSION.replace("hold_s = 1.0", "hold_s = 10.0").replace(
        "[safety]", "[safety]\nmax_formation_error_m = 1.0\nsettle_s = 5.0")
    m = parse_mission(tomllib.loads(text), "fake.toml", text)
    clock = FakeClock()
    links = [FakeLink(v.name, v.sysid, v.spawn_ned_m, clock.now) for v in m.vehicles]
    result = Fleet(m, links, DriftingPlanner(), clock=clock).run()
    assert not result.success
    assert "formation bound violated" in result.reason, result.reason
    assert result.worst_formation_error_after_settling_m > 1.0
    assert result.settled_from_s == pytest.approx(5.0, abs=0.05)  # since mission start


def test_without_obstacles_the_settling_window_starts_settle_s_after_mission_start() -> None:
    text = MISSION.replace("[safety]", "[safety]\nsettle_s = 3.0")
    m = parse_mission(tomllib.loads(text), "fake.toml", text)
    clock = FakeClock()
    links = [FakeLink(v.name, v.sysid, v.spawn_ned_m, clock.now) for v in m.vehicles]
    result = Fleet(m, links, SlotPlanner(), clock=clock).run()
    assert result.success, result.reason
    assert result.settled_from_s == pytest.approx(3.0, abs=0.05)  # not before mission start
    assert 0.0 <= result.worst_formation_error_after_settling_m < 1.0


def test_a_vehicle_not_ready_yet_is_armed_once_it_is_ready_not_refused() -> None:
    """It refuses the arm (TEMPORARILY_REJECTED) for its first 8 s: the fleet waits for
    its readiness and arms it then."""
    fleet, links, _ = make_fleet({1: FakeFaults(ready_at_s=8.0)})
    result = fleet.run()
    assert result.success, result.reason
    arms = [t for d, t in links[1].commands if d == "arm"]
    assert arms and arms[0] >= 8.0


def test_a_vehicle_that_never_gets_ready_ends_the_run_with_its_reason_and_nothing_armed() -> None:
    fleet, links, _ = make_fleet({2: FakeFaults(ready_at_s=1e9,
                                                not_ready_reason="PreArm: Battery low")})
    fleet.mission = replace(fleet.mission, ready_timeout_s=20.0)
    result = fleet.run()
    assert not result.success
    assert "waiting for every vehicle ready to arm: c: pre-arm checks failing" in result.reason
    assert '"PreArm: Battery low"' in result.reason
    assert all(not any(d == "arm" for d, _ in lk.commands) for lk in links)
    assert result.left_armed == []


def test_a_heartbeat_from_another_autopilot_is_refused_before_any_command() -> None:
    fleet, links, _ = make_fleet({0: FakeFaults(autopilot_id=3)})
    result = fleet.run()
    assert not result.success
    assert ("a (system id 1): its HEARTBEAT says autopilot ArduPilot (3), the mission says "
            "px4 (12)") in result.reason
    assert all(lk.commands == [] for lk in links)


def test_the_landed_state_is_derived_where_no_extended_sys_state_comes() -> None:
    from offboard.link.base import LANDED_FROM_AUTOPILOT, LandedState, Telemetry
    from offboard.link.mavlink_link import _derive_landed, _set_local_position

    tel = Telemetry()
    _derive_landed(tel)
    assert tel.on_ground  # disarmed: on the ground
    tel.armed = True
    _set_local_position(tel, 0, 0.0, 0.0, -0.2, 0.0, 0.0, 0.0)
    assert tel.landed_state == LandedState.UNDEFINED and not tel.on_ground and not tel.in_air
    _set_local_position(tel, 10, 0.0, 0.0, -0.3, 0.0, 0.0, -0.8)
    assert tel.in_air  # climbing
    _set_local_position(tel, 20, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0)
    assert tel.in_air  # above home
    tel.landed_state, tel.landed_source = LandedState.ON_GROUND, LANDED_FROM_AUTOPILOT
    _set_local_position(tel, 30, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0)
    assert tel.on_ground  # the autopilot's own word wins once it comes


def test_the_live_view_says_when_the_landed_state_is_derived() -> None:
    snaps = []
    fleet, links, _ = make_fleet(on_update=snaps.append)
    links[0].telemetry.landed_source = "EXTENDED_SYS_STATE"  # LANDED_FROM_AUTOPILOT
    links[1].telemetry.landed_source = "derived (armed, height above home, vertical speed)"
    fleet.loop.update_view(force=True)
    states = {v.name: v.landed_state for v in snaps[-1].vehicles}
    assert states["b"].endswith("(derived)") and not states["a"].endswith("(derived)")


def test_a_vehicle_sliding_along_the_avoidance_edge_is_still_avoiding() -> None:
    """A vehicle held on the d_safe edge of an obstacle, a hair outside it (as NSB holds
    it there, the formation pulled out of shape), keeps the formation bound off until it
    is AVOIDANCE_HYSTERESIS_M farther out for settle_s; then the bound applies."""
    from offboard.domain import Goal, ObstacleEstimate, Route
    from offboard.fleet.metrics import AVOIDANCE_HYSTERESIS_M, FlightMetrics

    text = MISSION.replace("[safety]", "[safety]\nmax_formation_error_m = 1.0\nsettle_s = 2.0"
                           "\nd_safe_obstacle_m = 5.0")
    m = parse_mission(tomllib.loads(text), "fake.toml", text)
    offsets = m.offsets_array
    assert offsets is not None
    obstacle = ObstacleEstimate(1, "sphere", np.array([0.0, -10.0, -4.0]), 1.0)
    world = World((obstacle,), Goal(0.5, centre=Route(np.zeros((1, 3)))), offsets, 3.0, 5.0,
                  2.5)
    metrics = FlightMetrics(m)
    metrics.start(0.0)
    everyone = np.ones(3, dtype=bool)

    def tick(t: float, clearance_m: float) -> None:
        pos = np.array([-4.0, 0.0, -4.0]) + offsets  # vehicle a 2 m from its slot
        pos[0] = [0.0, -10.0 + 1.0 + clearance_m, -4.0]
        vel = np.zeros((3, 3))
        metrics.update(t, FleetState(t, ("a", "b", "c"), pos, vel, np.zeros(3), everyone),
                       world, everyone, everyone)

    tick(0.0, 4.9)  # inside d_safe
    for k in range(1, 401):  # 8 s at 50 Hz on the edge: 5.00-5.04 m, never inside
        tick(k * 0.02, 5.0 + 0.04 * (k % 2))
    assert metrics.formation_breach is None
    assert math.isnan(metrics.worst_formation_error_settled_m)
    out = 5.0 + AVOIDANCE_HYSTERESIS_M + 0.01
    for k in range(401, 601):  # out past the hysteresis: the bound applies settle_s later
        tick(k * 0.02, out)
    assert metrics.formation_breach is not None
    assert metrics.formation_breach.t_s == pytest.approx(8.02 + 2.0, abs=0.03)
    assert metrics.worst_formation_error_at_s == pytest.approx(metrics.formation_breach.t_s)


class _LandFailsOnce(FakeLink):
    """A link whose first LAND command raises (a socket error, a bug in a flavour)."""

    failed = False

    def land(self):  # type: ignore[no-untyped-def]
        if not self.failed:
            self.failed = True
            raise OSError(101, "Network is unreachable")
        return super().land()


class _Phases:
    """A recorder that keeps the phases and ignores the rest."""

    def __init__(self) -> None:
        self.phases: list[tuple[str, str]] = []

    def phase(self, t_ns: int, phase: str, detail: str = "") -> None:
        self.phases.append((phase, detail))

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return lambda *args, **kwargs: None


def test_a_landing_command_that_fails_in_the_safe_stop_is_reported_and_the_rest_land() -> None:
    m = mission()
    clock = FakeClock()
    links = [(_LandFailsOnce if v.name == "b" else FakeLink)(v.name, v.sysid, v.spawn_ned_m,
                                                             clock.now)
             for v in m.vehicles]
    box: dict[str, Fleet] = {}

    def on_update(snap) -> None:  # type: ignore[no-untyped-def]
        if snap.phase == "mission" and snap.t_s >= 2.0:
            box["fleet"].request_stop()

    rec = _Phases()
    fleet = box["fleet"] = Fleet(m, links, SlotPlanner(), clock=clock, on_update=on_update,
                                 recorder=rec)  # type: ignore[arg-type]
    result = fleet.run()
    why = "b: hold and land failed: OSError: [Errno 101] Network is unreachable"
    assert result.stop_errors == [why]
    assert ("abort", f"safe stop: {why}") in rec.phases
    assert rec.phases[-1][0] == "aborted"
    # a and c were landed all the same, and b at the safe stop's next try
    assert all(any(d == "land" for d, _ in lk.commands) for lk in links)
    assert_all_safe(links)
    assert result.left_armed == []
