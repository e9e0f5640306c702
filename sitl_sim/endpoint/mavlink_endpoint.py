"""The MAVLink adapter of a :class:`Simulation` (the package docstring has the ports)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.autopilot import CommandResult, FlightMode, MainMode
from sitl_sim.core import Simulation
from sitl_sim.endpoint.links import Link, LinkLayer, LinkStats, PortConfig, Tap
from sitl_sim.endpoint.param_service import ParamService
from sitl_sim.endpoint.telemetry import DEFAULT_RATES_HZ, TelemetryScheduler
from sitl_sim.transport import Address, PortFactory, udp_port

__all__ = ["PortConfig", "LinkStats", "MavlinkEndpoint", "DEFAULT_RATES_HZ", "run"]

MAV = mavlink

_DEFAULT_PORTS = PortConfig()  # PX4 SITL's (frozen, so one instance serves every default)


class MavlinkEndpoint:
    """MAVLink adapter of a :class:`Simulation`. Open with :meth:`open`, close with :meth:`close`.

    ``tap`` (optional) is called with (vehicle, direction, frame bytes) for every frame.
    ``port_factory`` binds the ports (UDP sockets by default; the lockstep harness passes
    in-memory ones). ``wall_s`` (unix seconds) stamps the signed frames and judges the
    age of new signed streams: the machine's clock by default; the lockstep harness
    passes the simulated time, so that its signed frames repeat for a seed.
    """

    def __init__(self, sim: Simulation, ports: PortConfig = _DEFAULT_PORTS, seed: int = 0,
                 tap: Tap | None = None, port_factory: PortFactory = udp_port,
                 wall_s: Callable[[], float] = time.time) -> None:
        self.sim = sim
        self.ports = ports
        self.wire = LinkLayer(sim, ports, self._dispatch, seed=seed, tap=tap,
                              port_factory=port_factory, wall_s=wall_s)
        self.sysids = self.wire.sysids
        self.telemetry = TelemetryScheduler(sim, self.wire)
        self.param_service = ParamService(sim, self.wire)
        # message type -> its service's handler of (link, vehicle, message, sender)
        self._handlers: dict[str, Callable[[Link, int, mavlink.MAVLink_message, Address],
                                           None]] = {
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
            "PARAM_REQUEST_LIST": self.param_service.on_request_list,
            "PARAM_REQUEST_READ": self.param_service.on_request_read,
            "PARAM_SET": self.param_service.on_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    @property
    def links(self) -> list[Link]:
        return self.wire.links

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Bind every socket. Raises OSError naming the port if one is taken."""
        self.wire.open()

    def close(self) -> None:
        self.wire.close()

    def __enter__(self) -> "MavlinkEndpoint":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> LinkStats:
        """Sum of every link's counters."""
        return self.wire.stats()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read every pending datagram (waiting up to ``timeout_s``); returns how many."""
        return self.wire.poll(timeout_s)

    # ------------------------------------------------------------------ dispatch
    def _targets(self, link: Link, target_system: int) -> list[int]:
        """Vehicles a message addressed to ``target_system`` reaches on this link."""
        if link.vehicle is not None:
            if target_system in (0, self.sysids[link.vehicle]):
                return [link.vehicle]
            return []
        if target_system in self.sysids:
            return [self.sysids.index(target_system)]
        return []

    def _dispatch(self, link: Link, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        if mtype == "PING" and msg.target_system == 0 and link.vehicle is not None:
            reply = MAV.MAVLink_ping_message(
                time_usec=msg.time_usec, seq=msg.seq, target_system=msg.get_srcSystem(),
                target_component=msg.get_srcComponent())
            self.wire.reply(link, link.vehicle, reply, addr)
            return
        if mtype in ("HEARTBEAT", "TIMESYNC", "PING") or mtype.startswith("RADIO"):
            if mtype == "TIMESYNC" and msg.tc1 == 0 and link.vehicle is not None:
                # tc1 is never 0 in an answer (0 marks a request)
                reply = MAV.MAVLink_timesync_message(tc1=max(int(self.sim.t_s * 1e9), 1),
                                                     ts1=msg.ts1)
                self.wire.reply(link, link.vehicle, reply, addr)
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            link.stats.unknown_messages += 1
            return
        target = getattr(msg, "target_system", 0)
        vehicles = self._targets(link, target)
        if not vehicles:
            link.stats.foreign_target += 1
            return
        for v in vehicles:
            comp = getattr(msg, "target_component", 0)
            if comp not in (0, 1):
                link.stats.foreign_target += 1
                continue
            handler(link, v, msg, addr)

    # ------------------------------------------------------------------ handlers
    def _on_command(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        if msg.get_type() == "COMMAND_INT":
            params = [msg.param1, msg.param2, msg.param3, msg.param4,
                      msg.x * 1e-7, msg.y * 1e-7, msg.z]
        else:
            params = [msg.param1, msg.param2, msg.param3, msg.param4,
                      msg.param5, msg.param6, msg.param7]
        result = self._command(link, v, msg.command, params, addr)
        ack = MAV.MAVLink_command_ack_message(
            command=msg.command, result=int(result), progress=0, result_param2=0,
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent())
        self.wire.reply(link, v, ack, addr)
        if result == CommandResult.ACCEPTED and msg.command == MAV.MAV_CMD_REQUEST_MESSAGE:
            self.telemetry.send_once(link, v, int(params[0]), addr)
        elif (result == CommandResult.ACCEPTED
              and msg.command == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            self.telemetry.send_once(link, v, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION, addr)
        elif result == CommandResult.ACCEPTED and msg.command == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0])
            self.wire.reply(link, v, MAV.MAVLink_message_interval_message(
                message_id=mid, interval_us=self.telemetry.interval_us(v, mid)), addr)

    def _command(self, link: Link, v: int, command: int, p: list[float],
                 addr: Address) -> CommandResult:
        ap = self.sim.autopilots[v]
        nan = [not math.isfinite(x) for x in p]
        if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            if nan[0]:
                return CommandResult.DENIED
            force = not nan[1] and abs(p[1] - 21196.0) < 0.5
            return ap.arm(p[0] > 0.5, force=force)
        if command == MAV.MAV_CMD_DO_SET_MODE:
            if nan[0] or not (int(p[0]) & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return CommandResult.DENIED
            main = 0 if nan[1] else int(p[1])
            sub = 0 if nan[2] else int(p[2])
            if main == MainMode.AUTO and sub == 0:
                sub = 3  # AUTO without a sub mode: PX4 goes to Hold (Loiter)
            return ap.set_mode(FlightMode(main, sub))
        if command == MAV.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(p[6], self.sim.origin.alt_m)
        if command == MAV.MAV_CMD_NAV_LAND:
            return ap.land()
        known = self.telemetry.knows
        if command == MAV.MAV_CMD_REQUEST_MESSAGE:
            if nan[0] or not known(int(p[0])):
                return CommandResult.DENIED
            return CommandResult.ACCEPTED
        if command == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return CommandResult.ACCEPTED
        if command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if nan[0] or not known(int(p[0])):
                return CommandResult.DENIED
            return self.telemetry.set_interval(v, int(p[0]), 0.0 if nan[1] else p[1])
        if command == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            # ACCEPTED, then MESSAGE_INTERVAL (-1: not streamed), as PX4 answers
            return (CommandResult.DENIED if nan[0] or not known(int(p[0]))
                    else CommandResult.ACCEPTED)
        return CommandResult.UNSUPPORTED

    def _on_position_target(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                            addr: Address) -> None:
        if msg.coordinate_frame != MAV.MAV_FRAME_LOCAL_NED:
            link.stats.rejected_setpoints += 1
            ap = self.sim.autopilots[v]
            if link.stats.rejected_setpoints == 1:
                ap.messages.append((4, f"Setpoint frame {msg.coordinate_frame} unsupported"))
            return
        self.sim.autopilots[v].handle_position_target(
            self.sim.t_s, msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate)

    def _on_mission_request_list(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                                 addr: Address) -> None:
        reply = MAV.MAVLink_mission_count_message(
            target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            count=0, mission_type=getattr(msg, "mission_type", 0))
        self.wire.reply(link, v, reply, addr)

    # MAVLink FTP opcodes and error codes (the FTP microservice's tables)
    _FTP_SESSION_OPS = frozenset({1, 5, 7, 15})  # Terminate, Read, Write, BurstRead
    _FTP_PATH_OPS = frozenset({3, 4, 8, 10, 12, 13, 14})  # List, OpenRO, Remove, ..., CRC32
    _FTP_WRITE_OPS = frozenset({6, 9, 11})  # CreateFile, CreateDirectory, OpenFileWO

    def _on_ftp(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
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

    def emit_due(self) -> None:
        """Send every telemetry message whose interval has elapsed at the current sim time."""
        self.wire.release_delayed()
        self.telemetry.emit_due()


def run(endpoint: MavlinkEndpoint, speed: float | None, duration_s: float | None = None,
        should_stop: Callable[[], bool] = lambda: False,
        on_tick: Callable[[], None] | None = None) -> float:
    """Run the simulation in vehicle time paced at ``speed`` (None: as fast as possible).

    Sockets are read and telemetry is sent every 10 ms of vehicle time. If the machine
    cannot keep up, vehicle time slips rather than racing to catch up, so watchdogs
    see a steady clock. Returns the achieved real-time factor.
    """
    sim = endpoint.sim
    chunk = max(1, round(0.01 / sim.dt_s))
    wall0 = time.monotonic()
    t0 = sim.t_s
    while not should_stop():
        if duration_s is not None and sim.t_s - t0 >= duration_s - 1e-9:
            break
        if speed is not None:
            target = t0 + (time.monotonic() - wall0) * speed
            ahead = sim.t_s - target
            if ahead > 0:
                endpoint.poll(timeout_s=min(ahead / speed, 0.05))
                continue
            if -ahead > 0.5:  # more than 0.5 s of vehicle time behind: slip
                wall0 = time.monotonic() - (sim.t_s - t0) / speed
        endpoint.poll(0.0)
        sim.step(chunk)
        endpoint.emit_due()
        if on_tick is not None:
            on_tick()
    elapsed = time.monotonic() - wall0
    return (sim.t_s - t0) / elapsed if elapsed > 0 else math.inf
