"""MAVLink 2 framing helpers shared by both ends of the wire (no sockets).

UDP carries whole frames, so every datagram is parsed on its own: a garbage tail is
counted and dropped, never allowed to corrupt the next datagram.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.signing import SIGNATURE_LEN, SIGNED_FLAG, sign_frame

__all__ = ["FrameSink", "new_parser", "parse_datagram", "split_frames", "frame_crc",
           "encode_frame", "MessageEncoder"]

_CRC_EXTRA: dict[int, int] = {mid: cls.crc_extra for mid, cls in mavlink.mavlink_map.items()}
_V2_MAGIC = mavlink.PROTOCOL_MARKER_V2
_V2_OVERHEAD = mavlink.HEADER_LEN_V2 + 2  # header (magic included) and checksum
_SIGNED = SIGNED_FLAG
_SIGNATURE_LEN = SIGNATURE_LEN

_mcrf4xx: Callable[[bytes, int], int] | None
try:  # the C CRC that pymavlink itself uses when it is installed (a pymavlink dependency)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pure-Python fallback, same result
    _mcrf4xx = None


def frame_crc(body: bytes, crc_extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX over ``body`` (the frame without magic and checksum),
    then the message's CRC_EXTRA byte."""
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(body, 0xFFFF))
    crc = mavlink.x25crc(body)
    crc.accumulate(bytes((crc_extra,)))
    return crc.crc


class FrameSink:
    """File-like target for pymavlink's ``MAVLink.send``: keeps the last frame's bytes."""

    def __init__(self) -> None:
        self.frame = b""

    def write(self, data: bytes) -> None:
        self.frame = bytes(data)


def new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


def parse_datagram(parser: mavlink.MAVLink,
                   data: bytes) -> tuple[list[mavlink.MAVLink_message], bytes]:
    """Messages in one datagram (BAD_DATA included) and any truncated tail.

    Raises whatever pymavlink raises on input its robust mode does not absorb.
    """
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False
    msgs = parser.parse_buffer(data) or []
    return msgs, bytes(parser.buf[parser.buf_index:])


def split_frames(data: bytes) -> list[tuple[int, int, int, bytes]] | None:
    """The fast path for clean input: ``(msgid, sysid, compid, frame)`` of each frame.

    Returns a list only if ``data`` is exactly a run of whole MAVLink 2 frames of
    known message ids with valid checksums, the common case on a UDP link, at about a
    fifth of the cost of pymavlink's byte-wise parser. A signed frame comes with its
    signature block (checking it is :class:`offboard.common.signing.Verifier`'s job).
    For anything else (MAVLink 1, garbage, a truncated tail, an unknown id, an unknown
    incompat flag) it returns None and the caller runs :func:`parse_datagram`, which
    counts and isolates the bad bytes. The payload is not decoded here.
    """
    out: list[tuple[int, int, int, bytes]] = []
    i = 0
    n = len(data)
    while i < n:
        if n - i < _V2_OVERHEAD or data[i] != _V2_MAGIC or data[i + 2] & ~_SIGNED:
            return None
        crc_end = i + _V2_OVERHEAD + data[i + 1]
        end = crc_end + (_SIGNATURE_LEN if data[i + 2] else 0)
        if end > n:
            return None
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        extra = _CRC_EXTRA.get(msgid)
        if extra is None or frame_crc(data[i + 1:crc_end - 2], extra) != (
                data[crc_end - 2] | data[crc_end - 1] << 8):
            return None
        out.append((msgid, data[i + 5], data[i + 6], data[i:end]))
        i = end
    return out


_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sys comp msgid(24)


def encode_frame(mav: mavlink.MAVLink, msgid: int, payload: bytes,
                 now_s: float | None = None) -> bytes:
    """The bytes ``mav.send`` would write for message ``msgid`` with this full-length
    ``payload`` (fields in wire order, as ``cls.unpacker.pack`` gives them): unsigned
    MAVLink 2, trailing zeros stripped, ``mav``'s ids and sequence number (advanced).

    For the per-tick setpoint stream, where building a pymavlink message object for
    every vehicle costs more than the encoding itself. With ``mav.signing.sign_outgoing``
    the frame is signed as pymavlink signs it, on ``mav``'s key, link id and timestamp,
    which the wall time ``now_s`` (unix seconds, the caller's clock) must then give.
    """
    signed = bool(mav.signing.sign_outgoing)
    if signed and now_s is None:
        raise ValueError("a signed frame needs the wall time now_s")
    body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 keeps at least one byte
    head = _V2_HEADER.pack(_V2_MAGIC, len(body), _SIGNED if signed else 0, 0, mav.seq,
                           mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16)
    mav.seq = (mav.seq + 1) % 256
    crc = frame_crc(head[1:] + body, _CRC_EXTRA[msgid])
    frame = head + body + crc.to_bytes(2, "little")
    if signed:
        assert now_s is not None
        return sign_frame(mav, frame, now_s)
    return frame


class MessageEncoder:
    """Encodes one message type from its field values (in the dialect's declaration order)
    straight to frame bytes, the same bytes as building pymavlink's message object and
    calling ``MAVLink.send``, at a fraction of the cost. Message types with array fields
    are refused (pymavlink reorders those)."""

    def __init__(self, cls: Any) -> None:
        if any(n != 1 for n in cls.lengths):
            raise ValueError(f"{cls.msgname}: array fields are not supported")
        names: list[str] = list(cls.fieldnames)
        wire: list[str] = list(cls.ordered_fieldnames)
        self.msgid: int = int(cls.id)
        self._pack = cls.unpacker.pack
        self._order = [names.index(n) for n in wire]
        self._identity = self._order == list(range(len(names)))

    def encode(self, mav: mavlink.MAVLink, *values: float | int,
               now_s: float | None = None) -> bytes:
        """The frame of these field values; ``now_s`` as :func:`encode_frame`."""
        if not self._identity:
            values = tuple(values[i] for i in self._order)
        return encode_frame(mav, self.msgid, self._pack(*values), now_s)
