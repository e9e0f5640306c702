"""An in-memory datagram network: the lockstep harness's stand-in for UDP on loopback.

Ports bind addresses as UDP sockets do and deliver whole datagrams, in order, with the
sender's address; the bytes are the real MAVLink frames both ends encode. Nothing is
lost or delayed here: the simulator's endpoint applies the mission's link faults
itself, seeded, as it does over UDP. A :class:`MemoryPort` serves both as the planner
link's :class:`~offboard.link.transport.Transport` and as the simulator endpoint's
:class:`~sitl_sim.transport.DatagramPort`.
"""

from __future__ import annotations

import errno
from collections import deque

__all__ = ["Address", "MemoryNetwork", "MemoryPort"]

Address = tuple[str, int]


class MemoryNetwork:
    def __init__(self) -> None:
        self._inboxes: dict[Address, deque[tuple[bytes, Address]]] = {}
        self.datagrams = 0

    def port(self, host: str, port: int) -> MemoryPort:
        """An unbound port for ``host:port`` (bound by ``open``)."""
        return MemoryPort(self, (host, port))

    def bind(self, host: str, port: int) -> MemoryPort:
        """A port bound now (the simulator endpoint's port factory)."""
        p = self.port(host, port)
        p.open()
        return p

    def _attach(self, addr: Address) -> deque[tuple[bytes, Address]]:
        if addr in self._inboxes:
            raise OSError(errno.EADDRINUSE, f"cannot bind {addr[0]}:{addr[1]}: address in use")
        box: deque[tuple[bytes, Address]] = deque()
        self._inboxes[addr] = box
        return box

    def _detach(self, addr: Address) -> None:
        self._inboxes.pop(addr, None)

    def _deliver(self, data: bytes, src: Address, dst: Address) -> bool:
        box = self._inboxes.get(dst)
        if box is None:
            return False  # nobody bound there: dropped, as UDP to a closed port
        box.append((bytes(data), src))
        self.datagrams += 1
        return True


class MemoryPort:
    def __init__(self, net: MemoryNetwork, addr: Address) -> None:
        self._net = net
        self.addr = addr
        self._box: deque[tuple[bytes, Address]] | None = None

    def open(self) -> None:
        if self._box is None:
            self._box = self._net._attach(self.addr)

    def close(self) -> None:
        if self._box is not None:
            self._net._detach(self.addr)
            self._box = None

    def fileno(self) -> int | None:
        return None

    def recv(self) -> tuple[bytes, Address] | None:
        box = self._box
        if not box:
            return None
        return box.popleft()

    def send(self, data: bytes, addr: Address) -> bool:
        if self._box is None:
            return False
        return self._net._deliver(data, self.addr, addr)
