"""The pub/sub interface between agents, and an in-memory network for lockstep and tests.

An agent publishes its messages under ``offboard/<mission>/<vehicle>/<topic>`` and
subscribes to ``offboard/<mission>/*/*``; its liveliness token is
``offboard/<mission>/<vehicle>``. :class:`Bus` is what an agent needs of the network:
:mod:`offboard.agents.zenoh_bus` implements it on Zenoh, :class:`MemoryNetwork` in
memory.

Delay, jitter and loss are one model (:class:`LinkModel`, seeded) used in two places: by
:class:`MemoryNetwork`, on the clock the agents run on (in lockstep, vehicle time), and
by :class:`FaultyBus`, which holds back and drops what a real bus delivers.
"""

from __future__ import annotations

import heapq
import random
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

__all__ = ["TOPICS", "Delivery", "LivelinessEvent", "Bus", "LinkModel", "MemoryNetwork",
           "MemoryBus", "FaultyBus", "key_of", "liveliness_key", "check_key_chunk",
           "mission_key"]

#: the topics an agent publishes, one key each
TOPICS = ("state", "prediction", "plan", "phase", "lost")
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_key_chunk(what: str, name: str) -> str:
    """``name`` if it can be one chunk of a key (letters, digits, ``_ . -``)."""
    if not _CHUNK.match(name):
        raise ValueError(f"{what} {name!r} cannot name a network key: use letters, digits, "
                         f"'_', '.' and '-' only")
    return name


def mission_key(name: str) -> str:
    """A mission's name as a key chunk: each character a key cannot hold becomes ``_``."""
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", name) or "mission"


def key_of(mission: str, vehicle: str, topic: str) -> str:
    if topic not in TOPICS:
        raise ValueError(f"unknown topic {topic!r} (one of {', '.join(TOPICS)})")
    return f"offboard/{mission}/{vehicle}/{topic}"


def liveliness_key(mission: str, vehicle: str) -> str:
    return f"offboard/{mission}/{vehicle}"


@dataclass(frozen=True)
class Delivery:
    """One message as received: its sender and topic (from the key) and its bytes."""

    vehicle: str
    topic: str
    data: bytes


@dataclass(frozen=True)
class LivelinessEvent:
    vehicle: str
    alive: bool  # True: its token appeared; False: it is gone


class Bus(Protocol):
    """One agent's end of the network."""

    vehicle: str

    def publish(self, topic: str, data: bytes) -> None:
        """Send ``data`` under this agent's key for ``topic``."""
        ...

    def receive(self) -> list[Delivery]:
        """Everything from the other agents that has arrived since the last call."""
        ...

    def liveliness(self) -> list[LivelinessEvent]:
        """Tokens of other agents that appeared or went since the last call."""
        ...

    def close(self) -> None:
        """Withdraw this agent's token and leave the network."""
        ...


@dataclass
class LinkModel:
    """Delay, jitter and loss of each message on each sender-receiver pair: a message is
    lost with probability ``loss``; else it arrives after ``delay_s`` plus a uniform
    0..``jitter_s``. Seeded: the same calls give the same draws."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    seed: int = 0
    _rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.delay_s < 0.0 or self.jitter_s < 0.0:
            raise ValueError("a network delay and jitter cannot be negative")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"a network loss must be in [0, 1), not {self.loss}")
        self._rng = random.Random(self.seed)

    @property
    def perfect(self) -> bool:
        return self.delay_s == 0.0 and self.jitter_s == 0.0 and self.loss == 0.0

    def draw_delay_ns(self) -> int | None:
        """This message's delay in nanoseconds, or None when it is lost."""
        if self.perfect:
            return 0
        if self.loss > 0.0 and self._rng.random() < self.loss:
            return None
        jitter = self._rng.random() * self.jitter_s if self.jitter_s > 0.0 else 0.0
        return int(round((self.delay_s + jitter) * 1e9))


class MemoryNetwork:
    """Agents in one process: a publication reaches every other agent's queue when its
    delay has passed on ``now_ns`` (the agents' shared clock), unless lost. Deterministic
    for a seed, given the order of the calls."""

    def __init__(self, mission: str, now_ns: Callable[[], int],
                 model: LinkModel | None = None) -> None:
        self.mission = check_key_chunk("the mission name", mission)
        self.now_ns = now_ns
        self.model = model or LinkModel()
        self._buses: dict[str, MemoryBus] = {}
        self._order = 0
        self.sent = 0
        self.lost = 0

    def join(self, vehicle: str) -> MemoryBus:
        check_key_chunk("the vehicle name", vehicle)
        if vehicle in self._buses:
            raise ValueError(f"{vehicle} is already on the network")
        bus = MemoryBus(self, vehicle)
        for other in self._buses.values():
            other._live.append(LivelinessEvent(vehicle, True))
            bus._live.append(LivelinessEvent(other.vehicle, True))
        self._buses[vehicle] = bus
        return bus

    def _publish(self, sender: str, topic: str, data: bytes) -> None:
        now = self.now_ns()
        for name, bus in self._buses.items():
            if name == sender:
                continue
            self.sent += 1
            delay = self.model.draw_delay_ns()
            if delay is None:
                self.lost += 1
                continue
            self._order += 1
            heapq.heappush(bus._queue, (now + delay, self._order,
                                        Delivery(sender, topic, data)))

    def _leave(self, vehicle: str) -> None:
        if self._buses.pop(vehicle, None) is None:
            return
        for other in self._buses.values():
            other._live.append(LivelinessEvent(vehicle, False))


class MemoryBus:
    """One agent's end of a :class:`MemoryNetwork`."""

    def __init__(self, network: MemoryNetwork, vehicle: str) -> None:
        self.network = network
        self.vehicle = vehicle
        self._queue: list[tuple[int, int, Delivery]] = []
        self._live: list[LivelinessEvent] = []
        self.closed = False

    def publish(self, topic: str, data: bytes) -> None:
        if topic not in TOPICS:
            raise ValueError(f"unknown topic {topic!r}")
        if not self.closed:
            self.network._publish(self.vehicle, topic, bytes(data))

    def receive(self) -> list[Delivery]:
        now = self.network.now_ns()
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(heapq.heappop(self._queue)[2])
        return out

    def liveliness(self) -> list[LivelinessEvent]:
        out, self._live = self._live, []
        return out

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.network._leave(self.vehicle)


class FaultyBus:
    """``inner``'s deliveries held back and dropped by ``model``, on ``now_ns``: the test
    transport between an agent and a real bus."""

    def __init__(self, inner: Bus, model: LinkModel, now_ns: Callable[[], int]) -> None:
        self.inner = inner
        self.vehicle = inner.vehicle
        self.model = model
        self.now_ns = now_ns
        self._held: list[tuple[int, int, Delivery]] = []
        self._order = 0
        self.received = 0
        self.lost = 0

    def publish(self, topic: str, data: bytes) -> None:
        self.inner.publish(topic, data)

    def receive(self) -> list[Delivery]:
        now = self.now_ns()
        for d in self.inner.receive():
            self.received += 1
            delay = self.model.draw_delay_ns()
            if delay is None:
                self.lost += 1
                continue
            self._order += 1
            heapq.heappush(self._held, (now + delay, self._order, d))
        out = []
        while self._held and self._held[0][0] <= now:
            out.append(heapq.heappop(self._held)[2])
        return out

    def liveliness(self) -> list[LivelinessEvent]:
        return self.inner.liveliness()

    def close(self) -> None:
        self.inner.close()
