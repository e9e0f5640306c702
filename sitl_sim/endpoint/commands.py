"""The command service: COMMAND_LONG and COMMAND_INT with their COMMAND_ACK, and setpoints.

The commands a PX4 offboard client sends (arm and disarm, DO_SET_MODE, takeoff, land)
go to the vehicle's autopilot; REQUEST_MESSAGE, SET_MESSAGE_INTERVAL and
GET_MESSAGE_INTERVAL go to the telemetry scheduler. A parameter that is not a finite
number where one is needed denies the command; a command not listed is UNSUPPORTED.
SET_POSITION_TARGET_LOCAL_NED carries the setpoints to the autopilot.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.autopilot import CommandResult, FlightMode, MainMode
from sitl_sim.core import Simulation
from sitl_sim.endpoint.links import Link, LinkLayer
from sitl_sim.endpoint.telemetry import TelemetryScheduler
from sitl_sim.transport import Address

__all__ = ["CommandService"]

MAV = mavlink


class CommandService:
    """Runs the commands and setpoints for every vehicle of ``sim``; answers through ``wire``."""

    def __init__(self, sim: Simulation, wire: LinkLayer, telemetry: TelemetryScheduler) -> None:
        self.sim = sim
        self.wire = wire
        self.telemetry = telemetry

    def on_command(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """COMMAND_LONG or COMMAND_INT: run it, answer COMMAND_ACK, then what it asked for
        (the requested message, AUTOPILOT_VERSION or MESSAGE_INTERVAL)."""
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

    def on_position_target(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                           addr: Address) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to the autopilot, stamped with the vehicle time it
        arrives. Any frame but MAV_FRAME_LOCAL_NED is refused and counted on the link (a
        STATUSTEXT at its first)."""
        if msg.coordinate_frame != MAV.MAV_FRAME_LOCAL_NED:
            link.stats.rejected_setpoints += 1
            ap = self.sim.autopilots[v]
            if link.stats.rejected_setpoints == 1:
                ap.messages.append((4, f"Setpoint frame {msg.coordinate_frame} unsupported"))
            return
        self.sim.autopilots[v].handle_position_target(
            self.sim.t_s, msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
            (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate)
