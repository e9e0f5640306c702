"""The MAVLink services answered with nothing behind them, each as PX4 answers.

PING and TIMESYNC (the peers' round-trip and clock offset), the mission protocol (this
simulator has no mission: MISSION_COUNT 0) and MAVLink FTP (it has no file system).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.core import Simulation
from sitl_sim.endpoint.links import Link, LinkLayer
from sitl_sim.transport import Address

__all__ = ["MinorServices"]

MAV = mavlink


class MinorServices:
    """PING, TIMESYNC, the empty mission and the absent FTP of every vehicle of ``sim``."""

    def __init__(self, sim: Simulation, wire: LinkLayer) -> None:
        self.sim = sim
        self.wire = wire

    def on_ping(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """A PING request (target 0): the same time and sequence back, to its sender."""
        reply = MAV.MAVLink_ping_message(
            time_usec=msg.time_usec, seq=msg.seq, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent())
        self.wire.reply(link, v, reply, addr)

    def on_timesync(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                    addr: Address) -> None:
        """A TIMESYNC request (tc1 = 0): the vehicle time in ns as tc1, the request's ts1."""
        # tc1 is never 0 in an answer (0 marks a request)
        reply = MAV.MAVLink_timesync_message(tc1=max(int(self.sim.t_s * 1e9), 1), ts1=msg.ts1)
        self.wire.reply(link, v, reply, addr)

    def on_mission_request_list(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                                addr: Address) -> None:
        """MISSION_REQUEST_LIST of any mission type: MISSION_COUNT 0."""
        reply = MAV.MAVLink_mission_count_message(
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            count=0, mission_type=getattr(msg, "mission_type", 0))
        self.wire.reply(link, v, reply, addr)

    # MAVLink FTP opcodes and error codes (the FTP microservice's tables)
    _FTP_SESSION_OPS = frozenset({1, 5, 7, 15})  # Terminate, Read, Write, BurstRead
    _FTP_PATH_OPS = frozenset({3, 4, 8, 10, 12, 13, 14})  # List, OpenRO, Remove, ..., CRC32
    _FTP_WRITE_OPS = frozenset({6, 9, 11})  # CreateFile, CreateDirectory, OpenFileWO

    def on_ftp(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """MAVLink FTP, answered at once as PX4 answers for a path it does not have: this
        simulator has no file system. ResetSessions is ACKed; a path (ListDirectory,
        OpenFileRO of ``@PARAM/param.pck``, ...) gets NAK FileNotFound (10); an operation
        on a session gets NAK InvalidSession (4), since none can be open; creating gets
        NAK Fail (1); an unknown opcode NAK UnknownCommand (7). So MAVProxy and QGC fall
        back to the parameter protocol without waiting out a timeout, as with PX4. The
        reply's sequence number is the request's + 1 and the session is echoed (PX4)."""
        req = bytes(msg.payload)
        op = req[3]
        out = bytearray(251)
        seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
        out[0:2] = seq.to_bytes(2, "little")
        out[2] = req[2]  # session
        out[5] = op  # the request's opcode
        if op == 2:  # ResetSessions
            out[3] = 128  # ACK, no data
        else:
            out[3] = 129  # NAK, one byte of data: the error code
            out[4] = 1
            out[12] = (4 if op in self._FTP_SESSION_OPS else 10 if op in self._FTP_PATH_OPS
                       else 1 if op in self._FTP_WRITE_OPS else 7)
        self.wire.reply(link, v, MAV.MAVLink_file_transfer_protocol_message(
            target_network=0, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(), payload=list(out)), addr)
