"""The real link: one vehicle over a datagram transport with pymavlink's MAVLink 2 codec.

The link owns the codec and its transport (UDP, or the lockstep harness's in-memory
one), so that it sees, and can record, the exact bytes of every frame in and out. It
speaks as an onboard computer (MAV_TYPE_ONBOARD_CONTROLLER, component 191), keeps the
latest telemetry, retries commands until they are ACKed and turns DENIED or a timeout
into a :class:`CommandError` naming the command. Time comes from an injected
:class:`~offboard.clock.WallClock`.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.clock import SystemClock, WallClock
from offboard.common.geodesy import geodetic_to_ned
from offboard.common.mavwire import (
    FrameSink,
    MessageEncoder,
    encode_frame,
    new_parser,
    parse_datagram,
    split_frames,
)
from offboard.common.signing import Verifier, attach, catch_up
from offboard.link.base import (
    LANDED_FROM_AUTOPILOT,
    CommandResult,
    Detection,
    LandedState,
    Mode,
    PendingCommand,
    Telemetry,
)
from offboard.link.flavours import EKF_CONST_POS_MODE, EKF_POSITION_OK, Flavour, wrong_autopilot
from offboard.link.transport import Address, StreamTransport, Transport, UdpTransport

__all__ = ["MavlinkLink", "FrameTap", "RESULT_NAMES"]

MAV = mavlink
FrameTap = Callable[[str, str, bytes, int], None]  # (vehicle, "rx" | "tx", frame, t_ns)

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}
# the wire's codes as the service's values (an unknown code: OTHER, UNDEFINED)
_RESULTS = {
    MAV.MAV_RESULT_ACCEPTED: CommandResult.ACCEPTED,
    MAV.MAV_RESULT_TEMPORARILY_REJECTED: CommandResult.TEMPORARILY_REJECTED,
    MAV.MAV_RESULT_DENIED: CommandResult.DENIED,
    MAV.MAV_RESULT_UNSUPPORTED: CommandResult.UNSUPPORTED,
    MAV.MAV_RESULT_FAILED: CommandResult.FAILED,
    MAV.MAV_RESULT_IN_PROGRESS: CommandResult.IN_PROGRESS,
    6: CommandResult.CANCELLED,  # MAV_RESULT_CANCELLED, which pymavlink's dialect lacks
}
_LANDED_STATES = {
    MAV.MAV_LANDED_STATE_UNDEFINED: LandedState.UNDEFINED,
    MAV.MAV_LANDED_STATE_ON_GROUND: LandedState.ON_GROUND,
    MAV.MAV_LANDED_STATE_IN_AIR: LandedState.IN_AIR,
    MAV.MAV_LANDED_STATE_TAKEOFF: LandedState.TAKEOFF,
    MAV.MAV_LANDED_STATE_LANDING: LandedState.LANDING,
}
COMMAND_NAMES = {
    MAV.MAV_CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM",
    MAV.MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
    MAV.MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF",
    MAV.MAV_CMD_NAV_LAND: "NAV_LAND",
    MAV.MAV_CMD_REQUEST_MESSAGE: "REQUEST_MESSAGE",
    MAV.MAV_CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL",
}
# SET_POSITION_TARGET_LOCAL_NED in wire order: time_boot_ms x y z vx vy vz afx afy afz yaw
# yaw_rate type_mask target_system target_component coordinate_frame
_SPTLN_ID = MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_SPTLN = MAV.MAVLink_set_position_target_local_ned_message.unpacker
_ENC_HEARTBEAT = MessageEncoder(MAV.MAVLink_heartbeat_message)
_PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
_HEALTH_BITS = (MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | MAV.MAV_SYS_STATUS_SENSOR_3D_MAG | MAV.MAV_SYS_STATUS_SENSOR_GPS)


def parse_connection(connection: str) -> tuple[str, Address]:
    """("udpin" | "udpout" | "tcp", (host, port)), or ("serial", (device, baud)), of a
    connection string (pymavlink's: ``udpin:H:P``, ``udpout:H:P``, ``tcp:H:P``,
    ``/dev/ttyACM0:57600``)."""
    kind, _, rest = connection.partition(":")
    if kind in ("udpin", "udpout", "tcp"):
        host, _, port_s = rest.rpartition(":")
        return kind, (host, int(port_s))
    device, _, baud = connection.rpartition(":")
    return "serial", (device, int(baud))


def transport_for(connection: str) -> Transport:
    """UDP for ``udpin:``/``udpout:``; a byte stream through pymavlink for ``tcp:`` and a
    serial device."""
    kind, _ = parse_connection(connection)
    if kind in ("udpin", "udpout"):
        return udp_transport(connection)
    return StreamTransport(connection)


def udp_transport(connection: str) -> UdpTransport:
    """The UDP socket a connection string asks for: bound to its address (udpin), or to
    an ephemeral port on the interface that reaches its host (udpout)."""
    kind, (host, port) = parse_connection(connection)
    if kind == "udpin":
        return UdpTransport((host, port))
    return UdpTransport(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else host, 0))


class MavlinkLink:
    """One vehicle on ``connection``: "udpin:HOST:PORT" listens, "udpout:HOST:PORT" and
    "tcp:HOST:PORT" dial, "/dev/ttyACM0:57600" opens a serial port.

    ``transport`` defaults to the one the connection names (:func:`transport_for`).
    """

    # A command is sent again until ACKed: 20 attempts 0.3 s apart (6 s). At 30 % loss in
    # each direction an attempt gets through and back with p = 0.49, so all 20 fail with
    # p = 0.51^20 = 1.4e-6 (6 attempts, as before, failed 1.8 % of commands).
    RETRY_INTERVAL_S = 0.3
    MAX_ATTEMPTS = 20

    def __init__(self, name: str, sysid: int, connection: str, flavour: Flavour,
                 origin: tuple[float, float, float], tap: FrameTap | None = None,
                 own_sysid: int = 255, own_compid: int = 191,
                 clock: WallClock | None = None, transport: Transport | None = None,
                 compid: int = 1, signing_key: bytes | None = None,
                 signing_link_id: int = 0) -> None:
        self.name = name
        self.sysid = sysid
        self.compid = compid  # the autopilot's component id
        self.autopilot = flavour.name
        self.autopilot_id = flavour.autopilot_id
        self.takeoff_ends_in_hold = flavour.takeoff_ends_in_hold
        self.connection = connection
        self.flavour = flavour
        self.origin = origin
        self.telemetry = Telemetry()
        # what only the link reads: the HEARTBEAT's MAV_AUTOPILOT, the message ids
        # received, EKF_STATUS_REPORT's flags (ArduPilot; None until one comes)
        self._heard_autopilot = -1
        self._seen: set[int] = set()
        self._ekf_flags: int | None = None
        self._tap = tap
        self._clock: WallClock = clock if clock is not None else SystemClock()
        self._sink = FrameSink()
        self._enc = mavlink.MAVLink(self._sink, srcSystem=own_sysid, srcComponent=own_compid)
        # MAVLink 2 signing: everything sent is signed; the vehicle's frames count only
        # with a good signature (unsigned, forged and replayed ones are refused, counted)
        self.verifier: Verifier | None = None
        if signing_key is not None:
            attach(self._enc, signing_key, signing_link_id, self._clock.time_ns() / 1e9)
            # judged on the link's clock: a replay's is the recorded receive time, so a
            # log replays as it flew, however long after (on the machine's clock every
            # stream of a log a minute old would be stale)
            clock_ = self._clock
            self.verifier = Verifier(signing_key, now=lambda: clock_.time_ns() / 1e9)
        self._parser = new_parser()
        kind, addr = parse_connection(connection)
        self._listening = kind == "udpin"
        self._dial: Address | None = None if self._listening else addr
        self._transport: Transport = transport if transport is not None else transport_for(
            connection)
        self._stream = bool(getattr(self._transport, "stream", False))
        self._stream_parser = new_parser()
        self._open = False
        self._remote: Address | None = None
        self._pending: list[PendingCommand] = []
        self.bad_frames = 0
        self.remote_desc = connection

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            self._transport.open()
        except OSError as exc:
            raise OSError(exc.errno, f"{self.name}: cannot open {self.connection}: "
                                     f"{exc.strerror or exc}") from exc
        self._remote = self._dial
        self._open = True

    def close(self) -> None:
        if self._open:
            self._transport.close()
            self._open = False

    def fileno(self) -> int | None:
        return self._transport.fileno() if self._open else None

    # ------------------------------------------------------------------ sending
    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if not self._open or self._remote is None:
            return  # udpin: nothing heard yet, nowhere to send
        if self.verifier is not None:
            catch_up(self._enc, self._clock.time_ns() / 1e9)
        self._enc.send(msg)
        self._send_frame(self._sink.frame)

    def _send_frame(self, frame: bytes) -> None:
        assert self._remote is not None
        if not self._transport.send(frame, self._remote):
            return
        if self._tap is not None:
            self._tap(self.name, "tx", frame, self._clock.time_ns())

    def _signing_now_s(self) -> float | None:
        """The wall time (unix s) a signed frame is stamped with; None unsigned."""
        return self._clock.time_ns() / 1e9 if self.verifier is not None else None

    def send_heartbeat(self) -> None:
        if not self._open or self._remote is None:
            return
        self._send_frame(_ENC_HEARTBEAT.encode(
            self._enc, MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
            MAV.MAV_STATE_ACTIVE, 3, now_s=self._signing_now_s()))

    @property
    def busy(self) -> bool:
        """True while a command waits for its ACK (the link must be polled to retry it)."""
        return bool(self._pending)

    def send_velocity(self, vel_ned_m_s: Sequence[float], yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, velocity (+ yaw unless NaN), in LOCAL_NED."""
        if not self._open or self._remote is None:
            return
        mask = self.flavour.velocity_type_mask
        if not math.isfinite(yaw_rad):
            mask |= 0x400  # ignore yaw; yaw rate stays ignored too -> hold heading
            yaw_rad = 0.0
        # encoded directly (the same bytes as pymavlink's message object, a unit test
        # holds them equal): this goes out for every vehicle on every tick
        payload = _SPTLN.pack(self.telemetry.time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0,
                              float(vel_ned_m_s[0]), float(vel_ned_m_s[1]),
                              float(vel_ned_m_s[2]), 0.0, 0.0, 0.0, float(yaw_rad), 0.0,
                              mask, self.sysid, 1, MAV.MAV_FRAME_LOCAL_NED)
        self._send_frame(encode_frame(self._enc, _SPTLN_ID, payload, self._signing_now_s()))

    def _command(self, command: int, params: tuple[float, ...], what: str) -> PendingCommand:
        """Send a COMMAND_LONG, or queue it behind one of the same command still waiting
        for its ACK: a COMMAND_ACK names only the command, so two of a kind in flight
        could not be told apart (MAVSDK serialises them the same way)."""
        pc = PendingCommand(command, params, what)
        queued = any(p.command == command and not p.done for p in self._pending)
        self._pending.append(pc)
        if not queued:
            self._transmit(pc)
        return pc

    def _transmit(self, pc: PendingCommand) -> None:
        pc.attempts += 1
        pc.sent_wall_s = self._clock.monotonic_s()
        if pc.attempts == 1:
            pc.first_sent_wall_s = pc.sent_wall_s
        self._send(MAV.MAVLink_command_long_message(
            target_system=self.sysid, target_component=self.compid, command=pc.command,
            confirmation=min(pc.attempts - 1, 255), param1=pc.params[0], param2=pc.params[1],
            param3=pc.params[2], param4=pc.params[3], param5=pc.params[4], param6=pc.params[5],
            param7=pc.params[6]))

    def arm(self, arm: bool) -> PendingCommand:
        return self._command(MAV.MAV_CMD_COMPONENT_ARM_DISARM,
                             (1.0 if arm else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                             "arm" if arm else "disarm")

    def set_mode(self, mode: Mode) -> PendingCommand:
        return self._command(MAV.MAV_CMD_DO_SET_MODE, self.flavour.set_mode_params(mode),
                             f"set mode {mode.value}")

    def takeoff(self, alt_rel_m: float) -> PendingCommand:
        home = self.telemetry.home_lat_lon_alt
        params = self.flavour.takeoff_params(alt_rel_m, home[2] if home else None)
        return self._command(MAV.MAV_CMD_NAV_TAKEOFF, params, f"takeoff to {alt_rel_m:.1f} m")

    def land(self) -> PendingCommand:
        if self.flavour.land_by_mode:
            return self.set_mode(Mode.LAND)
        nan = math.nan
        return self._command(MAV.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan), "land")

    def request_home(self) -> PendingCommand:
        return self._command(MAV.MAV_CMD_REQUEST_MESSAGE,
                             (float(MAV.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0),
                             "request HOME_POSITION")

    # ------------------------------------------------------------------ negotiation
    def wrong_autopilot(self) -> str | None:
        return wrong_autopilot(self.autopilot, self.autopilot_id, self._heard_autopilot)

    def request_streams(self) -> list[PendingCommand]:
        """SET_MESSAGE_INTERVAL for every message of the flavour's table, at its rate."""
        return [self._command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                              (float(st.msg_id), 1e6 / st.rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0),
                              f"stream {st.name} at {st.rate_hz:g} Hz")
                for st in self.flavour.streams]

    def fall_back_streams(self, refused: Sequence[PendingCommand]) -> list[str]:
        """REQUEST_DATA_STREAM for the groups that carry the refused messages (at the
        highest rate any of them needs); the names of those no group carries."""
        # SET_MESSAGE_INTERVAL's param1 is the message id
        refused_msg_ids = [int(pc.params[0]) for pc in refused if pc.params]
        groups: dict[int, float] = {}
        alone = []
        for st in self.flavour.streams:
            if st.msg_id not in refused_msg_ids:
                continue
            if st.data_stream is None:
                alone.append(st.name)
            else:
                groups[st.data_stream] = max(groups.get(st.data_stream, 0.0), st.rate_hz)
        for group, hz in sorted(groups.items()):
            self._send(MAV.MAVLink_request_data_stream_message(
                target_system=self.sysid, target_component=self.compid, req_stream_id=group,
                req_message_rate=max(1, round(hz)), start_stop=1))
        return alone

    def missing_streams(self) -> list[str]:
        seen = self._seen
        return [f"{st.name} (asked at {st.rate_hz:g} Hz)" for st in self.flavour.streams
                if st.required and st.msg_id not in seen]

    def readiness(self) -> str | None:
        """None when the vehicle reports it can arm: healthy sensors, the SYS_STATUS
        prearm bit where the autopilot reports it, and for a flavour that needs it an
        EKF position estimate (EKF_STATUS_REPORT). Else why not, with its last words."""
        tel = self.telemetry
        said = f' (it says: "{tel.last_status_text}")' if tel.status_texts else ""
        if not tel.healthy:
            return f"sensors not healthy in SYS_STATUS{said}"
        if tel.prearm_ok is False:
            return f"pre-arm checks failing{said}"
        if self.flavour.needs_ekf_position:
            flags = self._ekf_flags
            if flags is None:
                return "no EKF_STATUS_REPORT yet"
            if (flags & EKF_POSITION_OK) != EKF_POSITION_OK or flags & EKF_CONST_POS_MODE:
                return f"no EKF position estimate yet (EKF_STATUS_REPORT flags {flags:#x}){said}"
        return None

    def set_mode_before_arm(self) -> PendingCommand | None:
        mode = self.flavour.mode_before_arm
        return None if mode is None else self.set_mode(mode)

    # ------------------------------------------------------------------ receiving
    def poll(self, now_wall_s: float) -> None:
        if not self._open:
            return
        recv = self._transport.recv
        for _ in range(512):
            got = recv()
            if got is None:
                break
            data, addr = got
            if self._stream:
                self._handle_stream(data, now_wall_s)
                continue
            # a listening link answers whoever speaks for its vehicle, and nobody else
            if self._handle(data, now_wall_s) and self._listening:
                self._remote = addr
        in_flight: set[int] = set()
        for pc in self._pending:
            if pc.done:
                continue
            if pc.attempts == 0:  # queued behind one of its kind
                if pc.command not in in_flight:
                    self._transmit(pc)
                    in_flight.add(pc.command)
                continue
            in_flight.add(pc.command)
            if now_wall_s - pc.sent_wall_s >= self.RETRY_INTERVAL_S - 1e-9:
                if pc.attempts >= self.MAX_ATTEMPTS:
                    pc.error = (f"{self.name}: {pc.description}: no COMMAND_ACK after "
                                f"{pc.attempts} attempts")
                else:
                    self._transmit(pc)
        self._pending = [pc for pc in self._pending if not pc.done]

    def _handle(self, data: bytes, now: float) -> bool:
        """Parse one datagram; True if it held a message from this link's vehicle."""
        frames = split_frames(data)
        if frames is None:  # not a run of clean MAVLink 2 frames: the full parser
            return self._handle_slow(data, now)
        t_ns = self._clock.time_ns()
        ours = False
        for msgid, sysid, compid, frame in frames:
            if self._tap is not None:
                self._tap(self.name, "rx", frame, t_ns)
            if sysid != self.sysid or compid != self.compid:
                continue
            if self.verifier is not None and not self.verifier.check(frame):
                continue
            ours = True
            self._seen.add(msgid)
            try:
                fast = _FAST_DECODERS.get(msgid)
                if fast is not None:
                    fast(self.telemetry, frame, now)
                else:
                    self._update(self._parser.decode(bytearray(frame)), now)
            except (ValueError, TypeError, OverflowError, struct.error, mavlink.MAVError):
                self.bad_frames += 1
        return ours

    def _handle_stream(self, data: bytes, now: float) -> None:
        """A chunk of a byte stream (TCP, serial): pymavlink's parser keeps a frame split
        across chunks until the rest comes, and isolates garbage."""
        try:
            msgs = self._stream_parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input despite robust mode
            self.bad_frames += 1
            return
        self._take(msgs, now, self._clock.time_ns())

    def _handle_slow(self, data: bytes, now: float) -> bool:
        """pymavlink's byte-wise parser: isolates and counts garbage, truncation, MAVLink 1."""
        try:
            msgs, leftover = parse_datagram(self._parser, data)
        except Exception:  # pymavlink raises on some malformed input despite robust mode
            self.bad_frames += 1
            return False
        t_ns = self._clock.time_ns()
        if leftover:  # a truncated frame at the end of the datagram
            self.bad_frames += 1
            if self._tap is not None:
                self._tap(self.name, "rx", leftover, t_ns)
        return self._take(msgs, now, t_ns)

    def _take(self, msgs: list[mavlink.MAVLink_message], now: float, t_ns: int) -> bool:
        """Record and apply messages pymavlink decoded; True if one was this vehicle's."""
        ours = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_frames += 1
                if self._tap is not None:  # every byte in is recorded, garbage included
                    self._tap(self.name, "rx", bytes(msg.data), t_ns)
                continue
            if self._tap is not None:
                self._tap(self.name, "rx", bytes(msg.get_msgbuf()), t_ns)
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != self.compid:
                continue
            if self.verifier is not None and not self.verifier.check(bytes(msg.get_msgbuf())):
                continue
            ours = True
            self._seen.add(msg.get_msgId())
            try:
                self._update(msg, now)
            except (ValueError, TypeError, OverflowError):
                self.bad_frames += 1
        return ours

    def _update(self, msg: mavlink.MAVLink_message, now: float) -> None:
        tel = self.telemetry
        mtype = msg.get_type()
        tb = getattr(msg, "time_boot_ms", None)
        _received(tel, None if tb is None else int(tb), now)
        if mtype == "HEARTBEAT":
            tel.heartbeat_wall_s = now
            self._heard_autopilot = int(msg.autopilot)
            tel.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            tel.mode, tel.mode_name = self.flavour.decode_mode(msg.custom_mode)
            _derive_landed(tel)
        elif mtype == "SYS_STATUS":
            present = msg.onboard_control_sensors_present
            h = msg.onboard_control_sensors_health & present
            tel.healthy = (h & _HEALTH_BITS) == _HEALTH_BITS
            tel.prearm_ok = (None if not present & _PREARM
                             else bool(msg.onboard_control_sensors_health & _PREARM))
        elif mtype == "EKF_STATUS_REPORT":
            self._ekf_flags = int(msg.flags)
        elif mtype == "LOCAL_POSITION_NED":
            _set_local_position(tel, int(msg.time_boot_ms), msg.x, msg.y, msg.z,
                                msg.vx, msg.vy, msg.vz)
        elif mtype == "ATTITUDE":
            _set_attitude(tel, msg.roll, msg.pitch, msg.yaw,
                          (msg.rollspeed, msg.pitchspeed, msg.yawspeed), int(msg.time_boot_ms))
        elif mtype == "GLOBAL_POSITION_INT":
            _set_global_position(tel, msg.lat, msg.lon, msg.alt)
        elif mtype == "HOME_POSITION":
            tel.home_lat_lon_alt = (msg.latitude * 1e-7, msg.longitude * 1e-7,
                                    msg.altitude * 1e-3)
            tel.home_local_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            tel.home_received = True
        elif mtype == "EXTENDED_SYS_STATE":
            tel.landed_state = _LANDED_STATES.get(int(msg.landed_state), LandedState.UNDEFINED)
            tel.landed_source = LANDED_FROM_AUTOPILOT
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            tel.status_texts.append(text.rstrip("\x00"))
            tel.status_times.append(now)
            del tel.status_texts[:-50]
            del tel.status_times[:-50]
        elif mtype == "OBSTACLE_DISTANCE_3D":
            if msg.frame == MAV.MAV_FRAME_BODY_FRD:
                tel.detections.append(Detection(
                    int(msg.time_boot_ms), int(msg.obstacle_id), (msg.x, msg.y, msg.z),
                    float(msg.max_distance), (tel.roll_rad, tel.pitch_rad, tel.yaw_rad),
                    tel.rates_rad_s, tel.att_time_boot_ms,
                    tuple(tel.pos_local_ned_m.tolist()), tuple(tel.vel_ned_m_s.tolist()),
                    tel.local_time_boot_ms))
                del tel.detections[:-500]
        elif mtype == "COMMAND_ACK":
            for pc in self._pending:
                if pc.command == msg.command and not pc.done and pc.attempts > 0:
                    if msg.result == MAV.MAV_RESULT_IN_PROGRESS:
                        continue
                    pc.result = _RESULTS.get(int(msg.result), CommandResult.OTHER)
                    if msg.result != MAV.MAV_RESULT_ACCEPTED:
                        name = COMMAND_NAMES.get(pc.command, str(pc.command))
                        said = tel.texts_since(pc.first_sent_wall_s)
                        why = f' (it says: "{" / ".join(said[-3:])}")' if said else ""
                        pc.error = (f"{self.name}: {pc.description} ({name}) refused: "
                                    f"{RESULT_NAMES.get(msg.result, msg.result)}{why}")
                    break

    def local_origin_ned_m(self) -> NDArray[np.float64] | None:
        """World NED of this vehicle's local-frame origin, from HOME_POSITION."""
        home = self.telemetry.home_lat_lon_alt
        if home is None:
            return None
        h = np.array(geodetic_to_ned(*self.origin, *home))
        return h - np.array(self.telemetry.home_local_ned_m)


# ---------------------------------------------------------------------------- telemetry
# What a message does to Telemetry, shared by MavlinkLink._update (decoded messages) and
# the fast decoders below (straight from the frame).
def _received(tel: Telemetry, time_boot_ms: int | None, now: float) -> None:
    tel.last_rx_wall_s = now
    if time_boot_ms is not None:
        tel.time_boot_ms = max(tel.time_boot_ms, time_boot_ms)


def _set_local_position(tel: Telemetry, time_boot_ms: int, x: float, y: float, z: float,
                        vx: float, vy: float, vz: float) -> None:
    tel.pos_local_ned_m = np.array([x, y, z])
    tel.vel_ned_m_s = np.array([vx, vy, vz])
    tel.local_time_boot_ms = time_boot_ms
    if not tel.landed_reported:
        _derive_landed(tel, z, vz)


DERIVED_IN_AIR_HEIGHT_M = 1.0  # above home
DERIVED_IN_AIR_SPEED_M_S = 0.5  # vertical


def _derive_landed(tel: Telemetry, z: float | None = None, vz: float | None = None) -> None:
    """The landed state where no EXTENDED_SYS_STATE comes: a disarmed vehicle is on the
    ground; an armed one higher than 1 m above home or climbing or sinking faster than
    0.5 m/s is in the air; an armed one low and still is UNDEFINED (on the ground, or
    hovering low: it is landed, never disarmed)."""
    if tel.landed_reported:
        return
    if not tel.armed:
        tel.landed_state = LandedState.ON_GROUND
        return
    z = float(tel.pos_local_ned_m[2]) if z is None else z
    vz = float(tel.vel_ned_m_s[2]) if vz is None else vz
    height = tel.home_local_ned_m[2] - z
    in_air = height > DERIVED_IN_AIR_HEIGHT_M or abs(vz) > DERIVED_IN_AIR_SPEED_M_S
    tel.landed_state = LandedState.IN_AIR if in_air else LandedState.UNDEFINED


def _set_attitude(tel: Telemetry, roll: float, pitch: float, yaw: float,
                  rates: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  time_boot_ms: int = -1) -> None:
    tel.roll_rad = float(roll)
    tel.pitch_rad = float(pitch)
    tel.yaw_rad = float(yaw)
    tel.rates_rad_s = (float(rates[0]), float(rates[1]), float(rates[2]))
    tel.att_time_boot_ms = int(time_boot_ms)


def _set_global_position(tel: Telemetry, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
    tel.global_lat_lon_alt = (lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)


# ---------------------------------------------------------------------------- fast decoders
# The three telemetry streams that make up ~90 % of the traffic (ATTITUDE 50 Hz,
# LOCAL_POSITION_NED 30 Hz, GLOBAL_POSITION_INT 10 Hz on PX4) are unpacked straight from
# the frame with pymavlink's own struct layouts (a unit test holds the result equal to
# that of pymavlink's parser and MavlinkLink._update).
def _payload_reader(cls: Any, *names: str) -> Callable[[bytes], tuple[Any, ...]]:
    """Reads ``names`` (two or more, so the result is a tuple) from a whole frame of
    message class ``cls``."""
    if len(names) < 2:
        raise ValueError("_payload_reader needs two or more field names")
    unpacker = cls.unpacker
    size = unpacker.size
    if any(n != 1 for n in cls.lengths):
        raise ValueError(f"{cls.__name__}: array fields need pymavlink's reordering")
    # wire order is cls.ordered_fieldnames (no arrays, so no reordering in between)
    pick = operator.itemgetter(*(cls.ordered_fieldnames.index(n) for n in names))

    def read(frame: bytes) -> tuple[Any, ...]:
        payload = frame[mavlink.HEADER_LEN_V2:mavlink.HEADER_LEN_V2 + frame[1]]  # signed or not
        if len(payload) < size:  # MAVLink 2 drops trailing zero bytes of the payload
            payload = payload + bytes(size - len(payload))
        return pick(unpacker.unpack(payload[:size]))

    return read


_read_lpn = _payload_reader(MAV.MAVLink_local_position_ned_message, "time_boot_ms",
                            "x", "y", "z", "vx", "vy", "vz")
_read_att = _payload_reader(MAV.MAVLink_attitude_message, "time_boot_ms", "roll", "pitch",
                            "yaw", "rollspeed", "pitchspeed", "yawspeed")
_read_gpi = _payload_reader(MAV.MAVLink_global_position_int_message, "time_boot_ms",
                            "lat", "lon", "alt")


def _fast_lpn(tel: Telemetry, frame: bytes, now: float) -> None:
    v = _read_lpn(frame)
    _received(tel, v[0], now)
    _set_local_position(tel, *v)


def _fast_att(tel: Telemetry, frame: bytes, now: float) -> None:
    tb, roll, pitch, yaw, p, q, r = _read_att(frame)
    _received(tel, tb, now)
    _set_attitude(tel, roll, pitch, yaw, (p, q, r), tb)


def _fast_gpi(tel: Telemetry, frame: bytes, now: float) -> None:
    tb, lat, lon, alt = _read_gpi(frame)
    _received(tel, tb, now)
    _set_global_position(tel, lat, lon, alt)


_FAST_DECODERS: dict[int, Callable[[Telemetry, bytes, float], None]] = {
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _fast_lpn,
    MAV.MAVLINK_MSG_ID_ATTITUDE: _fast_att,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _fast_gpi,
}
