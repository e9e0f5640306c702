"""Transports under a :class:`~offboard.link.mavlink_link.MavlinkLink`.

The link owns the MAVLink codec and hands bytes to a :class:`Transport`.
:class:`UdpTransport` is a UDP socket (each read one datagram of whole frames); the
lockstep harness passes in-memory transports that carry the same bytes to the simulator
without the network (as httpx's MockTransport does for HTTP), so the codec, link, fleet
and planner code are the same. :class:`StreamTransport` is a byte stream (TCP, a serial
port) opened through pymavlink's own connection classes; its reads are chunks, not
frames (``stream = True``), and the link reassembles them.
"""

from __future__ import annotations

import socket
from typing import Any, Protocol

__all__ = ["Address", "Transport", "UdpTransport", "StreamTransport"]

Address = tuple[str, int]


class Transport(Protocol):
    """One local datagram endpoint. Nothing happens before :meth:`open`."""

    def open(self) -> None:
        """Bind; raises OSError naming the address if it cannot."""
        ...

    def close(self) -> None: ...

    def fileno(self) -> int | None:
        """A descriptor to wait on, or None (then the caller polls)."""
        ...

    def recv(self) -> tuple[bytes, Address] | None:
        """The next datagram and its sender, without blocking; None when there is none."""
        ...

    def send(self, data: bytes, addr: Address) -> bool:
        """Send one datagram; False if the network refused it (UDP semantics: no retry)."""
        ...


class UdpTransport:
    """A non-blocking UDP socket bound to ``bind`` (port 0: any free port)."""

    stream = False

    def __init__(self, bind: Address, recv_buffer_bytes: int = 1 << 20) -> None:
        self.bind = bind
        self._recv_buffer = recv_buffer_bytes
        self._sock: socket.socket | None = None

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._recv_buffer)
            sock.bind(self.bind)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {self.bind[0]}:{self.bind[1]}: "
                                     f"{exc.strerror}") from exc
        sock.setblocking(False)
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def fileno(self) -> int | None:
        return self._sock.fileno() if self._sock is not None else None

    def recv(self) -> tuple[bytes, Address] | None:
        if self._sock is None:
            return None
        try:
            data, addr = self._sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # e.g. an ICMP port-unreachable surfaced as ECONNREFUSED
            return None
        return data, addr

    def send(self, data: bytes, addr: Address) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto(data, addr)
        except OSError:
            return False
        return True


class StreamTransport:
    """TCP (``tcp:HOST:PORT``, the service dials) or a serial port (``/dev/ttyACM0:57600``)
    through pymavlink's connection classes (``mavutil.mavlink_connection``), read without
    blocking. Its reads are byte chunks; ``recv`` reports them from the peer's address
    (TCP) or ``("serial", baud)``."""

    stream = True

    def __init__(self, connection: str) -> None:
        self.connection = connection
        self._conn: Any = None

    @property
    def address(self) -> Address:
        kind, _, rest = self.connection.partition(":")
        if kind == "tcp":
            host, _, port = rest.rpartition(":")
            return (host, int(port))
        return ("serial", int(rest) if rest.isdigit() else 0)

    def open(self) -> None:
        from pymavlink import mavutil  # the connection classes; only for these links

        try:
            if self.connection.startswith("tcp:"):
                conn = mavutil.mavlink_connection(self.connection, autoreconnect=True,
                                                  retries=3)
            else:
                device, _, baud = self.connection.rpartition(":")
                conn = mavutil.mavlink_connection(device, baud=int(baud))
        except Exception as exc:  # pymavlink raises bare exceptions for refused connects
            raise OSError(getattr(exc, "errno", None) or 0,
                          f"cannot open {self.connection}: {exc}") from exc
        if hasattr(conn, "port") and hasattr(conn.port, "setblocking"):
            conn.port.setblocking(False)
        self._conn = conn

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def fileno(self) -> int | None:
        if self._conn is None:
            return None
        fd = getattr(self._conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def recv(self) -> tuple[bytes, Address] | None:
        if self._conn is None:
            return None
        try:
            data = self._conn.recv(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            return None
        if not data:
            return None
        return bytes(data), self.address

    def send(self, data: bytes, addr: Address) -> bool:
        if self._conn is None:
            return False
        try:
            self._conn.write(data)
        except OSError:
            return False
        return True
