"""The endpoint's link layer: its ports, the mission's link faults, signing and framing.

One :class:`Link` per vehicle port and one for the GCS port. Received datagrams are
split into messages, checked against the signing keys and handed, with the link they
came on, to the ``deliver`` callback; what is sent is encoded by the vehicle's own
sender (its sequence numbers and signing) and goes through the link's faults: random
loss, an outage from a vehicle time on, and a latency in vehicle time (a queue released
by :meth:`LinkLayer.release_delayed`). The faults are drawn from one seeded generator,
in the order frames pass, so a seed repeats a run.
"""

from __future__ import annotations

import heapq
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from struct import error as struct_error

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.mavwire import (
    FrameSink,
    MessageEncoder,
    new_parser,
    parse_datagram,
    split_frames,
)
from offboard.common.signing import RejectCounts, Verifier, attach, catch_up
from sitl_sim.core import Simulation
from sitl_sim.transport import Address, DatagramPort, PortFactory, udp_port

__all__ = ["PortConfig", "LinkStats", "Link", "LinkLayer", "Deliver", "Tap"]


@dataclass(frozen=True)
class PortConfig:
    host: str = "127.0.0.1"
    base_port: int = 14580
    client_base_port: int = 14540
    gcs_port: int | None = 14550
    gcs_bind_port: int = 18570


@dataclass
class LinkStats:
    """Counters of one link. ``bad_frames`` counts garbage and CRC failures."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    foreign_target: int = 0
    rejected_setpoints: int = 0
    dropped_by_fault: int = 0
    tx_frames: int = 0
    refused: RejectCounts = field(default_factory=RejectCounts)  # MAVLink 2 signing


@dataclass
class Link:
    """One bound port and its peers. ``vehicle`` is None for the GCS link."""

    sock: DatagramPort
    remote: Address
    vehicle: int | None
    parser: mavlink.MAVLink
    stats: LinkStats = field(default_factory=LinkStats)
    peers: set[Address] = field(default_factory=set)
    loss: float = 0.0
    latency_s: float = 0.0
    outage_after_s: float = math.inf  # vehicle time from which the link carries nothing


@dataclass(order=True)
class _Delayed:
    due_t_s: float
    order: int
    link_index: int = field(compare=False)
    data: bytes = field(compare=False)
    addr: Address = field(compare=False)
    incoming: bool = field(compare=False)


# (link, message, sender): a message that passed the link, for the services
Deliver = Callable[[Link, mavlink.MAVLink_message, Address], None]
# (vehicle or None for the GCS link, "rx" or "tx", frame bytes)
Tap = Callable[[int | None, str, bytes], None]


class LinkLayer:
    """The ports of a :class:`Simulation`'s vehicles and of the GCS, and what passes them.

    ``deliver`` receives every message that passed the faults and the signing check; a
    ``ValueError``, ``TypeError``, ``OverflowError`` or ``struct.error`` it raises (a
    malformed field) is counted as a bad frame. ``tap``, ``port_factory`` and ``wall_s``
    are :class:`~sitl_sim.endpoint.MavlinkEndpoint`'s. Reads only the simulation's
    vehicle time and its scenario's vehicles.
    """

    def __init__(self, sim: Simulation, ports: PortConfig, deliver: Deliver, seed: int = 0,
                 tap: Tap | None = None, port_factory: PortFactory = udp_port,
                 wall_s: Callable[[], float] = time.time) -> None:
        self.sim = sim
        self.ports = ports
        self._deliver = deliver
        self._wall_s = wall_s
        self._port_factory = port_factory
        self.links: list[Link] = []
        self._rng = np.random.default_rng(seed)
        self._delayed: list[_Delayed] = []
        self._order = 0
        self._sinks = [FrameSink() for _ in range(sim.n)]
        self.sysids = [v.sysid or i + 1 for i, v in enumerate(sim.scenario.vehicles)]
        self._enc = [mavlink.MAVLink(self._sinks[i], srcSystem=self.sysids[i], srcComponent=1)
                     for i in range(sim.n)]
        # MAVLink 2 signing, per vehicle: it signs all it sends, and its port accepts only
        # frames signed with its key; the GCS port accepts frames signed with any of them
        self._keys = [v.signing_key for v in sim.scenario.vehicles]
        for enc, key in zip(self._enc, self._keys):
            if key is not None:
                attach(enc, key, 0, wall_s())
        # one verifier per key for the whole endpoint: a frame accepted on one port is
        # as old on every other (no replay from port to port)
        self._verifiers = {k: Verifier(k, wall_s) for k in self._keys if k is not None}
        self._tap = tap
        self._gcs: Link | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Bind every socket. Raises OSError naming the port if one is taken."""
        host = self.ports.host
        try:
            for i, spawn in enumerate(self.sim.scenario.vehicles):
                sock = self._bind(host, self.ports.base_port + i)
                remote = (host, self.ports.client_base_port + i)
                self.links.append(Link(sock, remote, i, self._parser(), loss=spawn.link.loss,
                                       latency_s=spawn.link.latency_ms / 1000.0,
                                       outage_after_s=spawn.link.outage_after_s))
            if self.ports.gcs_port is not None:
                sock = self._bind(host, self.ports.gcs_bind_port)
                self._gcs = Link(sock, (host, self.ports.gcs_port), None, self._parser())
                self.links.append(self._gcs)
        except OSError:
            self.close()
            raise

    def _bind(self, host: str, port: int) -> DatagramPort:
        return self._port_factory(host, port)

    @staticmethod
    def _parser() -> mavlink.MAVLink:
        return new_parser()

    def close(self) -> None:
        for link in self.links:
            link.sock.close()
        self.links = []
        self._gcs = None

    def stats(self) -> LinkStats:
        """Sum of every link's counters."""
        total = LinkStats()
        for link in self.links:
            for k, v in vars(link.stats).items():
                setattr(total, k, getattr(total, k) + v)
        return total

    # ------------------------------------------------------------------ receive
    def poll(self, timeout_s: float = 0.0) -> int:
        """Read every pending datagram (waiting up to ``timeout_s``); returns how many."""
        if not self.links:
            return 0
        fds = [lk.sock.fileno() for lk in self.links]
        real = [fd for fd in fds if fd is not None]
        if len(real) == len(fds):
            readable_fds, _, _ = select.select(real, [], [], timeout_s)
            ready = set(readable_fds)
            readable = [i for i, fd in enumerate(fds) if fd in ready]
        else:  # injected ports without descriptors: read them all, do not wait
            readable = list(range(len(self.links)))
        count = 0
        for idx in readable:
            link = self.links[idx]
            for _ in range(256):
                got = link.sock.recv()
                if got is None:
                    break
                data, addr = got
                count += 1
                link.stats.rx_datagrams += 1
                if self._faulted(link):
                    continue
                if link.latency_s > 0.0:
                    self._push(idx, data, addr, incoming=True, delay=link.latency_s)
                else:
                    self._handle_datagram(idx, data, addr)
        self.release_delayed()
        return count

    def _push(self, idx: int, data: bytes, addr: Address, incoming: bool, delay: float) -> None:
        self._order += 1
        heapq.heappush(self._delayed, _Delayed(self.sim.t_s + delay, self._order, idx, data,
                                               addr, incoming))

    def release_delayed(self) -> None:
        """Pass on, both ways, what the links' latency held until the current vehicle time."""
        t = self.sim.t_s
        while self._delayed and self._delayed[0].due_t_s <= t:
            d = heapq.heappop(self._delayed)
            if d.link_index >= len(self.links):
                continue
            if d.incoming:
                self._handle_datagram(d.link_index, d.data, d.addr)
            else:
                self._sendto(self.links[d.link_index], d.data, d.addr)

    def _handle_datagram(self, idx: int, data: bytes, addr: Address) -> None:
        link = self.links[idx]
        frames = split_frames(data)
        if frames is not None:  # clean MAVLink 2 frames with valid checksums: decode each whole
            for _msgid, _sysid, _compid, frame in frames:
                try:
                    msg = link.parser.decode(bytearray(frame))
                except Exception:  # pymavlink refuses a field it cannot unpack
                    link.stats.bad_frames += 1
                    continue
                self._handle_message(link, msg, frame, addr)
            return
        try:
            msgs, tail = parse_datagram(link.parser, data)
        except Exception:  # pymavlink raises on some malformed input despite robust mode
            link.stats.bad_frames += 1
            return
        if tail:  # a truncated frame at the end of the datagram
            link.stats.bad_frames += 1
        for msg in msgs:
            if msg.get_type() == "BAD_DATA" or msg.get_msgId() < 0:
                link.stats.bad_frames += 1
                continue
            self._handle_message(link, msg, bytes(msg.get_msgbuf()), addr)

    def _signed_ok(self, link: Link, msg: mavlink.MAVLink_message, frame: bytes) -> bool:
        """With signing on: is ``frame`` signed with the key of the vehicle it is for, and
        newer than the last of its stream? On a vehicle's port that is the vehicle's key;
        on the GCS port, the key of the vehicle the message targets, and for a message
        that targets none (a GCS heartbeat), any vehicle's. A refusal is counted by cause."""
        if link.vehicle is not None:
            key = self._keys[link.vehicle]
            keys = [] if key is None else [key]
        else:
            target = getattr(msg, "target_system", 0)
            if target and target in self.sysids:
                key = self._keys[self.sysids.index(target)]
                keys = [] if key is None else [key]
            else:
                keys = [] if None in self._keys else list(self._verifiers)
        if not keys:
            return True  # that vehicle does not sign
        why = ""
        for k in keys:
            why = self._verifiers[k].verdict(frame)
            if not why:
                return True
        refused = link.stats.refused
        setattr(refused, why, getattr(refused, why) + 1)
        return False

    def _handle_message(self, link: Link, msg: mavlink.MAVLink_message, frame: bytes,
                        addr: Address) -> None:
        if self._verifiers and not self._signed_ok(link, msg, frame):
            return
        if addr != link.remote:  # telemetry goes to whoever speaks validly on the port
            link.peers.add(addr)
        link.stats.rx_messages += 1
        if self._tap is not None:
            self._tap(link.vehicle, "rx", frame)
        try:
            self._deliver(link, msg, addr)
        except (ValueError, TypeError, OverflowError, struct_error):
            link.stats.bad_frames += 1  # a malformed field never stops the simulator

    # ------------------------------------------------------------------ send
    def encode(self, v: int, msg: mavlink.MAVLink_message) -> bytes:
        """The frame of ``msg`` from vehicle ``v``: its next sequence number, signed if it signs."""
        if self._keys[v] is not None:
            catch_up(self._enc[v], self._wall_s())
        self._enc[v].send(msg)
        return self._sinks[v].frame

    def encode_fields(self, v: int, encoder: MessageEncoder,
                      values: tuple[float | int, ...]) -> bytes:
        """As :meth:`encode`, from the field values (the same bytes, without a message object)."""
        now_s = self._wall_s() if self._keys[v] is not None else None
        return encoder.encode(self._enc[v], *values, now_s=now_s)

    def _sendto(self, link: Link, frame: bytes, addr: Address) -> None:
        if link.sock.send(frame, addr):
            link.stats.tx_frames += 1

    def _faulted(self, link: Link) -> bool:
        """True if the link's faults drop this frame (an outage, or random loss)."""
        if self.sim.t_s >= link.outage_after_s or (
                link.loss > 0.0 and self._rng.random() < link.loss):
            link.stats.dropped_by_fault += 1
            return True
        return False

    def _send_link(self, link: Link, frame: bytes) -> None:
        if self._faulted(link):
            return
        if self._tap is not None:
            self._tap(link.vehicle, "tx", frame)
        idx = self.links.index(link) if link.latency_s > 0.0 else -1
        for addr in (link.remote, *link.peers):
            if link.latency_s > 0.0:
                self._push(idx, frame, addr, incoming=False, delay=link.latency_s)
            else:
                self._sendto(link, frame, addr)

    def broadcast(self, v: int, msg: mavlink.MAVLink_message) -> None:
        """Telemetry of vehicle ``v``: its own link and the GCS link."""
        self.broadcast_frame(v, self.encode(v, msg))

    def broadcast_frame(self, v: int, frame: bytes) -> None:
        """An encoded frame of vehicle ``v`` to its own link's peers and the GCS link's."""
        self._send_link(self.links[v], frame)
        if self._gcs is not None:
            self._send_link(self._gcs, frame)

    def reply(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """``msg`` from vehicle ``v`` to ``addr`` only, on the link the request came on."""
        frame = self.encode(v, msg)
        if self._tap is not None:
            self._tap(link.vehicle, "tx", frame)
        if self._faulted(link):
            return
        if link.latency_s > 0.0:
            self._push(self.links.index(link), frame, addr, incoming=False, delay=link.latency_s)
        else:
            self._sendto(link, frame, addr)
