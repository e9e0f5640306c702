"""One agent's view of the network: what it sends, stamped and numbered, and the latest
of what each neighbour sent, with its age.

:class:`AgentNetwork` wraps a :class:`~offboard.agents.bus.Bus`. Sending stamps each
message with the agent's clock (nanoseconds since the Unix epoch: in lockstep the
simulation's, on a companion computer the system's, which must be synchronised, as
PX4 and ArduPilot's own clocks are by GPS) and numbers it per topic. Receiving keeps,
per neighbour and topic, the newest message by sequence number: a late one that arrives
after a newer one is counted and dropped, never used. A message that cannot be read, or
whose sender differs from its key's, is counted with its cause and dropped.

With a ``recorder`` (the agent's flight log), every message sent and every one taken
in, readable or not, is recorded with its exact bytes, and each change of a neighbour's
liveliness token, so that the log holds everything the agent heard (a key whose sender
or topic holds a '/', which no log channel can name, is counted in ``unrecorded``). A
recorder that fails stops the recording and not the agent (``record_error``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from offboard.agents.bus import Bus
from offboard.agents.messages import (
    AutopilotLost,
    Body,
    Header,
    Kind,
    MessageError,
    Phase,
    State,
    Trajectory,
    decode,
    encode,
)

__all__ = ["Received", "Neighbour", "AgentNetwork", "NetworkRecorder", "TOPIC_OF",
           "TOPIC_LIVELINESS"]

#: the log's topic of the neighbours' liveliness changes (JSON: vehicle, alive)
TOPIC_LIVELINESS = "/agents/liveliness"


class NetworkRecorder(Protocol):
    """Where an agent's network traffic is recorded (its flight log's recorder)."""

    def agent_message(self, sender: str, topic: str, direction: str, data: bytes,
                      t_ns: int) -> None: ...
    def json(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None: ...


TOPIC_OF = {Kind.STATE: "state", Kind.PREDICTION: "prediction", Kind.PLAN: "plan",
            Kind.PHASE: "phase", Kind.AUTOPILOT_LOST: "lost"}


@dataclass(frozen=True)
class Received:
    header: Header
    body: Body
    received_ns: int


@dataclass
class Neighbour:
    """What is known of one other agent."""

    name: str
    alive: bool = False  # its liveliness token is present
    seen_alive: bool = False  # it has been present at some time
    latest: dict[Kind, Received] = field(default_factory=dict)
    lost_autopilot: str | None = None  # its announced reason, once it has lost its own

    def get(self, kind: Kind) -> Received | None:
        return self.latest.get(kind)


class AgentNetwork:
    """An agent's sending and receiving (see the module's text)."""

    def __init__(self, bus: Bus, now_ns: Callable[[], int],
                 expected: tuple[str, ...] = (), recorder: NetworkRecorder | None = None
                 ) -> None:
        self.bus = bus
        self.recorder = recorder
        self.vehicle = bus.vehicle
        self.now_ns = now_ns
        self._seq: Counter[Kind] = Counter()
        self.neighbours: dict[str, Neighbour] = {n: Neighbour(n) for n in expected
                                                 if n != bus.vehicle}
        self.sent: Counter[str] = Counter()  # messages per topic
        self.sent_bytes = 0
        self.received: Counter[str] = Counter()
        self.received_bytes = 0
        self.dropped: Counter[str] = Counter()  # by cause
        self.last_error: str | None = None
        self.record_error: str | None = None  # why the recording stopped, if it did
        self.unrecorded = 0  # messages taken in under a key no log channel can name

    # ------------------------------------------------------------------ sending
    def _send(self, body: Body, stamp_ns: int | None, plan: bool = False) -> int:
        kind = (Kind.PLAN if plan else Kind.PREDICTION) if isinstance(body, Trajectory) \
            else {State: Kind.STATE, Phase: Kind.PHASE,
                  AutopilotLost: Kind.AUTOPILOT_LOST}[type(body)]
        self._seq[kind] += 1
        seq = self._seq[kind]
        data = encode(self.vehicle, seq, self.now_ns() if stamp_ns is None else stamp_ns,
                      body, plan=plan)
        topic = TOPIC_OF[kind]
        self.bus.publish(topic, data)
        self._record("agent_message", self.vehicle, topic, "tx", data, self.now_ns())
        self.sent[topic] += 1
        self.sent_bytes += len(data)
        return seq

    def send_state(self, state: State, stamp_ns: int | None = None) -> int:
        return self._send(state, stamp_ns)

    def send_prediction(self, traj: Trajectory, stamp_ns: int | None = None) -> int:
        return self._send(traj, stamp_ns)

    def send_plan(self, traj: Trajectory, stamp_ns: int | None = None) -> int:
        return self._send(traj, stamp_ns, plan=True)

    def send_phase(self, phase: Phase, stamp_ns: int | None = None) -> int:
        return self._send(phase, stamp_ns)

    def send_autopilot_lost(self, reason: str) -> int:
        return self._send(AutopilotLost(reason), None)

    def _record(self, method: str, *args: Any) -> None:
        """Hand one record to the recorder. A recorder that fails (its process gone, its
        disk full) stops the recording, not the agent: the flight goes on, and
        ``record_error`` says why the log ends early."""
        if self.recorder is None:
            return
        try:
            getattr(self.recorder, method)(*args)
        except Exception as exc:  # noqa: BLE001 - any failure of the recorder alike
            self.record_error = f"{type(exc).__name__}: {exc}"
            self.recorder = None

    # ------------------------------------------------------------------ receiving
    def _neighbour(self, name: str) -> Neighbour:
        n = self.neighbours.get(name)
        if n is None:
            n = self.neighbours[name] = Neighbour(name)
        return n

    def poll(self) -> list[Received]:
        """Take in what has arrived; the messages kept (newest of their kind)."""
        now = self.now_ns()
        for ev in self.bus.liveliness():
            if ev.vehicle == self.vehicle:
                continue
            n = self._neighbour(ev.vehicle)
            n.alive = ev.alive
            n.seen_alive = n.seen_alive or ev.alive
            self._record("json", TOPIC_LIVELINESS, now,
                         {"vehicle": ev.vehicle, "alive": bool(ev.alive)})
        kept = []
        for d in self.bus.receive():
            self.received[d.topic] += 1
            self.received_bytes += len(d.data)
            if d.vehicle and "/" not in d.vehicle and d.topic and "/" not in d.topic:
                self._record("agent_message", d.vehicle, d.topic, "rx", d.data, now)
            else:  # a key that names no sender or topic a log channel can hold
                self.unrecorded += 1
            try:
                msg = decode(d.data)
            except MessageError as exc:
                self.dropped["malformed"] += 1
                self.last_error = f"from {d.vehicle}/{d.topic}: {exc}"
                continue
            h = msg.header
            if h.vehicle != d.vehicle or TOPIC_OF[h.kind] != d.topic:
                self.dropped["wrong key"] += 1
                self.last_error = (f"a {TOPIC_OF[h.kind]} message from {h.vehicle} under "
                                   f"{d.vehicle}/{d.topic}")
                continue
            if h.vehicle == self.vehicle:
                continue
            n = self._neighbour(h.vehicle)
            old = n.latest.get(h.kind)
            if old is not None and h.seq <= old.header.seq:
                self.dropped["out of order"] += 1
                continue
            r = Received(h, msg.body, now)
            n.latest[h.kind] = r
            if isinstance(msg.body, AutopilotLost):
                n.lost_autopilot = msg.body.reason
            kept.append(r)
        return kept

    def age_s(self, vehicle: str, kind: Kind) -> float | None:
        """Seconds since the newest ``kind`` from ``vehicle`` was stamped, on this agent's
        clock; None if nothing has come."""
        n = self.neighbours.get(vehicle)
        r = None if n is None else n.latest.get(kind)
        return None if r is None else (self.now_ns() - r.header.stamp_ns) * 1e-9

    def close(self) -> None:
        self.bus.close()
