"""What the simulated PX4 says in each telemetry message, from the simulation's state.

Pure: each function reads a :class:`Simulation` and returns a pymavlink message (or,
for the streams that are most of the traffic, an encoder and its field values, which
give the same bytes without a message object). Sequence numbers, signing and sending
are the link layer's; when to send is the telemetry scheduler's.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from offboard.common.geodesy import ned_to_geodetic
from offboard.common.mavwire import MessageEncoder
from sitl_sim.autopilot import MainMode
from sitl_sim.core import Simulation
from sitl_sim.world import CollisionEvent, Detection

__all__ = ["FAST_IDS", "build", "fast_fields", "statustext", "collision_statustext", "obstacle_distance"]

MAV = mavlink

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
# the messages :func:`fast_fields` encodes
FAST_IDS = frozenset({_ENC_ATTITUDE.msgid, _ENC_LPN.msgid, _ENC_GPI.msgid})

_MODE_FLAGS: dict[int, int] = {
    MainMode.POSCTL: MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MainMode.AUTO: MAV.MAV_MODE_FLAG_AUTO_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
    | MAV.MAV_MODE_FLAG_GUIDED_ENABLED,
    MainMode.OFFBOARD: MAV.MAV_MODE_FLAG_STABILIZE_ENABLED,  # as PX4 reports it: 17 / 145
}


def fast_fields(sim: Simulation, v: int,
                mid: int) -> tuple[MessageEncoder, tuple[float | int, ...]] | None:
    """For the streams that are most of the traffic (ATTITUDE, LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT), the encoder and field values of vehicle ``v``'s message: the
    same bytes as :func:`build` and pymavlink's send (a unit test holds them equal).
    None for every other message."""
    x = sim.x[v]
    tb = sim.time_boot_ms
    if mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
        return _ENC_ATTITUDE, (tb, x[6], x[7], x[8], x[9], x[10], x[11])
    if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        home = sim.home_ned_m[v]
        return _ENC_LPN, (tb, x[0] - home[0], x[1] - home[1], x[2] - home[2], x[3], x[4], x[5])
    if mid == MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        o, home = sim.origin, sim.home_ned_m[v]
        lat, lon, alt = ned_to_geodetic(o.lat_deg, o.lon_deg, o.alt_m, x[0], x[1], x[2])
        return _ENC_GPI, (tb, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                          round((home[2] - x[2]) * 1000), _i16(x[3] * 100), _i16(x[4] * 100),
                          _i16(x[5] * 100), _cdeg(x[8]))
    return None


def build(sim: Simulation, v: int, mid: int, sysid: int) -> mavlink.MAVLink_message | None:
    """Vehicle ``v``'s message ``mid`` now (``sysid`` is its MAVLink system id); None for a
    message this simulator does not send."""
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
            x=0.0, y=0.0, z=0.0,
            q=list(_quaternion(0.0, 0.0, sim.scenario.vehicles[v].spawn_yaw_rad)),
            approach_x=0.0, approach_y=0.0, approach_z=0.0, time_usec=int(sim.t_s * 1e6))
    if mid == MAV.MAVLINK_MSG_ID_VFR_HUD:
        return MAV.MAVLink_vfr_hud_message(
            airspeed=float(math.hypot(x[3], x[4])), groundspeed=float(math.hypot(x[3], x[4])),
            heading=_cdeg(x[8]) // 100, throttle=int(min(100.0, 100.0 * sim.thrust_sp_N[v]
                                                        / sim.scenario.airframe.max_thrust_N)),
            alt=float(o.alt_m - x[2]), climb=float(-x[5]))
    if mid == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        uid = 0x5349544C0000 + sysid  # "SITL" + sysid
        return MAV.MAVLink_autopilot_version_message(
            capabilities=_CAPABILITIES, flight_sw_version=_FLIGHT_SW_VERSION,
            middleware_sw_version=_FLIGHT_SW_VERSION, os_sw_version=0, board_version=0,
            flight_custom_version=[0] * 8, middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=0, product_id=0, uid=uid)
    return None


def statustext(severity: int, text: bytes) -> mavlink.MAVLink_message:
    """One STATUSTEXT; ``text`` is the bytes as they go on the wire (the field holds 50)."""
    return MAV.MAVLink_statustext_message(severity=severity, text=text, id=0, chunk_seq=0)


def collision_statustext(ev: CollisionEvent) -> mavlink.MAVLink_message:
    """The CRITICAL STATUSTEXT that reports a contact: a collision with a vehicle (its
    index + 1), an obstacle (its id) or the terrain, or an entry into a no-fly zone (its
    id)."""
    if ev.kind == "no_fly_zone":
        return statustext(MAV.MAV_SEVERITY_CRITICAL, f"Entered no-fly zone {ev.other}".encode())
    what = {"vehicle": f"vehicle {ev.other + 1}", "obstacle": f"obstacle {ev.other}",
            "terrain": "terrain"}[ev.kind]
    return statustext(MAV.MAV_SEVERITY_CRITICAL, f"Collision with {what}".encode())


def obstacle_distance(d: Detection, time_boot_ms: int, range_m: float) -> mavlink.MAVLink_message:
    """The OBSTACLE_DISTANCE_3D of one sensor detection, in the body (FRD) frame."""
    return MAV.MAVLink_obstacle_distance_3d_message(
        time_boot_ms=time_boot_ms, sensor_type=MAV.MAV_DISTANCE_SENSOR_LASER,
        frame=MAV.MAV_FRAME_BODY_FRD, obstacle_id=d.obstacle_id,
        x=d.rel_frd_m[0], y=d.rel_frd_m[1], z=d.rel_frd_m[2],
        min_distance=0.1, max_distance=range_m)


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
