"""One MAVLink script, run against a PX4-like vehicle, reporting what the vehicle did.

The differential test runs it against real PX4 SITL (SIH) and against the bundled
simulator and compares the reports. It speaks plain pymavlink, as a client would, and
times everything in the vehicle's own time (``time_boot_ms``). Each entry of the report
is one observable a client trips over (a mode, an ACK code, a reply or its absence, a
response time).
"""

from __future__ import annotations

import math
import os
import struct
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as MAV  # noqa: E402

RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
           5: "IN_PROGRESS", 6: "CANCELLED"}
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
LANDED = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


def px4_mode(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main, str(main))
    return f"{name}.{PX4_AUTO.get(sub, sub)}" if main == 4 else name


class Vehicle:
    """A client of one vehicle: its latest state, and helpers that wait in vehicle time."""

    def __init__(self, connection: str, sysid: int) -> None:
        self.conn = mavutil.mavlink_connection(connection, source_system=255,
                                               source_component=190, dialect="ardupilotmega")
        self.sysid = sysid
        self.tb_ms = 0
        self.hb: Any = None
        self.landed = 0
        self.rel_alt_m = math.nan
        self.vel = (math.nan, math.nan, math.nan)
        self.yaw = math.nan
        self.texts: list[str] = []
        self.said: list[tuple[int, str]] = []  # (severity, text) of every STATUSTEXT
        self.acks: list[Any] = []
        # (vehicle time, what): every command with its answer and every STATUSTEXT, in
        # order; not compared, it tells what went on when a comparison fails
        self.timeline: list[tuple[float, str]] = []
        self.other: list[Any] = []
        self.prearm = False
        self._hb_due = 0.0

    def close(self) -> None:
        self.conn.close()

    def pump(self, seconds: float = 0.0) -> None:
        deadline = time.monotonic() + seconds
        while True:
            if time.monotonic() >= self._hb_due:  # a GCS heartbeat at 1 Hz, as any GCS
                # (PX4 sends STATUSTEXT on a link only once it hears one there)
                self._hb_due = time.monotonic() + 1.0
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = self.conn.recv_match(blocking=seconds > 0, timeout=0.02)
            if m is None:
                if time.monotonic() >= deadline:
                    return
                continue
            if m.get_srcSystem() != self.sysid or m.get_srcComponent() != 1:
                continue
            t = m.get_type()
            tb = getattr(m, "time_boot_ms", None)
            if isinstance(tb, int):
                self.tb_ms = max(self.tb_ms, tb)
            if t == "HEARTBEAT":
                self.hb = m
            elif t == "SYS_STATUS":
                self.prearm = bool(m.onboard_control_sensors_health & 0x10000000)
            elif t == "EXTENDED_SYS_STATE":
                self.landed = m.landed_state
            elif t == "GLOBAL_POSITION_INT":
                self.rel_alt_m = m.relative_alt * 1e-3
            elif t == "LOCAL_POSITION_NED":
                self.vel = (m.vx, m.vy, m.vz)
            elif t == "ATTITUDE":
                self.yaw = m.yaw
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
                self.said.append((int(m.severity), m.text.strip()))  # PX4 ends some in a TAB
                self.timeline.append((round(self.t_s, 2), f"said {m.text.strip()!r}"))
            elif t == "COMMAND_ACK":
                self.acks.append(m)
            elif t in ("AUTOPILOT_VERSION", "TIMESYNC", "PARAM_VALUE", "MESSAGE_INTERVAL",
                       "FILE_TRANSFER_PROTOCOL", "BATTERY_STATUS"):
                self.other.append(m)
            if time.monotonic() >= deadline:
                return

    @property
    def t_s(self) -> float:
        return self.tb_ms * 1e-3

    @property
    def mode(self) -> str:
        return px4_mode(self.hb.custom_mode) if self.hb is not None else "?"

    @property
    def armed(self) -> bool:
        return bool(self.hb is not None and self.hb.base_mode & 0x80)

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> str:
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.clear()
        for attempt in range(3):
            self.conn.mav.command_long_send(self.sysid, 1, command, attempt, *p)
            deadline = time.monotonic() + timeout_s / 3
            while time.monotonic() < deadline:
                self.pump(0.02)
                for a in self.acks:
                    if a.command == command and a.result != 5:
                        return self._noted(command, params, RESULTS.get(a.result, str(a.result)))
        return self._noted(command, params, "NO_ACK")

    def _noted(self, command: int, params: tuple[float, ...], result: str) -> str:
        shown = ", ".join(f"{x:g}" for x in params[:2])
        self.timeline.append((round(self.t_s, 2), f"command {command}({shown}) {result} in "
                              f"{self.mode}, {'armed' if self.armed else 'disarmed'}, "
                              f"landed state {LANDED.get(self.landed, '?')}"))
        return result

    def arm(self, vehicle_s: float = 10.0) -> str:
        """Arm, as an operator would: on a refusal (PX4 says why in a STATUSTEXT, which
        the timeline keeps), try again each second, for up to ``vehicle_s``."""
        t0 = self.t_s
        while True:
            result = self.command(400, 1)
            if result == "ACCEPTED" or self.t_s - t0 >= vehicle_s:
                return result
            self.wait(lambda: False, 1.0, 5.0)

    def wait(self, what: Any, vehicle_s: float, wall_s: float | None = None) -> bool:
        """Pump until ``what()`` or ``vehicle_s`` of vehicle time (a wall cap, too)."""
        t0, w0 = self.t_s, time.monotonic()
        wall_s = wall_s if wall_s is not None else 3.0 * vehicle_s + 5.0
        while not what():
            self.pump(0.02)
            if self.t_s - t0 > vehicle_s or time.monotonic() - w0 > wall_s:
                return bool(what())
        return True

    def got(self, mtype: str, pred: Any = lambda m: True, seconds: float = 2.0) -> Any:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            for m in self.other:
                if m.get_type() == mtype and pred(m):
                    return m
            self.pump(0.02)
        return None

    def stream_velocity(self, vel: tuple[float, float, float], seconds: float,
                        sample: Any = None, yaw: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED velocity at 20 Hz for ``seconds`` of vehicle time
        (and a yaw setpoint, if given; else the yaw is ignored)."""
        t0 = self.t_s
        mask = 0x9C7 | (0x400 if yaw is None else 0)
        while self.t_s - t0 < seconds:
            self.conn.mav.set_position_target_local_ned_send(
                self.tb_ms, self.sysid, 1, MAV.MAV_FRAME_LOCAL_NED, mask,
                0, 0, 0, vel[0], vel[1], vel[2], 0, 0, 0, 0.0 if yaw is None else yaw, 0)
            self.pump(0.05)
            if sample is not None:
                sample(self.t_s - t0)


def probe(connection: str, sysid: int, home_amsl_m: float) -> dict[str, Any]:
    """Run the script; returns {observable: value}."""
    v = Vehicle(connection, sysid)
    out: dict[str, Any] = {}
    try:
        v.conn.wait_heartbeat(timeout=30)
        v.wait(lambda: v.hb is not None and v.tb_ms > 0, 10.0, 30.0)
        out["boot_mode"] = v.mode
        v.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        # HEARTBEAT at 20 Hz (PX4 keeps it at 1 Hz: modes are read late by up to 1 s)
        out["heartbeat_at_20hz"] = v.command(511, 0, 50000)

        # identity and services
        out["request_autopilot_version"] = v.command(512, 148)
        ver = v.got("AUTOPILOT_VERSION")
        out["capability_param_encode_bytewise"] = (
            None if ver is None else bool(ver.capabilities
                                          & MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE))
        v.conn.mav.timesync_send(0, 123456789)
        out["timesync_answered"] = v.got("TIMESYNC", lambda m: m.ts1 == 123456789
                                         and m.tc1 != 0) is not None
        v.conn.mav.file_transfer_protocol_send(0, sysid, 1, [0] * 251)
        out["ftp_answered"] = v.got("FILE_TRANSFER_PROTOCOL") is not None
        # MAVProxy's parameter download over FTP: (seq, session, opcode, size, req_opcode,
        # error) of the reply; PX4 has no such file
        path = b"@PARAM/param.pck?withdefaults=1"
        req = bytearray(251)
        req[0:2] = (41).to_bytes(2, "little")
        req[2], req[3], req[4] = 230, 4, len(path)  # session, OpenFileRO, size
        req[12:12 + len(path)] = path
        v.conn.mav.file_transfer_protocol_send(0, sysid, 1, list(req))
        r = v.got("FILE_TRANSFER_PROTOCOL", lambda m: bytes(m.payload)[5] == 4)
        out["ftp_param_pck"] = None if r is None else list(bytes(r.payload)[:6]) + [
            bytes(r.payload)[12]]
        out["set_interval_unstreamed"] = v.command(511, 147, 500000)  # BATTERY_STATUS 2 Hz
        out["get_interval_attitude"] = v.command(510, 30)
        out["request_message_unstreamed"] = v.command(512, 147)
        v.conn.mav.param_request_read_send(sysid, 1, b"MAV_SYS_ID", -1)
        p = v.got("PARAM_VALUE", lambda m: m.param_id == "MAV_SYS_ID")
        out["param_type_int"] = None if p is None else int(p.param_type)
        v.conn.mav.param_request_read_send(sysid, 1, b"MPC_XY_VEL_MAX", -1)
        p = v.got("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_VEL_MAX")
        out["param_type_float"] = None if p is None else int(p.param_type)

        # ready (the prearm bit), then offboard on the ground with no setpoints
        out["ready"] = v.wait(lambda: v.prearm, 30.0, 60.0)
        out["offboard_on_ground_no_setpoints"] = v.command(176, 1, 6)
        out["arm_after_offboard_request"] = v.command(400, 1)
        if v.armed or out["arm_after_offboard_request"] == "ACCEPTED":
            v.command(400, 0)
        v.command(176, 1, 4, 3)  # AUTO.LOITER
        v.wait(lambda: False, 1.0, 5.0)

        # takeoff with p7 below home: stays on the ground?
        if v.arm() == "ACCEPTED":
            v.texts.clear()
            said0 = len(v.said)
            out["takeoff_below_home"] = v.command(22, math.nan, 0, 0, math.nan, math.nan,
                                                  math.nan, home_amsl_m - 5.0)
            v.wait(lambda: False, 3.0, 10.0)
            out["takeoff_below_home_alt_m"] = round(v.rel_alt_m, 2)
            out["takeoff_below_home_text"] = " / ".join(v.texts[-3:])
            out["takeoff_below_home_said"] = [list(x) for x in v.said[said0:]
                                              if "takeoff" in x[1].lower()]
            v.command(400, 0)
        v.wait(lambda: not v.armed, 5.0)

        def took_off(alt_m: float) -> bool:
            # PX4 ends a takeoff in Hold within NAV_MC_ALT_RAD (0.8 m) of the altitude, and
            # SIH's estimate then sits up to 0.5 m low: the height only tells this Hold
            # from the one on the ground before the takeoff (a 1 Hz heartbeat lags)
            return v.rel_alt_m > alt_m - 1.0 and v.mode == "AUTO.LOITER"

        # a takeoff and its landed-state sequence
        seq: list[str] = []

        def note() -> None:
            name = LANDED.get(v.landed, "?")
            if not seq or seq[-1] != name:
                seq.append(name)
        v.arm()
        out["takeoff"] = v.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan,
                                   home_amsl_m + 2.5)
        v.wait(lambda: (note(), took_off(2.5))[1], 30.0)
        v.wait(lambda: (note(), False)[1], 2.0)
        out["takeoff_landed_states"] = seq.copy()
        out["disarm_in_air"] = v.command(400, 0)

        # velocity step in offboard: 2 m/s north, from hover
        v.stream_velocity((0.0, 0.0, 0.0), 1.0)
        out["offboard_with_setpoints"] = v.command(176, 1, 6)
        z0 = v.rel_alt_m
        samples: dict[str, float] = {}
        low = [z0]

        def sample(dt: float) -> None:
            low.append(v.rel_alt_m)
            for mark in (1.0, 2.0, 4.0):
                if dt >= mark and f"vx_at_{mark:g}s" not in samples:
                    samples[f"vx_at_{mark:g}s"] = round(v.vel[0], 2)
        v.stream_velocity((2.0, 0.0, 0.0), 4.2, sample)
        out.update(samples)
        out["step_height_loss_m"] = round(z0 - min(low), 2)
        # from 2 m/s north, 2 m/s east with the yaw turned round: does the yaw take tilt
        # from the velocity loop (the north velocity going below zero as it stops)?
        yaw0 = v.yaw
        vn: list[float] = []
        v.stream_velocity((0.0, 2.0, 0.0), 3.0, lambda dt: vn.append(v.vel[0]),
                          yaw=yaw0 + math.pi)
        out["yaw_flip_min_vn_m_s"] = round(min(vn), 2) if vn else None
        out["yaw_flip_turned_deg"] = round(abs(math.degrees(
            (v.yaw - yaw0 + math.pi) % (2 * math.pi) - math.pi)), 1)
        v.stream_velocity((0.0, 0.0, 0.0), 2.0)
        # back to the height before the steps (PX4 sags up to 1 m in the first and may
        # climb in the turn), so that the failsafe descent below starts from the same
        # height on both and lasts seconds
        t_up = v.t_s
        while abs(v.rel_alt_m - z0) > 0.1 and v.t_s - t_up < 8.0:
            v.stream_velocity((0.0, 0.0, -0.5 if v.rel_alt_m < z0 else 0.5), 0.25)
        v.stream_velocity((0.0, 0.0, 0.0), 1.0)
        out["loss_start_height_m"] = round(v.rel_alt_m - z0, 2)

        # offboard loss, no RC: what happens after the last setpoint
        t_last = v.t_s
        v.texts.clear()
        said0 = len(v.said)
        loss_profile: list[tuple[float, float, float, str]] = []

        def track_loss() -> bool:  # (time since the last setpoint, height, vz, landed)
            if not loss_profile or v.t_s - t_last - loss_profile[-1][0] >= 0.5:
                loss_profile.append((round(v.t_s - t_last, 1), round(v.rel_alt_m, 2),
                                     round(v.vel[2], 2), LANDED.get(v.landed, "?")))
            return v.landed == 1

        v.wait(lambda: (track_loss(), False)[1], 2.5, 8.0)  # COM_OF_LOSS_T and a heartbeat
        out["offboard_loss_mode_2p5s"] = v.mode
        seq = []
        landed = v.wait(lambda: (note(), track_loss())[1], 40.0)
        out["offboard_loss_profile"] = loss_profile
        # the failsafe's descent speed: vz once the descent is under way (a second after
        # it begins, where vz first passes 0.2 m/s: about COM_OF_LOSS_T, and later on a
        # loaded machine, where PX4's failsafe acts late in its own time) up to the
        # touchdown, where vz falls below 60 % of the fastest before it. Judged on vz
        # alone: on the ground SIH's height estimate reads up to 1.5 m below zero, and
        # its vz stays up to 0.6 m/s for seconds
        onset = next((t for t, _, vz, _ in loss_profile if vz >= 0.2), math.inf)
        descent = []
        for t, _, vz, _ in loss_profile:
            if t < onset + 1.0:
                continue
            if descent and vz < 0.6 * max(descent):
                break
            descent.append(vz)
        descent.sort()
        out["offboard_loss_descent_m_s"] = (round(descent[len(descent) // 2], 2) if descent
                                            else None)
        out["offboard_loss_lands"] = landed
        out["offboard_loss_to_ground_s"] = round(v.t_s - t_last, 1) if landed else None
        out["offboard_loss_landed_states"] = seq.copy()
        out["offboard_loss_text"] = " / ".join(v.texts[:3])
        out["offboard_loss_said"] = [list(x) for x in v.said[said0:said0 + 2]]
        t_ground = v.t_s
        v.wait(lambda: not v.armed, 15.0)
        out["auto_disarm_after_ground_s"] = round(v.t_s - t_ground, 1) if not v.armed else None

        # NAV_LAND from 2 m
        v.command(176, 1, 4, 3)
        if v.arm() == "ACCEPTED":
            v.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan, home_amsl_m + 2.0)
            v.wait(lambda: took_off(2.0), 30.0)
            v.wait(lambda: False, 1.0)
            seq = []
            t0 = v.t_s
            out["nav_land"] = v.command(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            profile: list[tuple[float, float, float, str]] = []

            def track() -> bool:
                note()
                if not profile or v.t_s - profile[-1][0] - t0 >= 0.5:
                    profile.append((round(v.t_s - t0, 1), round(v.rel_alt_m, 2),
                                    round(v.vel[2], 2), LANDED.get(v.landed, "?")))
                return v.landed == 1
            ok = v.wait(track, 40.0)
            out["nav_land_profile"] = profile
            out["nav_land_to_ground_s"] = round(v.t_s - t0, 1) if ok else None
            out["nav_land_landed_states"] = seq.copy()
            v.wait(lambda: not v.armed, 15.0)
            if v.armed:
                v.command(400, 0)

        # offboard loss with COM_OBL_RC_ACT = 5: Hold where the vehicle is
        five = struct.unpack("<f", struct.pack("<i", 5))[0]  # INT32, bytewise
        v.conn.mav.param_set_send(sysid, 1, b"COM_OBL_RC_ACT", five,
                                  MAV.MAV_PARAM_TYPE_INT32)
        p = v.got("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT")
        out["obl_hold_param_echo"] = None if p is None else struct.unpack(
            "<i", struct.pack("<f", p.param_value))[0]
        v.command(176, 1, 4, 3)
        if v.arm() == "ACCEPTED":
            v.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan, home_amsl_m + 2.5)
            v.wait(lambda: took_off(2.5), 30.0)
            v.wait(lambda: False, 1.0)
            v.stream_velocity((0.0, 0.0, 0.0), 1.0)
            v.command(176, 1, 6)
            v.stream_velocity((1.0, 0.0, 0.0), 2.0)
            said0 = len(v.said)
            z_loss, t_loss = v.rel_alt_m, v.t_s
            hold_profile: list[tuple[float, float, float, str]] = []

            def track_hold() -> bool:  # (time since the last setpoint, height, vz, mode)
                if not hold_profile or v.t_s - t_loss - hold_profile[-1][0] >= 0.5:
                    hold_profile.append((round(v.t_s - t_loss, 1), round(v.rel_alt_m, 2),
                                         round(v.vel[2], 2), v.mode))
                return False
            v.wait(track_hold, 2.5, 8.0)  # COM_OF_LOSS_T and a heartbeat
            out["obl_hold_mode_2p5s"] = v.mode
            v.wait(track_hold, 5.0)
            out["obl_hold_profile"] = hold_profile
            out["obl_hold_mode_7p5s"] = v.mode
            out["obl_hold_armed_7p5s"] = v.armed
            out["obl_hold_height_change_m"] = round(v.rel_alt_m - z_loss, 2)
            out["obl_hold_said"] = [list(x) for x in v.said[said0:said0 + 1]]
            v.command(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            v.wait(lambda: not v.armed, 40.0)
    finally:
        out["timeline"] = v.timeline
        v.close()
    return out
