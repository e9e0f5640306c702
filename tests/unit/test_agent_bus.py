"""The in-memory network and the delay and loss model (offboard/agents/bus.py), and one
agent's view of it (offboard/agents/network.py), on a fake clock."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from offboard.agents.bus import FaultyBus, LinkModel, LivelinessEvent, MemoryNetwork
from offboard.agents.messages import Kind, Phase, State, encode
from offboard.agents.network import AgentNetwork

T0 = 1_767_225_600_000_000_000


class Clock:
    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> int:
        return self.t

    def advance(self, s: float) -> None:
        self.t += int(round(s * 1e9))


def _state(x: float) -> State:
    return State((x, 0.0, -5.0), (1.0, 0.0, 0.0))


def test_a_message_arrives_after_its_delay_and_not_before() -> None:
    clock = Clock()
    net = MemoryNetwork("m", clock, LinkModel(delay_s=0.3))
    a, b = AgentNetwork(net.join("a"), clock), AgentNetwork(net.join("b"), clock)
    a.send_state(_state(1.0))
    clock.advance(0.299)
    assert b.poll() == []
    clock.advance(0.001)
    (r,) = b.poll()
    assert r.header.vehicle == "a" and r.body == _state(1.0)
    assert b.age_s("a", Kind.STATE) == pytest.approx(0.3)
    assert a.poll() == []  # nobody hears itself


def test_loss_is_the_models_rate_and_repeats_for_a_seed() -> None:
    def run(seed: int) -> list[int]:
        clock = Clock()
        net = MemoryNetwork("m", clock, LinkModel(loss=0.3, seed=seed))
        a, b = net.join("a"), net.join("b")
        got = []
        for k in range(4000):
            a.publish("state", k.to_bytes(4, "little"))
            got += [int.from_bytes(d.data, "little") for d in b.receive()]
        return got

    got = run(11)
    # 4000 Bernoulli(0.7) deliveries: the mean 2800 within 4.5 standard deviations
    assert abs(len(got) - 2800) <= 4.5 * math.sqrt(4000 * 0.3 * 0.7)
    assert got == sorted(got)  # no delay: in order
    assert run(11) == got and run(12) != got


def test_jitter_reorders_and_the_older_message_is_dropped_not_used() -> None:
    clock = Clock()
    net = MemoryNetwork("m", clock, LinkModel(delay_s=0.05, jitter_s=0.2, seed=4))
    a, b = AgentNetwork(net.join("a"), clock), AgentNetwork(net.join("b"), clock)
    for k in range(200):
        a.send_state(_state(float(k)))
        clock.advance(0.01)
    clock.advance(1.0)
    kept = b.poll()
    seqs = [r.header.seq for r in kept]
    assert seqs == sorted(seqs) and len(seqs) < 200
    assert b.dropped["out of order"] == 200 - len(kept)
    assert b.neighbours["a"].latest[Kind.STATE].header.seq == 200


def test_liveliness_on_join_and_on_leaving() -> None:
    clock = Clock()
    net = MemoryNetwork("m", clock)
    a = net.join("a")
    b = net.join("b")
    assert a.liveliness() == [LivelinessEvent("b", True)]
    assert b.liveliness() == [LivelinessEvent("a", True)]
    nb = AgentNetwork(b, clock, expected=("a", "b", "c"))
    a.close()
    nb.poll()
    assert not nb.neighbours["a"].alive and not nb.neighbours["c"].seen_alive
    assert set(nb.neighbours) == {"a", "c"}
    with pytest.raises(ValueError, match="already on the network"):
        net.join("b")


def test_garbage_and_impostors_are_counted_and_dropped() -> None:
    clock = Clock()
    net = MemoryNetwork("m", clock)
    a, nb = net.join("a"), AgentNetwork(net.join("b"), clock)
    a.publish("state", b"\x00" * 30)
    a.publish("state", encode("c", 1, T0, _state(0.0)))  # c's state under a's key
    a.publish("phase", encode("a", 1, T0, _state(0.0)))  # a state under the phase key
    assert nb.poll() == []
    assert nb.dropped == {"malformed": 1, "wrong key": 2}
    assert "state message from a under a/phase" in (nb.last_error or "")


def test_a_faulty_bus_holds_back_and_drops_what_a_perfect_one_delivers() -> None:
    clock = Clock()
    net = MemoryNetwork("m", clock)
    a = net.join("a")
    b = FaultyBus(net.join("b"), LinkModel(delay_s=0.1, loss=0.5, seed=2), clock)
    nb = AgentNetwork(b, clock)
    for k in range(100):
        a.publish("phase", encode("a", k + 1, T0, Phase("ready")))
    assert nb.poll() == []  # taken from the network, held for 0.1 s
    clock.advance(0.1)
    kept = nb.poll()
    assert b.received == 100 and 30 <= b.lost <= 70  # 4 standard deviations of 50
    assert len(kept) == 100 - b.lost


def test_names_that_cannot_be_keys_are_refused() -> None:
    with pytest.raises(ValueError, match="cannot name a network key"):
        MemoryNetwork("seed 000", Clock())
    with pytest.raises(ValueError, match="cannot name a network key"):
        MemoryNetwork("m", Clock()).join("uav/1")
    with pytest.raises(ValueError, match="network loss"):
        LinkModel(loss=1.0)


def test_the_agents_log_holds_every_message_sent_and_taken_in(tmp_path: Path) -> None:
    """With a recorder, the agent's log holds each message it sent and each it took in
    (an unreadable one too), its exact bytes, and each liveliness change: read back with
    the plain mcap reader and decoded with the schema's own decoder."""
    from mcap.reader import make_reader

    from offboard.agents.messages import decode
    from offboard.recording.writer import FlightRecorder

    clock = Clock()
    net = MemoryNetwork("m", clock, LinkModel(delay_s=0.1))
    path = tmp_path / "b.mcap"
    rec = FlightRecorder(path, mission_text="", software_version="t", mission_name="m")
    rec.open()
    a = AgentNetwork(net.join("a"), clock)
    b = AgentNetwork(net.join("b"), clock, recorder=rec)
    a.send_state(_state(1.0))
    a.send_phase(Phase("ready", T0))
    a.bus.publish("state", b"not a message")
    b.send_state(_state(2.0))
    clock.advance(0.1)
    kept = b.poll()
    assert len(kept) == 2 and b.dropped == {"malformed": 1}
    a.close()
    clock.advance(0.1)
    b.poll()
    rec.close()

    got: list[tuple[str, str, int, bytes]] = []
    live: list[str] = []
    with open(path, "rb") as f:
        for _schema, ch, msg in make_reader(f).iter_messages():
            if ch.topic == "/agents/liveliness":
                live.append(msg.data.decode())
            elif ch.topic.startswith("/agents/"):
                assert ch.message_encoding == "offboard-agent"
                got.append((ch.topic, ch.metadata["direction"], msg.log_time, msg.data))
    rx = [(t, d) for t, direction, _lt, d in got if direction == "rx"]
    tx = [(t, d) for t, direction, _lt, d in got if direction == "tx"]
    assert [t for t, _d in tx] == ["/agents/b/state"]
    assert decode(tx[0][1]).body == _state(2.0)
    assert sorted(t for t, _d in rx) == ["/agents/a/phase", "/agents/a/state",
                                          "/agents/a/state"]
    assert {decode(d).body for t, d in rx if d != b"not a message"} == {
        _state(1.0), Phase("ready", T0)}
    assert b"not a message" in [d for _t, d in rx]
    assert all(lt == T0 + 100_000_000 for _t, direction, lt, _d in got if direction == "rx")
    assert ['"vehicle":"a"' in x for x in live] == [True, True]
    assert ['"alive":false' in x for x in live] == [False, True]


def test_a_recorder_that_fails_stops_the_recording_not_the_agent() -> None:
    class Broken:
        def agent_message(self, *args: object) -> None:
            raise RuntimeError("flight recorder failed: BrokenPipeError")

        def json(self, *args: object) -> None:
            raise AssertionError("not reached: the recording stopped")

    clock = Clock()
    net = MemoryNetwork("m", clock, LinkModel())
    a = AgentNetwork(net.join("a"), clock, recorder=Broken())
    b = AgentNetwork(net.join("b"), clock)
    a.send_state(_state(1.0))  # the recorder raises: the message still goes
    assert a.record_error == "RuntimeError: flight recorder failed: BrokenPipeError"
    assert a.recorder is None
    (r,) = b.poll()
    assert r.body == _state(1.0)
    b.send_state(_state(2.0))
    assert [x.body for x in a.poll()] == [_state(2.0)]
