"""MAVLink 2 framing helpers shared by both ends of the wire (no sockets).

UDP carries whole frames, so every datagram is parsed on its own: a garbage tail is
counted and dropped, never allowed to corrupt the next datagram.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["FrameSink", "new_parser", "parse_datagram"]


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
