"""The MAVLink adapter of a :class:`Simulation` (the package docstring has the ports)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.geodesy import ned_to_geodetic
from offboard.common.mavwire import MessageEncoder
from sitl_sim.autopilot import Autopilot, CommandResult, FlightMode, MainMode
from sitl_sim.core import Simulation
from sitl_sim.endpoint.links import Link, LinkLayer, LinkStats, PortConfig, Tap
from sitl_sim.transport import Address, PortFactory, udp_port

__all__ = ["PortConfig", "LinkStats", "MavlinkEndpoint", "DEFAULT_RATES_HZ", "run"]

MAV = mavlink

# message id -> default rate in Hz (0 = only on request)
DEFAULT_RATES_HZ: dict[int, float] = {
    MAV.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    MAV.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    MAV.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    MAV.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
    MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    MAV.MAVLINK_MSG_ID_GPS_RAW_INT: 0.0,
    MAV.MAVLINK_MSG_ID_VFR_HUD: 4.0,  # as PX4's
    MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS: 0.0,
}

# SYS_STATUS sensor bits: present, enabled and healthy (PX4 on a healthy SITL)
_SENSORS = (
    MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | MAV.MAV_SYS_STATUS_SENSOR_3D_MAG
    | MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | MAV.MAV_SYS_STATUS_SENSOR_GPS
    | MAV.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | MAV.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | MAV.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | MAV.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | MAV.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | MAV.MAV_SYS_STATUS_AHRS
    | MAV.MAV_SYS_STATUS_SENSOR_BATTERY
    | MAV.MAV_SYS_STATUS_PREARM_CHECK
)

# There is no geofence, so none is breached: the geofence health bit is set without the
# present and enabled bits, as ArduPilot reports a fence it does not enforce. PX4 v1.16
# leaves the bit clear, which MAVProxy's fence module (it starts out "healthy") reads as
# a breach and announces at connect; this one difference from PX4 spares that.
_FENCE_NOT_BREACHED = MAV.MAV_SYS_STATUS_GEOFENCE

_CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE  # integers travel bytewise, as PX4's
)
# PX4 v1.15.0, official release: major << 24 | minor << 16 | patch << 8 | type
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255

_ENC_ATTITUDE = MessageEncoder(MAV.MAVLink_attitude_message)
_ENC_LPN = MessageEncoder(MAV.MAVLink_local_position_ned_message)
_ENC_GPI = MessageEncoder(MAV.MAVLink_global_position_int_message)

_MODE_FLAGS: dict[int, int] = {
    MainMode.POSCTL: MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MainMode.AUTO: MAV.MAV_MODE_FLAG_AUTO_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
    | MAV.MAV_MODE_FLAG_GUIDED_ENABLED,
    MainMode.OFFBOARD: MAV.MAV_MODE_FLAG_STABILIZE_ENABLED,  # as PX4 reports it: 17 / 145
}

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
        self._interval_s = [
            {mid: (1.0 / hz if hz > 0 else math.inf) for mid, hz in DEFAULT_RATES_HZ.items()}
            for _ in range(sim.n)
        ]
        self._next_due = [{mid: 0.0 for mid in DEFAULT_RATES_HZ} for _ in range(sim.n)]
        self._last_collision = 0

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
        handler = _HANDLERS.get(mtype)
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
            handler(self, link, v, msg, addr)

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
            self._send_requested(link, v, int(params[0]), addr)
        elif (result == CommandResult.ACCEPTED
              and msg.command == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            self._send_requested(link, v, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION, addr)
        elif result == CommandResult.ACCEPTED and msg.command == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(params[0])
            iv = self._interval_s[v][mid]
            self.wire.reply(link, v, MAV.MAVLink_message_interval_message(
                message_id=mid, interval_us=-1 if iv == math.inf else round(iv * 1e6)), addr)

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
        if command == MAV.MAV_CMD_REQUEST_MESSAGE:
            if nan[0] or int(p[0]) not in DEFAULT_RATES_HZ:
                return CommandResult.DENIED
            return CommandResult.ACCEPTED
        if command == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return CommandResult.ACCEPTED
        if command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if nan[0] or int(p[0]) not in DEFAULT_RATES_HZ:
                return CommandResult.DENIED
            mid = int(p[0])
            if mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:  # PX4 keeps its heartbeat at 1 Hz
                return CommandResult.FAILED
            interval_us = 0.0 if nan[1] else p[1]
            if interval_us == -1:
                self._interval_s[v][mid] = math.inf
            elif interval_us == 0:
                hz = DEFAULT_RATES_HZ[mid]
                self._interval_s[v][mid] = 1.0 / hz if hz > 0 else math.inf
            elif interval_us > 0:
                self._interval_s[v][mid] = max(interval_us * 1e-6, 1.0 / 500.0)
            else:
                return CommandResult.DENIED
            self._next_due[v][mid] = self.sim.t_s
            return CommandResult.ACCEPTED
        if command == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            # ACCEPTED, then MESSAGE_INTERVAL (-1: not streamed), as PX4 answers
            return (CommandResult.DENIED if nan[0] or int(p[0]) not in DEFAULT_RATES_HZ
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

    def _param_value(self, ap: Autopilot, name: str) -> mavlink.MAVLink_message:
        names = sorted(ap.params)
        value = ap.params[name]
        if ap.param_is_int(name):
            # PX4 sends integers bytewise in the float field
            fval = float(np.frombuffer(np.int32(int(value)).tobytes(), dtype=np.float32)[0])
            ptype = MAV.MAV_PARAM_TYPE_INT32
        else:
            fval, ptype = float(value), MAV.MAV_PARAM_TYPE_REAL32
        return MAV.MAVLink_param_value_message(
            param_id=name.encode(), param_value=fval, param_type=ptype,
            param_count=len(names), param_index=names.index(name))

    def _on_param_request_list(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                               addr: Address) -> None:
        ap = self.sim.autopilots[v]
        for name in sorted(ap.params):
            self.wire.reply(link, v, self._param_value(ap, name), addr)

    def _on_param_request_read(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                               addr: Address) -> None:
        ap = self.sim.autopilots[v]
        names = sorted(ap.params)
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return
            name = names[msg.param_index]
        if name in ap.params:
            self.wire.reply(link, v, self._param_value(ap, name), addr)

    def _on_param_set(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                      addr: Address) -> None:
        ap = self.sim.autopilots[v]
        name = _param_name(msg.param_id)
        if name not in ap.params:
            return  # PX4 stays silent on unknown parameters; the client times out
        value = float(msg.param_value)
        if ap.param_is_int(name) and msg.param_type == MAV.MAV_PARAM_TYPE_INT32:
            value = float(np.frombuffer(np.float32(msg.param_value).tobytes(), dtype=np.int32)[0])
        ap.set_param(name, value)
        self.wire.reply(link, v, self._param_value(ap, name), addr)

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

    # ------------------------------------------------------------------ send
    def _send_requested(self, link: Link, v: int, msg_id: int, addr: Address) -> None:
        msg = self._build(v, msg_id)
        if msg is not None:
            self.wire.reply(link, v, msg, addr)

    def _fast_frame(self, v: int, mid: int) -> bytes | None:
        """The streams that are most of the traffic, encoded without message objects (the
        same bytes as :meth:`_build` and pymavlink's send; a unit test holds them equal)."""
        sim = self.sim
        x = sim.x[v]
        tb = sim.time_boot_ms
        wire = self.wire
        if mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
            return wire.encode_fields(v, _ENC_ATTITUDE, tb, x[6], x[7], x[8], x[9], x[10], x[11])
        if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            home = sim.home_ned_m[v]
            return wire.encode_fields(v, _ENC_LPN, tb, x[0] - home[0], x[1] - home[1],
                                      x[2] - home[2], x[3], x[4], x[5])
        if mid == MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            o, home = sim.origin, sim.home_ned_m[v]
            lat, lon, alt = ned_to_geodetic(o.lat_deg, o.lon_deg, o.alt_m, x[0], x[1], x[2])
            return wire.encode_fields(v, _ENC_GPI, tb, round(lat * 1e7), round(lon * 1e7),
                                      round(alt * 1000), round((home[2] - x[2]) * 1000),
                                      _i16(x[3] * 100), _i16(x[4] * 100), _i16(x[5] * 100),
                                      _cdeg(x[8]))
        return None

    def emit_due(self) -> None:
        """Send every telemetry message whose interval has elapsed at the current sim time."""
        t = self.sim.t_s
        self.wire.release_delayed()
        for v in range(self.sim.n):
            due = self._next_due[v]
            intervals = self._interval_s[v]
            for mid, t_next in due.items():
                if t + 1e-9 >= t_next:
                    iv = intervals[mid]
                    if iv == math.inf:
                        due[mid] = math.inf
                        continue
                    frame = self._fast_frame(v, mid)
                    if frame is not None:
                        self.wire.broadcast_frame(v, frame)
                    else:
                        msg = self._build(v, mid)
                        if msg is not None:
                            self.wire.broadcast(v, msg)
                    due[mid] = t_next + iv if t_next + iv > t else t + iv
            ap = self.sim.autopilots[v]
            while ap.messages:
                severity, text = ap.messages.popleft()
                self.wire.broadcast(v, MAV.MAVLink_statustext_message(
                    severity=severity, text=text.encode()[:50], id=0, chunk_seq=0))
        self._emit_detections()
        self._emit_collisions()

    def _emit_detections(self) -> None:
        dets = self.sim.detections
        if not dets:
            return
        self.sim.detections = []
        tb = self.sim.time_boot_ms
        rng = self.sim.scenario.sensor.range_m
        for d in dets:
            self.wire.broadcast(d.vehicle, MAV.MAVLink_obstacle_distance_3d_message(
                time_boot_ms=tb, sensor_type=MAV.MAV_DISTANCE_SENSOR_LASER,
                frame=MAV.MAV_FRAME_BODY_FRD, obstacle_id=d.obstacle_id,
                x=d.rel_frd_m[0], y=d.rel_frd_m[1], z=d.rel_frd_m[2],
                min_distance=0.1, max_distance=rng))

    def _emit_collisions(self) -> None:
        events = self.sim.collisions
        while self._last_collision < len(events):
            ev = events[self._last_collision]
            self._last_collision += 1
            what = {"vehicle": f"vehicle {ev.other + 1}", "obstacle": f"obstacle {ev.other}",
                    "terrain": "terrain"}[ev.kind]
            self.wire.broadcast(ev.vehicle, MAV.MAVLink_statustext_message(
                severity=MAV.MAV_SEVERITY_CRITICAL, text=f"Collision with {what}".encode(),
                id=0, chunk_seq=0))

    # ------------------------------------------------------------------ telemetry
    def _build(self, v: int, mid: int) -> mavlink.MAVLink_message | None:
        sim = self.sim
        ap = sim.autopilots[v]
        x = sim.x[v]
        tb = sim.time_boot_ms
        if mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _MODE_FLAGS.get(ap.mode.main, 0)
            if ap.armed:
                base |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
            status = (MAV.MAV_STATE_CRITICAL if ap.failsafe else
                      MAV.MAV_STATE_ACTIVE if ap.armed else MAV.MAV_STATE_STANDBY)
            return MAV.MAVLink_heartbeat_message(
                type=MAV.MAV_TYPE_QUADROTOR, autopilot=MAV.MAV_AUTOPILOT_PX4, base_mode=base,
                custom_mode=ap.mode.custom_mode, system_status=status, mavlink_version=3)
        if mid == MAV.MAVLINK_MSG_ID_SYS_STATUS:
            return MAV.MAVLink_sys_status_message(
                onboard_control_sensors_present=_SENSORS,
                onboard_control_sensors_enabled=_SENSORS,
                onboard_control_sensors_health=_SENSORS | _FENCE_NOT_BREACHED,
                load=250, voltage_battery=16200, current_battery=-1, battery_remaining=100,
                drop_rate_comm=0, errors_comm=0, errors_count1=0, errors_count2=0,
                errors_count3=0, errors_count4=0)
        if mid == MAV.MAVLINK_MSG_ID_BATTERY_STATUS:  # a full 4S battery, as SIH's
            return MAV.MAVLink_battery_status_message(
                id=0, battery_function=MAV.MAV_BATTERY_FUNCTION_ALL,
                type=MAV.MAV_BATTERY_TYPE_LIPO, temperature=32767,
                voltages=[4050] * 4 + [65535] * 6, current_battery=-1, current_consumed=-1,
                energy_consumed=-1, battery_remaining=100)
        if mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
            return MAV.MAVLink_attitude_message(
                time_boot_ms=tb, roll=x[6], pitch=x[7], yaw=x[8],
                rollspeed=x[9], pitchspeed=x[10], yawspeed=x[11])
        if mid == MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = _quaternion(x[6], x[7], x[8])
            return MAV.MAVLink_attitude_quaternion_message(
                time_boot_ms=tb, q1=q[0], q2=q[1], q3=q[2], q4=q[3],
                rollspeed=x[9], pitchspeed=x[10], yawspeed=x[11])
        home = sim.home_ned_m[v]
        if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            rel = x[0:3] - home
            return MAV.MAVLink_local_position_ned_message(
                time_boot_ms=tb, x=rel[0], y=rel[1], z=rel[2], vx=x[3], vy=x[4], vz=x[5])
        o = sim.origin
        if mid in (MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAV.MAVLINK_MSG_ID_GPS_RAW_INT):
            lat, lon, alt = ned_to_geodetic(o.lat_deg, o.lon_deg, o.alt_m, x[0], x[1], x[2])
            if mid == MAV.MAVLINK_MSG_ID_GPS_RAW_INT:
                return MAV.MAVLink_gps_raw_int_message(
                    time_usec=int(sim.t_s * 1e6), fix_type=3, lat=round(lat * 1e7),
                    lon=round(lon * 1e7), alt=round(alt * 1000), eph=80, epv=120,
                    vel=round(math.hypot(x[3], x[4]) * 100), cog=_cdeg(math.atan2(x[4], x[3])),
                    satellites_visible=14)
            return MAV.MAVLink_global_position_int_message(
                time_boot_ms=tb, lat=round(lat * 1e7), lon=round(lon * 1e7),
                alt=round(alt * 1000), relative_alt=round((home[2] - x[2]) * 1000),
                vx=_i16(x[3] * 100), vy=_i16(x[4] * 100), vz=_i16(x[5] * 100), hdg=_cdeg(x[8]))
        if mid == MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return MAV.MAVLink_extended_sys_state_message(
                vtol_state=MAV.MAV_VTOL_STATE_MC, landed_state=int(ap.landed_state))
        if mid == MAV.MAVLINK_MSG_ID_HOME_POSITION:
            lat, lon, alt = ned_to_geodetic(o.lat_deg, o.lon_deg, o.alt_m, *home)
            return MAV.MAVLink_home_position_message(
                latitude=round(lat * 1e7), longitude=round(lon * 1e7), altitude=round(alt * 1000),
                x=0.0, y=0.0, z=0.0, q=list(_quaternion(0.0, 0.0, sim.scenario.vehicles[v].spawn_yaw_rad)), approach_x=0.0, approach_y=0.0,
                approach_z=0.0, time_usec=int(sim.t_s * 1e6))
        if mid == MAV.MAVLINK_MSG_ID_VFR_HUD:
            return MAV.MAVLink_vfr_hud_message(
                airspeed=float(math.hypot(x[3], x[4])), groundspeed=float(math.hypot(x[3], x[4])),
                heading=_cdeg(x[8]) // 100, throttle=int(min(100.0, 100.0 * sim.thrust_sp_N[v]
                                                            / sim.scenario.airframe.max_thrust_N)),
                alt=float(o.alt_m - x[2]), climb=float(-x[5]))
        if mid == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            uid = 0x5349544C0000 + self.sysids[v]  # "SITL" + sysid
            return MAV.MAVLink_autopilot_version_message(
                capabilities=_CAPABILITIES, flight_sw_version=_FLIGHT_SW_VERSION,
                middleware_sw_version=_FLIGHT_SW_VERSION, os_sw_version=0, board_version=0,
                flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
                os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=uid)
        return None


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _cdeg(yaw_rad: float) -> int:
    return int(round(math.degrees(yaw_rad) * 100.0)) % 36000


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


_HANDLERS: dict[str, Callable[..., None]] = {
    "COMMAND_LONG": MavlinkEndpoint._on_command,
    "COMMAND_INT": MavlinkEndpoint._on_command,
    "SET_POSITION_TARGET_LOCAL_NED": MavlinkEndpoint._on_position_target,
    "PARAM_REQUEST_LIST": MavlinkEndpoint._on_param_request_list,
    "PARAM_REQUEST_READ": MavlinkEndpoint._on_param_request_read,
    "PARAM_SET": MavlinkEndpoint._on_param_set,
    "MISSION_REQUEST_LIST": MavlinkEndpoint._on_mission_request_list,
    "FILE_TRANSFER_PROTOCOL": MavlinkEndpoint._on_ftp,
}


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
