"""The agents' network on Zenoh (offboard/agents/zenoh_bus.py), on loopback: messages
and liveliness between sessions in this process, and an agent process killed with
SIGKILL seen gone by its liveliness token."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from offboard.agents.bus import Delivery, LivelinessEvent
from offboard.agents.messages import Kind, State, decode, encode
from offboard.agents.network import AgentNetwork
from offboard.agents.zenoh_bus import ZenohBus, loopback_config
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]

CHILD = """
import signal, sys, time
from offboard.agents.zenoh_bus import ZenohBus, loopback_config
from offboard.agents.messages import State, encode
ports = [int(p) for p in sys.argv[2:]]
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
with ZenohBus("m", sys.argv[1], loopback_config(ports[0], ports)) as bus:
    print("up", flush=True)
    k = 0
    while True:
        k += 1
        bus.publish("state", encode(sys.argv[1], k, time.time_ns(),
                                    State((1.0, 2.0, -3.0), (0.0, 0.0, 0.0))))
        time.sleep(0.02)
"""


def _until(what: Callable[[], bool], timeout_s: float) -> float:
    """Seconds until ``what()`` holds; fails after ``timeout_s``."""
    t0 = time.monotonic()
    while not what():
        assert time.monotonic() - t0 < timeout_s, f"not within {timeout_s} s"
        time.sleep(0.005)
    return time.monotonic() - t0


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_two_sessions_exchange_messages_and_liveliness() -> None:
    ports = next_ports()
    pa, pb = ports.port(0), ports.port(1)
    with ZenohBus("m", "a", loopback_config(pa, [pa, pb])) as a:
        with ZenohBus("m", "b", loopback_config(pb, [pa, pb])) as b:
            got: list[Delivery] = []
            live: list[LivelinessEvent] = []
            _until(lambda: bool(live.extend(b.liveliness()) or live), 10.0)
            assert live == [LivelinessEvent("a", True)]
            data = encode("a", 1, time.time_ns(), State((1.0, 0.0, 0.0), (0.0, 0.0, 0.0)))

            def arrived() -> bool:
                a.publish("state", data)
                got.extend(b.receive())
                return bool(got)

            _until(arrived, 10.0)
            assert got[0] == Delivery("a", "state", data)
            assert a.receive() == []  # its own publications do not come back
        events: list[LivelinessEvent] = []
        _until(lambda: LivelinessEvent("b", False) in (events.extend(a.liveliness()) or events),
               5.0)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_a_killed_agent_is_seen_gone_at_once() -> None:
    ports = next_ports()
    pa, pc = ports.port(0), ports.port(1)
    child = subprocess.Popen([sys.executable, "-c", CHILD, "c", str(pc), str(pa)], cwd=REPO,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "up"
        with ZenohBus("m", "a", loopback_config(pa, [pa, pc])) as bus:
            net = AgentNetwork(bus, time.time_ns)

            def heard() -> bool:
                net.poll()
                return net.age_s("c", Kind.STATE) is not None and net.neighbours["c"].alive

            _until(heard, 10.0)
            r = net.neighbours["c"].latest[Kind.STATE]
            assert r.body == State((1.0, 2.0, -3.0), (0.0, 0.0, 0.0))
            assert decode(encode("c", r.header.seq, r.header.stamp_ns, r.body)).header == \
                r.header
            child.kill()
            child.wait(timeout=10)

            def gone() -> bool:
                net.poll()
                return not net.neighbours["c"].alive

            took = _until(gone, 5.0)
            assert took < 1.5, took  # the kernel closes a killed process's connections
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if child.stdout is not None:
            child.stdout.close()
