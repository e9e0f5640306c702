"""The agent's parts that need no simulator: taking turns, a neighbour as a link, the clock."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from offboard.agents.bus import MemoryNetwork
from offboard.agents.messages import Phase, State
from offboard.agents.network import AgentNetwork
from offboard.agents.peer import (
    LOST_BRAKING_M_S2,
    LOST_COAST_S,
    PeerHub,
    PeerLink,
    vehicle_now_ms,
)
from offboard.clock import SystemClock
from offboard.fleet.clock import FleetClock
from offboard.harness.agents import Turns
from offboard.link.base import LandedState, Mode, Telemetry


class Own:
    """The agent's own vehicle's link, as far as a PeerHub reads it."""

    def __init__(self) -> None:
        self.telemetry = Telemetry()
        self.telemetry.time_boot_ms = 50_000


def test_turns_run_one_at_a_time_in_order_and_step_after_each_round() -> None:
    log: list[str] = []
    turns = Turns(lambda: log.append("step"))

    def body(key: int, rounds: int):  # type: ignore[no-untyped-def]
        def run() -> None:
            for r in range(rounds):
                log.append(f"{key}.{r}")
                turns.wait(key)
        return run

    for k in range(3):
        turns.add(k)
    turns.run({0: body(0, 2), 1: body(1, 3), 2: body(2, 2)}, timeout_s=10.0)
    assert turns.errors == {}
    # agent 0 and 2 leave after two rounds; 1 goes on alone, the simulation stepping
    # after each of its turns
    assert log == ["0.0", "1.0", "2.0", "step", "0.1", "1.1", "2.1", "step",
                   "1.2", "step"]


def test_a_killed_turn_ends_at_its_next_wait_and_the_others_go_on() -> None:
    log: list[str] = []
    turns = Turns(lambda: log.append("step"))

    def victim() -> None:
        for r in range(10):
            log.append(f"v{r}")
            turns.wait(0)

    def killer() -> None:
        for r in range(3):
            log.append(f"k{r}")
            if r == 0:
                turns.kill(0)
            turns.wait(1)

    turns.add(0)
    turns.add(1)
    turns.run({0: victim, 1: killer}, timeout_s=10.0)
    assert turns.errors == {}
    assert log == ["v0", "k0", "step", "k1", "step", "k2", "step"]


def test_an_error_in_a_turn_is_handed_back() -> None:
    turns = Turns(lambda: None)

    def bad() -> None:
        raise ValueError("boom")

    turns.add(0)
    turns.run({0: bad}, timeout_s=5.0)
    assert isinstance(turns.errors[0], ValueError)


def _hub(now: list[int]) -> tuple[PeerHub, PeerLink, AgentNetwork, MemoryNetwork, Own]:
    net = MemoryNetwork("m", lambda: now[0])
    mine = AgentNetwork(net.join("a"), lambda: now[0], expected=("a", "b"))
    own = Own()
    hub = PeerHub(mine, own)  # type: ignore[arg-type]
    peer = PeerLink("b", 2, "px4", hub, origin_ned_m=(1.0, 2.0, 0.0))
    return hub, peer, mine, net, own


def test_a_neighbours_state_is_its_telemetry_stamped_by_its_age() -> None:
    now = [10_000_000_000]
    hub, peer, _mine, net, own = _hub(now)
    theirs = AgentNetwork(net.join("b"), lambda: now[0])
    theirs.send_state(State((5.0, 6.0, -3.0), (1.0, 0.0, 0.0), 0.5, armed=True, in_air=True,
                            offboard=True))
    theirs.send_phase(Phase("mission", 123))
    now[0] += 200_000_000  # read 0.2 s after the stamp
    hub.pump(1.0)
    tel = peer.telemetry
    np.testing.assert_allclose(tel.pos_local_ned_m, [4.0, 4.0, -3.0])  # less its origin
    np.testing.assert_allclose(tel.vel_ned_m_s, [1.0, 0.0, 0.0])
    assert tel.armed and tel.mode == Mode.OFFBOARD and tel.landed_state == LandedState.IN_AIR
    assert tel.time_boot_ms == own.telemetry.time_boot_ms
    assert tel.local_time_boot_ms == own.telemetry.time_boot_ms - 200
    assert tel.last_rx_wall_s == 1.0
    assert (peer.phase, peer.t_start_ns) == ("mission", 123)
    # commands are the neighbour's own agent's: done at once, nothing sent
    assert peer.arm(True).ok and peer.land().ok and peer.request_home().ok
    np.testing.assert_allclose(peer.local_origin_ned_m(), [1.0, 2.0, 0.0])


def test_a_state_is_put_on_the_own_clock_from_now_not_from_the_last_frame() -> None:
    """The own vehicle's last frame came 20 ms (wall) before the pump, at --speed 2: its
    time now is that frame's stamp + 40 ms, and a state heard 0.2 s (network) after its
    stamp is 400 ms (vehicle) older than that; at most 0.1 s of vehicle time is added
    for a frame that came long ago."""
    now = [10_000_000_000]
    net = MemoryNetwork("m", lambda: now[0])
    mine = AgentNetwork(net.join("a"), lambda: now[0], expected=("a", "b"))
    own = Own()
    own.telemetry.last_rx_wall_s = 0.98
    hub = PeerHub(mine, own, speed=2.0)  # type: ignore[arg-type]
    peer = PeerLink("b", 2, "px4", hub)
    theirs = AgentNetwork(net.join("b"), lambda: now[0])
    theirs.send_state(State((5.0, 6.0, -3.0), (1.0, 0.0, 0.0), armed=True, in_air=True,
                            offboard=True))
    now[0] += 200_000_000
    hub.pump(1.0)
    assert peer.heard_ms == pytest.approx(50_000 + 40 - 400)
    assert peer.telemetry.local_time_boot_ms == 50_000 + 40 - 400
    np.testing.assert_allclose(peer.heard_pos_ned_m, [5.0, 6.0, -3.0])  # as it came
    assert vehicle_now_ms(own.telemetry, 3.0, 2.0) == pytest.approx(50_000 + 100)


def test_a_gone_neighbour_flies_its_last_plan_coasting_then_braking() -> None:
    now = [10_000_000_000]
    hub, peer, _mine, net, own = _hub(now)
    theirs_bus = net.join("b")
    theirs = AgentNetwork(theirs_bus, lambda: now[0])
    hub.pump(0.5)  # its token is seen
    theirs.send_state(State((1.0, 2.0, -5.0), (4.0, 0.0, 0.0), armed=True, in_air=True,
                            offboard=True))
    hub.pump(1.0)
    assert peer.gone is None
    theirs_bus.close()  # its agent is gone: its token with it
    now[0] += 500_000_000
    hub.pump(1.5)
    assert peer.gone is not None and "liveliness" in peer.gone
    # 0.5 s after its last state: still coasting at 4 m/s
    np.testing.assert_allclose(peer.telemetry.pos_local_ned_m, [2.0, 0.0, -5.0])
    assert peer.telemetry.local_time_boot_ms == own.telemetry.time_boot_ms
    # long after: stopped LOST_COAST_S * v + v^2 / 2a on, and there it stays
    now[0] += 20_000_000_000
    hub.pump(21.5)
    stop = 4.0 * LOST_COAST_S + 4.0 ** 2 / (2.0 * LOST_BRAKING_M_S2)
    np.testing.assert_allclose(peer.telemetry.pos_local_ned_m, [stop, 0.0, -5.0], atol=1e-9)
    np.testing.assert_allclose(peer.telemetry.vel_ned_m_s, 0.0, atol=1e-12)
    # a new state from it changes nothing now
    hub.pump(22.0)
    np.testing.assert_allclose(peer.telemetry.pos_local_ned_m, [stop, 0.0, -5.0], atol=1e-9)


def test_a_neighbour_that_landed_and_left_is_not_lost() -> None:
    now = [10_000_000_000]
    hub, peer, _mine, net, _own = _hub(now)
    bus = net.join("b")
    theirs = AgentNetwork(bus, lambda: now[0])
    hub.pump(0.5)
    theirs.send_phase(Phase("landed"))
    hub.pump(1.0)
    bus.close()
    hub.pump(1.5)
    assert peer.gone is None


def test_a_link_on_another_links_clock_counts_nothing_of_its_own() -> None:
    own, peer = Own(), Own()
    own.telemetry.time_boot_ms = 1_000
    peer.telemetry.time_boot_ms = 0
    clock = FleetClock(SystemClock(), [own, peer], clock_of=[0, 0])  # type: ignore[list-item]
    clock.observe()
    own.telemetry.time_boot_ms = 3_000
    peer.telemetry.time_boot_ms = 3_000
    clock.observe()
    assert clock.vehicle_s() == pytest.approx(3.0)
    # a stamp of the peer's is on the own vehicle's clock
    assert clock.one_to_fleet_s(1, 2_500) == pytest.approx(2.5)
    assert math.isclose(float(clock.to_fleet_s(np.array([3_000.0, 2_800.0]))[1]), 2.8)
    with pytest.raises(ValueError, match="clock_of"):
        FleetClock(SystemClock(), [own, peer], clock_of=[1, 0])  # type: ignore[list-item]


def test_a_stop_request_reaches_every_agent() -> None:
    """fly --agents: a signal's stop goes to every agent's fleet (lockstep), and to every
    agent process as SIGTERM (--sitl), including those attached after it came."""
    import signal
    import subprocess
    import sys

    from offboard.commands.fly import _Stopper
    from offboard.harness.agent_procs import AgentProcess
    from offboard.harness.agents import _StopAll

    class Fleet:
        stopped = 0

        def request_stop(self) -> None:
            self.stopped += 1

    stopper = _Stopper()
    a, b, c = Fleet(), Fleet(), Fleet()
    stopper.attach(a)
    stopper.attach(b)
    stopper()
    stopper.attach(c)
    assert (a.stopped, b.stopped, c.stopped) == (1, 1, 1)
    procs = [AgentProcess(f"uav{i}", subprocess.Popen([sys.executable, "-c",
                                                       "import time; time.sleep(30)"]),
                          Path("x.mcap")) for i in range(2)]
    try:
        _StopAll(procs).request_stop()
        for p in procs:
            assert p.proc.wait(timeout=10) == -signal.SIGTERM
    finally:
        for p in procs:
            if p.proc.poll() is None:
                p.proc.kill()
                p.proc.wait(timeout=10)


def test_the_flights_first_fallback_names_its_agent_through_the_agents_json() -> None:
    # an agent process hands its result on as one JSON line (offboard agent --json), and
    # the flight's summary gives its guard's first fallback, named, as the service's does
    import json

    from offboard.commands.agent import _result_json
    from offboard.fleet.result import FlightResult
    from offboard.harness.agent_procs import AgentProcess
    from offboard.harness.agents import _from_json, combine_results

    quiet = FlightResult(True, "ok")
    slow = FlightResult(True, "ok")
    slow.fallbacks, slow.first_fallback = 3, "planner overran its 25 ms budget"
    back = {}
    for name, r in (("uav1", quiet), ("uav2", slow)):
        line = json.dumps(_result_json(r, Path(f"{name}.mcap"), {}))
        back[name] = _from_json(json.loads(line), AgentProcess(name, None, Path()))  # type: ignore[arg-type]
    flight = combine_results(back)
    assert flight.fallbacks == 3
    assert flight.first_fallback == "uav2: planner overran its 25 ms budget"
    assert combine_results({"uav1": quiet}).first_fallback == ""
