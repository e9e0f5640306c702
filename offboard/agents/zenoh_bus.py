"""The agents' network on Zenoh (``eclipse-zenoh``): the :class:`~offboard.agents.bus.Bus`
of one agent as a Zenoh session.

Each agent declares one publisher per topic, one subscriber on every agent's keys of its
mission (``offboard/<mission>/*/*``) and a liveliness token (``offboard/<mission>/<name>``)
with a subscriber on the others' tokens. Both subscribers hand their samples to ring
channels that the agent drains at its own tick: no callback runs on Zenoh's threads, and
an agent that falls behind loses the oldest samples, never the newest.

The session's configuration is Zenoh's own (JSON5): by default a peer that finds the
others by multicast scouting; :func:`loopback_config` gives a peer that listens on one
port of 127.0.0.1, connects to the others' and scouts nothing (the tests', and one
machine's); a file (``--zenoh-config``) can name a router instead. The lease is 1 s, so
an agent that hangs without closing its socket is seen gone within about a second (a
killed one at once: the kernel closes its connections).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from offboard.agents.bus import (
    TOPICS,
    Delivery,
    LivelinessEvent,
    check_key_chunk,
    key_of,
    liveliness_key,
)

__all__ = ["ZenohBus", "loopback_config", "LEASE_MS"]

LEASE_MS = 1000
_RING = 4096


def loopback_config(listen_port: int, peer_ports: Sequence[int],
                    lease_ms: int = LEASE_MS) -> dict[str, Any]:
    """A peer on 127.0.0.1:``listen_port`` that connects to the other agents' ports."""
    return {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{listen_port}"]},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in peer_ports
                                  if p != listen_port]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False},
                     "delay": 200},
        "transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": 4}}},
    }


def _config(config: dict[str, Any] | str | Path | None) -> Any:
    import zenoh

    if config is None:
        conf = zenoh.Config()
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        return conf
    if isinstance(config, dict):
        return zenoh.Config.from_json5(json.dumps(config))
    return zenoh.Config.from_file(str(config))


class ZenohBus:
    """One agent's Zenoh session (see the module's text); :meth:`close` ends it."""

    def __init__(self, mission: str, vehicle: str,
                 config: dict[str, Any] | str | Path | None = None) -> None:
        import zenoh

        self.mission = check_key_chunk("the mission name", mission)
        self.vehicle = check_key_chunk("the vehicle name", vehicle)
        self._zenoh = zenoh
        self._session = zenoh.open(_config(config))
        self.closed = False
        try:
            self._pubs = {t: self._session.declare_publisher(
                key_of(mission, vehicle, t), congestion_control=zenoh.CongestionControl.DROP,
                express=True) for t in TOPICS}
            self._sub = self._session.declare_subscriber(
                f"offboard/{mission}/*/*", zenoh.handlers.RingChannel(_RING))
            self._token = self._session.liveliness().declare_token(
                liveliness_key(mission, vehicle))
            self._live_sub = self._session.liveliness().declare_subscriber(
                f"offboard/{mission}/*", zenoh.handlers.RingChannel(_RING), history=True)
        except BaseException:
            self._session.close()
            raise
        self.malformed_keys = 0

    def publish(self, topic: str, data: bytes) -> None:
        if not self.closed:
            self._pubs[topic].put(data)

    def receive(self) -> list[Delivery]:
        out: list[Delivery] = []
        if self.closed:
            return out
        while (s := self._sub.try_recv()) is not None:
            parts = str(s.key_expr).split("/")
            if len(parts) != 4 or parts[3] not in TOPICS:
                self.malformed_keys += 1
                continue
            if parts[2] == self.vehicle:
                continue
            out.append(Delivery(parts[2], parts[3], s.payload.to_bytes()))
        return out

    def liveliness(self) -> list[LivelinessEvent]:
        out: list[LivelinessEvent] = []
        if self.closed:
            return out
        while (s := self._live_sub.try_recv()) is not None:
            parts = str(s.key_expr).split("/")
            if len(parts) != 3 or parts[2] == self.vehicle:
                continue
            out.append(LivelinessEvent(parts[2], s.kind == self._zenoh.SampleKind.PUT))
        return out

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._token.undeclare()
        finally:
            self._session.close()

    def __enter__(self) -> "ZenohBus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
